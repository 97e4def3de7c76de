//! `atid`'s subcommands, one module each: its arguments (clap) and what it runs. `main.rs` only
//! parses and dispatches.

pub mod audio;
pub mod bench;
pub mod check;
pub mod data;
pub mod doctor;
pub mod enforce;
pub mod l4;
pub mod load;
pub mod ope;
pub mod phone;
pub mod replay;
pub mod serve;
pub mod table;

use anyhow::{Context, Result};
use ati_core::calibration::table::LookupTable;
use ati_runtime::EpisodeLoop;
use atid::config::Config;

/// The episode loop of the configured modality `modality`, or an error naming the configured ones.
pub fn runtime_for(cfg: &Config, modality: &str) -> Result<EpisodeLoop> {
    let m = cfg.modalities.iter().find(|m| m.name == modality).with_context(|| {
        let known: Vec<&str> = cfg.modalities.iter().map(|m| m.name.as_str()).collect();
        format!("unknown modality `{modality}` (configured: {})", known.join(", "))
    })?;
    Ok(m.episode_loop()?)
}

/// A lookup table exported as JSON (`atid table export`).
pub fn read_table(p: &std::path::Path) -> Result<LookupTable> {
    let s = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_str(&s).with_context(|| format!("{} is not a lookup table", p.display()))
}
