//! `atid bench peers`: ATI beside what a user would pick instead, interleaved in one run.

use std::path::PathBuf;

use anyhow::{Result, bail};

#[derive(clap::Args)]
pub struct PeersArgs {
    /// The repository (models/, data/, proto/, daemon/bench/peers/).
    #[arg(long, default_value = ".")]
    root: PathBuf,
    #[arg(long, default_value = "target/bench")]
    out: PathBuf,
    /// The Python with the peers' packages (`./dev bench peers` installs them).
    #[arg(long, default_value = ".venv/bin/python")]
    python: PathBuf,
    /// Alternating rounds per in-process comparison.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Samples (~2 ms each) per side per round.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Seconds per gRPC load point, per server, per round (two rounds).
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// The open-loop Decide rate of the latency goal.
    #[arg(long, default_value_t = 5000.0)]
    rate: f64,
    /// Seconds the default `atid serve` is watched for its resident memory.
    #[arg(long, default_value_t = 20.0)]
    rss_seconds: f64,
    /// Skip the scaling curves.
    #[arg(long)]
    no_curves: bool,
    /// Skip the gRPC comparisons (Decide, L4) and the memory row (no servers started).
    #[arg(long)]
    no_control: bool,
    /// Exit non-zero when any stage misses its goal (the report is written first).
    #[arg(long)]
    check: bool,
}

pub async fn run(a: PeersArgs) -> Result<()> {
    use ati_bench::peers;
    let started = std::time::Instant::now();
    let root = std::path::absolute(&a.root)?;
    // Absolute once, here: child processes (MLServer) start in folders under it.
    let out = std::path::absolute(&a.out)?;
    let opts = peers::PeersOptions {
        root: root.clone(),
        python: a.python.clone(),
        out: out.clone(),
        rounds: a.rounds,
        samples: a.samples,
        no_curves: a.no_curves,
    };
    let local = tokio::task::block_in_place(|| peers::run_local(&opts))?;
    let (mut rows, mut curves) = (local.rows, local.curves);
    if !a.no_control {
        let co = peers::control::ControlOptions {
            root: root.clone(),
            python: a.python,
            out: out.clone(),
            seconds: a.seconds,
            rounds: 2,
            rate: a.rate,
            rss_seconds: a.rss_seconds,
        };
        let (r, c) = peers::control::run(&co, local.machine.loopback_rtt_ns).await?;
        rows.extend(r);
        curves.extend(c);
        rows.extend(peers::l4::run(&co).await?);
    }
    if !a.no_curves {
        curves.push(peers::control::laps_vs_workers(&root, &out, &[1, 2, 4]).await?);
    }
    peers::scaling::write_curves(&out, &curves)?;
    let header = format!(
        "atid {} ({} build); {} alternating rounds × {} samples of ~2 ms per side; peers: {}. Wall time {:.0} s.",
        env!("CARGO_PKG_VERSION"),
        if cfg!(debug_assertions) { "debug — figures are not representative" } else { "release" },
        a.rounds,
        a.samples,
        local
            .versions
            .as_object()
            .map(|m| m.iter().map(|(k, v)| format!("{k} {}", v.as_str().unwrap_or("?"))).collect::<Vec<_>>().join(", "))
            .unwrap_or_default(),
        started.elapsed().as_secs_f64()
    );
    let md = peers::report::write(&out, &rows, &local.machine, &header)?;
    println!("{md}");
    println!("files in {}", out.display());
    let unmet = peers::report::unmet(&rows);
    if a.check && !unmet.is_empty() {
        bail!("{} stage(s) missed their goal:\n  {}", unmet.len(), unmet.join("\n  "));
    }
    Ok(())
}
