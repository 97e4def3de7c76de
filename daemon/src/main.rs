//! `atid`, the ATI daemon's command line: parses and dispatches; each subcommand is a module of
//! [`cmd`].

mod cmd;

use std::process::ExitCode;

use anyhow::Result;
use atid::launch::Globals;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "atid", version, about = "ATI daemon: sensor-first L1 reflex, L2 calibration, L3/L4 routing")]
struct Cli {
    #[command(flatten)]
    globals: Globals,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run every modality's closed loop (the main job).
    Serve(cmd::serve::ServeArgs),
    /// Replay a recording (`serve --record DIR`) through the loop on the simulated clock, with
    /// its configuration or `--config`, and compare the decisions with the recorded ones.
    Replay(cmd::replay::ReplayArgs),
    /// Validate the configuration and device specs, and describe them.
    Check(cmd::check::CheckArgs),
    /// Print the embedded default configuration.
    Config,
    /// One L1 decision for given readings: the baseline, the enforced setting and what L1 clamped.
    Enforce(cmd::enforce::EnforceArgs),
    /// Show, export or import a modality's lookup table.
    Table {
        #[command(subcommand)]
        op: cmd::table::TableOp,
    },
    /// List the runs in the store (JSON lines).
    Runs,
    /// A new token for `[[server.tokens]]`: prints the token (for the client) and the lines to add
    /// to the config (its SHA-256: the config holds no secret).
    Token {
        #[arg(long, value_enum, default_value = "read")]
        scope: atid::token::Scope,
    },
    /// The paper's experiments (`laps`, `imu`, `cochlea`, `peers`), run by the ati-bench binary.
    Bench(cmd::bench::BenchArgs),
    /// Talk to an L4 server over the Open Inference Protocol (v2).
    L4 {
        #[command(subcommand)]
        op: cmd::l4::L4Op,
    },
    /// A phone over adb.
    Phone {
        #[command(subcommand)]
        op: cmd::phone::PhoneOp,
    },
    /// Load a running `atid serve` on this machine for a fixed time (Decide callers, streams,
    /// telemetry subscribers, dashboard pollers) after watching it idle; prints a Markdown report
    /// (`--json`: JSON).
    Load(cmd::load::LoadArgs),
    /// Check what this machine gives the daemon: ONNX Runtime, models and data, audio input, adb,
    /// the store, the ports. Exits non-zero when `serve` would fail.
    Doctor(cmd::doctor::DoctorArgs),
    /// The models and data built into this binary.
    Data {
        #[command(subcommand)]
        op: cmd::data::DataOp,
    },
    /// Audio input through cpal.
    Audio {
        #[command(subcommand)]
        op: cmd::audio::AudioOp,
    },
    /// Score the stored lookup table (or a JSON table) on logged decisions with IPS and SNIPS.
    Ope(cmd::ope::OpeArgs),
}

fn main() -> ExitCode {
    atid::launch::exit("atid", run)
}

fn run() -> Result<()> {
    let Cli { globals, cmd: command } = Cli::parse();
    let l = globals.launch()?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        match command {
            Cmd::Serve(a) => cmd::serve::run(l, a).await,
            Cmd::Replay(a) => cmd::replay::run(&l, a).await,
            Cmd::Check(a) => cmd::check::run(&l.cfg, &a),
            Cmd::Config => {
                print!("{}", atid::config::DEFAULT);
                Ok(())
            }
            Cmd::Enforce(a) => cmd::enforce::run(&l.cfg, &a),
            Cmd::Table { op } => cmd::table::run(&l, op).await,
            Cmd::Runs => cmd::table::runs(&l).await,
            Cmd::Token { scope } => {
                let (token, lines) = atid::token::new_token(scope);
                println!("token: {token}\n\n# add to atid.toml:\n{lines}");
                Ok(())
            }
            Cmd::L4 { op } => cmd::l4::run(op).await,
            Cmd::Phone { op } => cmd::phone::run(op).await,
            Cmd::Load(a) => cmd::load::run(a).await,
            Cmd::Doctor(a) => cmd::doctor::run(&l, &a).await,
            Cmd::Data { op } => cmd::data::run(&l.cfg, op),
            Cmd::Audio { op } => cmd::audio::run(op),
            Cmd::Ope(a) => cmd::ope::run(&l, &a).await,
            Cmd::Bench(a) => cmd::bench::run(&globals, a),
        }
    })
}
