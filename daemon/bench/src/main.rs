//! `ati-bench` (what `atid bench` runs): the paper's experiments and the peers comparison. A
//! binary of its own so that `atid` links no plotting or progress-bar code.

mod cmd;

use std::process::ExitCode;

use anyhow::Result;
use atid::launch::Globals;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "atid bench",
    bin_name = "atid bench",
    version,
    about = "ATI's benchmarks: the paper's experiments and ATI beside its peers"
)]
struct Cli {
    #[command(flatten)]
    globals: Globals,
    #[command(subcommand)]
    which: Bench,
}

#[derive(Subcommand)]
// Parsed once at start-up: the size of the largest variant costs nothing.
#[allow(clippy::large_enum_variant)]
enum Bench {
    /// The camera lap benchmark (§5): 4 sensing × 3 inference configurations over every scene.
    Laps(cmd::laps::LapsArgs),
    /// IMU filters on real recordings: fixed gains vs the L2-tuned filter, against each device's reference.
    Imu(cmd::imu::ImuArgs),
    /// The smart cochlea (§6.1): keyword spotting through passive AGC, L1 and L1/L2 in noise.
    Cochlea(cmd::cochlea::CochleaArgs),
    /// ATI beside what a user would pick instead (Python, OpenCV, onnxruntime, ahrs, imufusion, a
    /// grpcio server), interleaved in one run, with floors, goals and scaling curves: writes
    /// OUT/peers.md, .csv, .json, curves.csv and curve_*.png.
    Peers(cmd::peers::PeersArgs),
}

fn main() -> ExitCode {
    atid::launch::exit("atid bench", run)
}

fn run() -> Result<()> {
    let Cli { globals, which } = Cli::parse();
    let l = globals.launch()?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        match which {
            Bench::Laps(a) => cmd::laps::run(&l.cfg, &l.db, a).await,
            Bench::Imu(a) => cmd::imu::run(&l.cfg, a),
            Bench::Cochlea(a) => cmd::cochlea::run(&l.cfg, a),
            Bench::Peers(a) => cmd::peers::run(a).await,
        }
    })
}
