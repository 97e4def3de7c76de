//! `atid bench peers`: ATI's stages beside what a user would write or install instead, measured
//! **interleaved in one run** on the same inputs, and how ATI's cost grows with the work.
//!
//! On a shared 2-core machine an absolute time moves by tens of percent between runs; a ratio
//! measured in alternating rounds of the same run does not. Each comparison therefore:
//! 1. prepares the inputs once (a rendered frame of a real photo, the shipped "yes" clip, IMU
//!    samples) and hands the peer the same bytes;
//! 2. sets the peer up in a Python worker ([`worker`], `peers/peers.py`) and compares its output
//!    with ATI's (same L1 setting, same top-1 class, same filtered audio…), so that a peer that
//!    computes something else is visible;
//! 3. alternates rounds of ATI samples and peer samples ([`timing`]: ~2 ms per sample), and
//!    reports the medians and their ratio;
//! 4. sets each figure against a floor measured in the same run ([`limits`]).
//!
//! [`scaling`] gives the curves (cost against contexts × arms, concurrent modalities, workers,
//! table size); [`report`] writes `peers.md`, `peers.csv`, `peers.json` and the PNGs. The
//! control plane's rows (Decide over gRPC against a grpcio server) are measured by the daemon,
//! which owns the servers, and joined to the same report.

pub mod control;
pub mod l4;
pub mod limits;
pub mod report;
pub mod scaling;
pub mod stages;
pub mod timing;
pub mod worker;

use std::path::PathBuf;

pub use report::{Goal, Row};

#[derive(Debug, thiserror::Error)]
pub enum PeersError {
    #[error("{0}")]
    Io(String),
    #[error("the Python peers: {0}")]
    Python(String),
    #[error("ATI's side: {0}")]
    Ati(String),
}

/// What a peers run needs.
#[derive(Debug, Clone)]
pub struct PeersOptions {
    /// The repository (models/, data/, daemon/bench/peers/).
    pub root: PathBuf,
    /// The Python with the peers' packages (`.venv/bin/python`).
    pub python: PathBuf,
    /// Where the report goes (`target/bench`).
    pub out: PathBuf,
    /// Alternating rounds per comparison.
    pub rounds: usize,
    /// Samples per side per round.
    pub samples: usize,
    /// Skip the scaling curves.
    pub no_curves: bool,
}

impl PeersOptions {
    pub fn script(&self) -> PathBuf {
        self.root.join("daemon/bench/peers/peers.py")
    }
}

/// What the in-process part of a run found.
pub struct LocalRun {
    pub machine: limits::Machine,
    /// The Python peers' package versions.
    pub versions: serde_json::Value,
    pub rows: Vec<Row>,
    pub curves: Vec<scaling::Curve>,
}

/// The floors, every in-process comparison, and (unless `no_curves`) the scaling curves.
pub fn run_local(opts: &PeersOptions) -> Result<LocalRun, PeersError> {
    std::fs::create_dir_all(&opts.out).map_err(|e| PeersError::Io(format!("{}: {e}", opts.out.display())))?;
    let machine = limits::Machine::measure(opts.samples * opts.rounds);
    let mut w = worker::Worker::start(&opts.python, &opts.script(), &opts.out.join("peers-python.log"))?;
    let versions = w.versions()?;
    let rows = stages::compare_all(opts, &mut w, &machine)?;
    drop(w);
    let mut curves = Vec::new();
    if !opts.no_curves {
        let (cost, mem) = scaling::decision_vs_table(opts.samples)?;
        curves.push(cost);
        curves.push(mem);
        let labels = std::fs::read_to_string(opts.root.join("models/efficientnet-lite0/imagenet_labels.txt"))
            .map_err(|e| PeersError::Io(e.to_string()))?;
        let labels: Vec<String> = labels.lines().map(str::to_string).collect();
        let scenes = ati_camera::scene::load_scenes(
            &opts.root.join("data/scenes"),
            &ati_camera::scene::short_labels(&labels),
            480,
        )
        .map_err(|e| PeersError::Ati(e.to_string()))?;
        let photo = &scenes.first().ok_or_else(|| PeersError::Ati("no scene".into()))?.photo;
        curves.push(scaling::loops_vs_modalities(photo, 60)?);
    }
    Ok(LocalRun { machine, versions, rows, curves })
}
