//! `atid bench laps`: the camera lap benchmark (§5) on the simulator, or the lap protocol on a
//! phone's camera through adb (`--camera adb`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use atid::config::Config;
use atid::store::Store;

#[derive(clap::Args)]
pub struct LapsArgs {
    /// Output directory for table.md, table.csv, results.json and the charts.
    /// (default: docs/results/laps; with --quick, out/laps-quick)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Laps per scene and configuration.
    #[arg(long, default_value_t = 50)]
    laps: u64,
    /// L2 training laps (§5.2 uses 270; under the default (ε, δ) rule the training context
    /// consolidated after 213 laps in docs/results/laps.md).
    #[arg(long, default_value_t = 500)]
    train_laps: u64,
    /// Scene L2 trains on (default: the first of the set).
    #[arg(long)]
    train_scene: Option<String>,
    /// Scene folder with a scenes.toml (default: the shipped photos).
    #[arg(long)]
    scenes: Option<PathBuf>,
    /// Folder with efficientnet_lite0.onnx and imagenet_labels.txt.
    #[arg(long)]
    models: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// both (half the laps bright, half dark), bright, dark, or alternating (§5.5: AE vs ATI).
    #[arg(long, default_value = "both", value_parser = ["both", "bright", "dark", "alternating"])]
    light: String,
    /// `tau`: also sweep τ_conf from 0.3 to 0.9 (§5.4).
    #[arg(long, value_parser = ["tau"])]
    ablation: Option<String>,
    /// Parallel workers (each with its own ONNX Runtime session).
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// A smoke run: 2 scenes, 4 laps each, 12 training laps.
    #[arg(long)]
    quick: bool,
    /// Instead of the matrix: L3's accuracy over exposure × ISO (full stops, 1/8000–1/30 s, ISO
    /// 50–3200) at each light, plus L1's setting and its L2 arms (`sweep.{md,csv,png}`).
    #[arg(long)]
    sweep: bool,
    /// With `--sweep`: laps per scene, light and setting.
    #[arg(long, default_value_t = 1)]
    sweep_laps: u64,
    /// Network conditions for L4, e.g. `rtt=2000,jitter=500,loss=0.1,bw=10` (ms, probability,
    /// Mbit/s): each escalation's round trip is drawn from them and lost or late answers are
    /// dropped (default: the paper's fixed 2.22 s).
    #[arg(long)]
    net: Option<ati_core::network::NetworkProfile>,
    /// Escalations go to this Open Inference Protocol v2 server (`grpc://HOST:PORT`, e.g.
    /// `ati-l4`, Triton) instead of the in-process L4; time is still accounted by `--net` or the
    /// fixed round trip.
    #[arg(long)]
    l4: Option<String>,
    /// The remote L4's model name.
    #[arg(long, default_value = "imagenet-l4")]
    l4_model: String,
    /// `sim` (the track simulator, the matrix above) or `adb` / `adb:SERIAL`: the lap protocol
    /// on a phone's camera through adb, in real time (training episodes, then blocks of the
    /// phone's AE, L1 and L1/L2). The configuration's camera modality gives the adb source.
    #[arg(long, default_value = "sim")]
    camera: String,
    /// With `--camera adb`: the agent jar to push and start when none runs.
    #[arg(long)]
    agent: Option<PathBuf>,
    /// With `--camera adb`: the ImageNet labels that count as correct for what the camera is
    /// pointed at (comma-separated short names, as data/scenes/scenes.toml writes them); without
    /// it only the lap reward is scored.
    #[arg(long, value_delimiter = ',')]
    label: Vec<String>,
    /// With `--camera adb`: L2 training episodes (learn mode, the configured strategy and rule).
    #[arg(long, default_value_t = 300)]
    train_episodes: u64,
    /// With `--camera adb`: evaluation blocks (each: a warm-up and a scored episode of AE, L1 and
    /// L1/L2, the order rotated block to block; a multiple of 3 puts each condition in each
    /// position equally often).
    #[arg(long, default_value_t = 21)]
    blocks: u64,
}

impl LapsArgs {
    fn out(&self) -> PathBuf {
        super::results_dir(&self.out, if self.camera == "sim" { "laps" } else { "device" }, self.quick)
    }
}

pub async fn run(cfg: &Config, db: &std::path::Path, a: LapsArgs) -> Result<()> {
    let out = a.out();
    use ati_bench::{laps, report, sweep};
    if a.camera != "sim" {
        return bench_device(cfg.clone(), a).await;
    }
    if a.sweep {
        let opts = sweep::SweepOptions {
            out: out.clone(),
            scenes: super::or_asset(cfg, a.scenes, "data/scenes")?,
            models: super::or_asset(cfg, a.models, "models/efficientnet-lite0")?,
            laps: a.sweep_laps,
            seed: a.seed,
            workers: a.workers,
            max_scenes: a.quick.then_some(2),
            progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        };
        let run = tokio::task::block_in_place(|| sweep::run(&opts))?;
        let track = ati_camera::track::TrackConfig::default();
        println!("{}", sweep::write(&out, &run, (track.bright_lux, track.dark_lux))?);
        println!("wall time {:.1} s; files in {}", run.wall_s, out.display());
        return Ok(());
    }
    let light = match a.light.as_str() {
        "bright" => laps::LightMode::Bright,
        "dark" => laps::LightMode::Dark,
        "alternating" => laps::LightMode::Alternating,
        _ => laps::LightMode::Both,
    };
    let opts = laps::LapsOptions {
        out: out.clone(),
        scenes: super::or_asset(cfg, a.scenes, "data/scenes")?,
        models: super::or_asset(cfg, a.models, "models/efficientnet-lite0")?,
        db: db.to_path_buf(),
        laps: if a.quick { 4 } else { a.laps },
        train_laps: if a.quick { 12 } else { a.train_laps },
        train_scene: a.train_scene,
        seed: a.seed,
        light,
        ablation_tau: a.ablation.is_some(),
        workers: a.workers,
        max_scenes: a.quick.then_some(2),
        strategy: super::l2_of(cfg, "camera").0,
        consolidation: super::l2_of(cfg, "camera").1,
        rule: cfg.router,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        network: a.net,
        remote_l4: a.l4.map(|u| (u, a.l4_model)),
    };
    let run = laps::run(&opts).await?;
    let md = if light == laps::LightMode::Alternating {
        report::write_alternating(&out, &run, &opts.rule)?
    } else {
        let mut md = report::write_matrix(&out, &run, &opts.rule)?;
        if opts.ablation_tau {
            md.push_str("\nτ_conf ablation:\n\n");
            md.push_str(&report::write_ablation(&out, &run, &opts.rule)?);
        }
        md
    };
    println!("{md}");
    println!(
        "wall time {:.1} s; run {} recorded in {}; files in {}",
        run.wall_s,
        run.run_id,
        db.display(),
        out.display()
    );
    Ok(())
}

/// `atid bench laps --camera adb`: the configuration's camera on the phone, alone, with a fresh
/// L2 and its own store in `--out`.
async fn bench_device(mut cfg: Config, a: LapsArgs) -> Result<()> {
    let out = a.out();
    use ati_bench::device;
    // KIND[:SERIAL], as `serve --camera` takes it; a configuration whose camera already is KIND is
    // used as it is.
    let kind = a.camera.split(':').next().unwrap_or_default();
    let switched = cfg.stand_in_camera(&a.camera, a.agent.as_deref());
    cfg.modalities.retain(|m| m.kind() == kind);
    cfg.modalities.truncate(1);
    let Some(name) = cfg.modalities.first().map(|m| m.name.clone()) else {
        bail!("{}", switched.err().unwrap_or_else(|| format!("--camera {kind}: no camera modality")));
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let db = out.join("device.sqlite");
    for ext in ["", "-wal", "-shm"] {
        let _ = std::fs::remove_file(format!("{}{ext}", db.display()));
    }
    let store = Store::open(&db).await?;
    let bus = std::sync::Arc::new(ati_runtime::Bus::default());
    let modalities = atid::serve::build_modalities(&cfg, &store, &bus).await?;
    let m = modalities.first().context("no modality was built")?.clone();
    let opts = device::DeviceOptions {
        train_episodes: if a.quick { 6 } else { a.train_episodes },
        blocks: if a.quick { 2 } else { a.blocks },
        labels: a.label.iter().map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect(),
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let config = serde_json::json!({ "modality": name, "train_episodes": opts.train_episodes, "blocks": opts.blocks,
        "labels": opts.labels });
    let run_id = store.begin_run("bench-laps-device", None, &config.to_string()).await?;
    let router = atid::hub::router_config(&cfg);
    let run = {
        let m = m.clone();
        let bus = bus.clone();
        let opts = opts.clone();
        tokio::task::spawn_blocking(move || device::run(&m.runtime, &bus, router, &opts)).await?
    };
    let run = match run {
        Ok(r) => r,
        Err(e) => {
            let _ = store.finish_run(run_id, "failed").await;
            return Err(e.into());
        }
    };
    // Every episode's decision as the loop made it (the row `serve` logs).
    let decisions: Vec<atid::store::LoggedDecision> = run
        .training
        .iter()
        .chain(run.warmups.iter().chain(&run.evaluation))
        .filter_map(|s| s.decision.clone())
        .collect();
    store.log_decisions(run_id, &name, &decisions).await?;
    let arms = run.trained.arms.clone();
    store.save_table(&name, run.trained.bandit.table(), &|x| arms.offsets(x).to_vec()).await?;
    store.save_stats(&name, &run.trained.bandit).await?;
    store.finish_run(run_id, "finished").await?;
    store.checkpoint().await?;
    let md = run.write(&out)?;
    println!("{md}");
    println!(
        "wall time {:.1} s; run {run_id} (decisions, the trained table) in {}; files in {}",
        run.wall_s,
        db.display(),
        out.display()
    );
    Ok(())
}
