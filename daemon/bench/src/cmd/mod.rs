//! The benches' command lines, one module each: arguments and the wiring into the library.

pub mod cochlea;
pub mod imu;
pub mod laps;
pub mod peers;

use std::path::{Path, PathBuf};

use anyhow::Result;
use atid::config::Config;

/// Where a bench writes when `--out` is not given: `docs/results/NAME`, the results the docs
/// quote; a smoke run (`--quick`) goes to `out/NAME-quick` instead, so it never replaces them.
fn results_dir(out: &Option<PathBuf>, name: &str, quick: bool) -> PathBuf {
    out.clone().unwrap_or_else(|| {
        if quick { PathBuf::from(format!("out/{name}-quick")) } else { PathBuf::from("docs/results").join(name) }
    })
}

/// A shipped folder (`models/…`, `data/…`) through the configuration's asset search path.
fn asset_dir(cfg: &Config, rel: &str) -> Result<PathBuf> {
    Ok(cfg.assets().resolve(Path::new(rel))?)
}

/// A folder given on the command line, else the shipped one through the asset search path.
fn or_asset(cfg: &Config, given: Option<PathBuf>, rel: &str) -> Result<PathBuf> {
    match given {
        Some(d) => Ok(d),
        None => asset_dir(cfg, rel),
    }
}

/// The explorer and consolidation rule of the config's modality `name` (what `serve` runs), or the
/// defaults.
fn l2_of(cfg: &Config, name: &str) -> (ati_core::calibration::Strategy, ati_core::calibration::Consolidation) {
    cfg.modalities.iter().find(|m| m.name == name).map(|m| (m.strategy, m.consolidation)).unwrap_or_default()
}
