//! `atid serve`: every modality's closed loop, the servers, until a signal or `--duration`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use atid::launch::Launch;
use atid::serve::{ServeOptions, serve};
use atid::store::Store;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Stop after this many seconds of loop time.
    #[arg(long)]
    duration: Option<f64>,
    /// Run on a simulated clock as fast as possible (deterministic replay).
    #[arg(long)]
    sim_time: bool,
    /// gRPC listen address (overrides `[server] grpc`; "" disables; port 0 picks a free one).
    #[arg(long)]
    grpc: Option<String>,
    /// HTTP listen address for the dashboard, REST API and /metrics (overrides `[server] http`).
    #[arg(long)]
    http: Option<String>,
    #[command(flatten)]
    rerun: atid::rerun_sink::RerunArgs,
    /// Bearer token for mutating calls (overrides `[server] token`).
    #[arg(long, env = "ATI_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// The cochlea captures live through cpal instead of its file or scenario source: the
    /// default input device, or `--mic DEVICE` (an id or description as the host lists it).
    #[arg(long, num_args = 0..=1, default_missing_value = "")]
    mic: Option<String>,
    /// `adb` or `adb:SERIAL`: the camera is a phone's, over adb (the agent must run on it, or
    /// be given with `--agent`); `sim` (the default) keeps the configured source. Each live
    /// camera backend declares the sources it stands in for.
    #[arg(long, value_name = "sim|adb[:SERIAL]")]
    camera: Option<String>,
    /// The agent jar to push and start on the phone when none is running (with `--camera adb`).
    #[arg(long, value_name = "JAR")]
    agent: Option<PathBuf>,
    /// Record every modality's raw inputs and decisions into this folder, for `atid replay`.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
}

pub async fn run(l: Launch, a: ServeArgs) -> Result<()> {
    let ServeArgs { duration, sim_time, grpc, http, rerun, token, mic, camera, agent, record } = a;
    let Launch { mut cfg, db, .. } = l;
    if let Some(c) = camera.as_deref().filter(|c| *c != "sim") {
        cfg.stand_in_camera(c, agent.as_deref()).map_err(anyhow::Error::msg)?;
    }
    if let Some(dev) = mic {
        let params: Vec<(&str, toml::Value)> = if dev.is_empty() { Vec::new() } else { vec![("device", dev.into())] };
        cfg.stand_in("mic", None, &params).map_err(anyhow::Error::msg)?;
    }
    let duration = duration.map(|d| {
        if d.is_finite() && d >= 0.0 { Ok(Duration::from_secs_f64(d)) } else { bail!("--duration must be >= 0") }
    });
    let opts = ServeOptions {
        duration: duration.transpose()?,
        sim_time,
        grpc,
        http,
        rerun: rerun.sink(),
        token,
        record,
        ..ServeOptions::default()
    };
    let store = Store::open(&db).await?;
    let s = serve(&cfg, &store, &opts).await?;
    let each: Vec<String> = s.per_modality.iter().map(|(m, f, l3)| format!("{m} {f}/{l3}")).collect();
    println!(
        "run {}: {} frames, {} L3 inferences, {} decisions logged ({} frames clamped by L1, {} bad readings held) in \
            {}; frames/L3 per modality: {}",
        s.run,
        s.frames,
        s.l3_runs,
        s.decisions,
        s.clamped,
        s.reading_faults,
        db.display(),
        each.join(", ")
    );
    Ok(())
}
