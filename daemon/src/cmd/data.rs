//! `atid data install|list`: the models and data built into this binary.

use std::path::PathBuf;

use anyhow::{Context, Result};
use atid::config::Config;

#[derive(clap::Subcommand)]
pub enum DataOp {
    /// Write the embedded models and data into a data directory (default: `$XDG_DATA_HOME/atid`).
    Install { dir: Option<PathBuf> },
    /// Where models and data are searched, in order, and what is embedded.
    List,
}

pub fn run(cfg: &Config, op: DataOp) -> Result<()> {
    match op {
        DataOp::Install { dir } => {
            let dir = match dir {
                Some(d) => d,
                None => atid::assets::user_data_dir()
                    .context("no HOME or XDG_DATA_HOME: name the folder, `atid data install DIR`")?,
            };
            let n = atid::assets::install(&dir).with_context(|| format!("installing into {}", dir.display()))?;
            println!("{n} files written into {} ({} embedded)", dir.display(), atid::assets::embedded_files().count());
        }
        DataOp::List => {
            for p in cfg.assets().places() {
                println!("{:<28} {}{}", p.origin, p.path.display(), if p.path.is_dir() { "" } else { " (absent)" });
            }
            let (n, bytes) = atid::assets::embedded_files().fold((0, 0), |(n, b), (_, len)| (n + 1, b + len));
            println!("{:<28} {n} files, {:.1} MB", "embedded", bytes as f64 / 1e6);
        }
    }
    Ok(())
}
