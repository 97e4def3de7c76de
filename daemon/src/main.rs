//! `atid`, the ATI daemon's command line.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use ati_core::calibration::ope::{TablePolicy, evaluate};
use ati_core::calibration::table::LookupTable;
use ati_core::envelope::clamp_names;
use ati_core::{Proposal, Setting};
use ati_runtime::EpisodeLoop;
use atid::config::{self, Config};
use atid::serve::{ServeOptions, serve};
use atid::store::Store;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "atid", version, about = "ATI daemon: sensor-first L1 reflex, L2 calibration, L3/L4 routing")]
struct Cli {
    /// Configuration file (default: `$XDG_CONFIG_HOME/atid/atid.toml`, else `/etc/atid/atid.toml`,
    /// else the embedded atid.toml that `atid config` prints; `embedded`: that one, always).
    #[arg(long, global = true, env = "ATI_CONFIG")]
    config: Option<PathBuf>,
    /// SQLite store (overrides `[store] path`).
    #[arg(long, global = true, env = "ATI_DB")]
    db: Option<PathBuf>,
    /// Log lines as text or as JSON objects (overrides `[log] format`).
    #[arg(long, global = true, env = "ATI_LOG_FORMAT", value_enum)]
    log_format: Option<config::LogFormat>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run every modality's closed loop (the main job).
    Serve {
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
        /// be given with `--agent`); `sim` (the default) keeps the configured source.
        #[arg(long, value_name = "sim|adb[:SERIAL]")]
        camera: Option<String>,
        /// The agent jar to push and start on the phone when none is running (with `--camera adb`).
        #[arg(long, value_name = "JAR")]
        agent: Option<PathBuf>,
        /// Record every modality's raw inputs and decisions into this folder, for `atid replay`.
        #[arg(long, value_name = "DIR")]
        record: Option<PathBuf>,
    },
    /// Replay a recording (`serve --record DIR`) through the loop on the simulated clock, with
    /// its configuration or `--config`, and compare the decisions with the recorded ones.
    Replay {
        /// The recording's folder.
        dir: PathBuf,
        /// Where the replay's trace, comparison (comparison.md, comparison.json) and, without
        /// `--db`, its store go (default: DIR/replay).
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        rerun: atid::rerun_sink::RerunArgs,
    },
    /// Validate the configuration and device specs, and describe them.
    Check {
        /// Extra device spec files to validate.
        devices: Vec<PathBuf>,
    },
    /// Print the embedded default configuration.
    Config,
    /// One L1/L2 decision for given readings: the baseline, the enforced setting and what L1 clamped.
    Enforce {
        /// Modality from the config.
        #[arg(long, default_value = "camera")]
        modality: String,
        /// A reading, `signal=value` in canonical units (repeat for each signal).
        #[arg(long = "reading", value_parser = parse_kv)]
        readings: Vec<(String, f64)>,
        /// Propose raw grid indices (comma-separated), instead of the L1 baseline.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        propose: Option<Vec<i32>>,
    },
    /// Show, export or import a modality's lookup table.
    Table {
        #[command(subcommand)]
        op: TableOp,
    },
    /// List the runs in the store (JSON lines).
    Runs,
    /// A new token for `[[server.tokens]]`: prints the token (for the client) and the lines to add
    /// to the config (its SHA-256: the config holds no secret).
    Token {
        #[arg(long, value_enum, default_value = "read")]
        scope: atid::api::auth::Scope,
    },
    /// The paper's experiments.
    Bench {
        #[command(subcommand)]
        which: BenchCmd,
    },
    /// Talk to an L4 server over the Open Inference Protocol (v2).
    L4 {
        #[command(subcommand)]
        op: L4Op,
    },
    /// A phone over adb.
    Phone {
        #[command(subcommand)]
        op: PhoneOp,
    },
    /// Load a running `atid serve` on this machine for a fixed time (Decide callers, streams,
    /// telemetry subscribers, dashboard pollers) after watching it idle; prints a Markdown report
    /// (`--json`: JSON).
    Load {
        /// The daemon's gRPC address (loopback only).
        #[arg(long, default_value = "127.0.0.1:50051")]
        grpc: std::net::SocketAddr,
        /// The daemon's HTTP address (loopback only).
        #[arg(long, default_value = "127.0.0.1:8080")]
        http: std::net::SocketAddr,
        /// Bearer token, if the daemon's reads need one (`ATI_TOKEN`).
        #[arg(long, env = "ATI_TOKEN", default_value = "")]
        token: String,
        /// The daemon's pid, to sample its memory and descriptors.
        #[arg(long)]
        pid: Option<u32>,
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Idle seconds watched before the load.
        #[arg(long, default_value_t = 20.0)]
        baseline_seconds: f64,
        /// Closed-loop Decide callers.
        #[arg(long, default_value_t = 32)]
        callers: usize,
        /// gRPC connections the callers, streams and subscribers share.
        #[arg(long, default_value_t = 4)]
        connections: usize,
        #[arg(long, default_value_t = 16)]
        streams: usize,
        #[arg(long, default_value_t = 100.0)]
        stream_hz: f64,
        #[arg(long, default_value_t = 8)]
        subscribers: usize,
        /// Dashboard pollers (what an open page asks: the live cards, the camera frame, table, QV, /metrics).
        #[arg(long, default_value_t = 4)]
        pollers: usize,
        #[arg(long, default_value_t = 5.0)]
        poll_hz: f64,
        #[arg(long)]
        json: bool,
    },
    /// Check what this machine gives the daemon: ONNX Runtime, models and data, audio input, adb,
    /// the store, the ports. Exits non-zero when `serve` would fail.
    Doctor {
        #[arg(long)]
        json: bool,
    },
    /// The models and data built into this binary.
    Data {
        #[command(subcommand)]
        op: DataOp,
    },
    /// Audio input through cpal.
    Audio {
        #[command(subcommand)]
        op: AudioOp,
    },
    /// Score the stored lookup table (or a JSON table) on logged decisions with IPS and SNIPS.
    Ope {
        #[arg(long, default_value = "camera")]
        modality: String,
        /// Only decisions of this run.
        #[arg(long)]
        run: Option<i64>,
        /// A table exported as JSON, instead of the stored one.
        #[arg(long)]
        table: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
// Parsed once at start-up: the size of the largest variant costs nothing.
#[allow(clippy::large_enum_variant)]
enum BenchCmd {
    /// The camera lap benchmark (§5): 4 sensing × 3 inference configurations over every scene.
    Laps(LapsArgs),
    /// IMU filters on real recordings: fixed gains vs the L2-tuned filter, against each device's reference.
    Imu(ImuArgs),
    /// The smart cochlea (§6.1): keyword spotting through passive AGC, L1 and L1/L2 in noise.
    Cochlea(CochleaArgs),
    /// ATI beside what a user would pick instead (Python, OpenCV, onnxruntime, ahrs, imufusion, a
    /// grpcio server), interleaved in one run, with floors, goals and scaling curves: writes
    /// OUT/peers.md, .csv, .json, curves.csv and curve_*.png.
    Peers(PeersArgs),
}

#[derive(clap::Args)]
struct PeersArgs {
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

#[derive(Subcommand)]
enum PhoneOp {
    /// Reach the camera agent through adb (pushing and starting it if `--agent` is given and none
    /// runs), print its hello and camera, set one exposure and ISO and time the first frame that
    /// applied them; prints JSON.
    Probe {
        /// The device's serial (`adb devices`); "" takes the only one attached.
        #[arg(long, default_value = "")]
        serial: String,
        /// The adb server (default 127.0.0.1:$ANDROID_ADB_SERVER_PORT, else 5037).
        #[arg(long)]
        server: Option<String>,
        /// `HOST:PORT` to `adb connect` first.
        #[arg(long, default_value = "")]
        connect: String,
        #[arg(long, default_value = "ati-camera")]
        socket: String,
        /// The agent jar to push and start if none runs.
        #[arg(long)]
        agent: Option<PathBuf>,
        #[arg(long, default_value_t = 10.0)]
        exposure_ms: f64,
        #[arg(long, default_value_t = 400)]
        iso: i32,
        /// Ask for the phone's own auto exposure instead of `--exposure-ms`/`--iso`, and report
        /// the frame `--ae-frames` after the first one under AE too.
        #[arg(long)]
        ae: bool,
        #[arg(long, default_value_t = 30)]
        ae_frames: u64,
        #[arg(long, default_value_t = 10_000)]
        timeout_ms: u64,
    },
}

#[derive(Subcommand)]
enum L4Op {
    /// ServerLive, ModelReady, ModelMetadata, then ModelInfer on an image; prints JSON.
    Probe {
        /// `grpc://HOST:PORT` (or `http://HOST:PORT`).
        #[arg(long)]
        url: String,
        #[arg(long, default_value = "imagenet-l4")]
        model: String,
        /// A PNG or JPEG to classify.
        #[arg(long)]
        image: PathBuf,
        /// Deadline per call, ms.
        #[arg(long, default_value_t = 5000)]
        deadline_ms: u64,
    },
}

#[derive(clap::Args)]
struct ImuArgs {
    /// Output directory for table.md and table.csv.
    /// (default: docs/results/imu)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Folder with the recordings (default: the shipped data/imu).
    #[arg(long)]
    data: Option<PathBuf>,
    /// L2 learning passes over each recording before its infer pass (500: every context the
    /// shipped recordings visit consolidates under the default rule).
    #[arg(long, default_value_t = 500)]
    passes: u32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Args)]
struct CochleaArgs {
    /// Output directory for table.md, table.csv, results.json and accuracy.png.
    /// (default: docs/results/cochlea; with --quick, out/cochlea-quick)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Keyword models (stems in models/kws), comma-separated.
    #[arg(long, default_value = "tflite_micro_speech,keyword_spotting_mobilenetv2", value_delimiter = ',')]
    models: Vec<String>,
    /// L2 training sessions (4 utterances each; 15000 = 60 000 utterances, what the default rule
    /// needs to consolidate every context the bench trains: the rarest, a loud talker in a clean
    /// room, consolidated after 37 424 for the MobileNetV2 spotter in docs/results/cochlea).
    #[arg(long, default_value_t = 15000)]
    train_sessions: usize,
    /// Test sessions per strategy (4 utterances each).
    #[arg(long, default_value_t = 60)]
    test_sessions: usize,
    /// A smoke run: one speed, 40 training and 10 test sessions.
    #[arg(long)]
    quick: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Args)]
struct LapsArgs {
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

#[derive(Subcommand)]
enum DataOp {
    /// Write the embedded models and data into a data directory (default: `$XDG_DATA_HOME/atid`).
    Install { dir: Option<PathBuf> },
    /// Where models and data are searched, in order, and what is embedded.
    List,
}

#[derive(Subcommand)]
enum AudioOp {
    /// The host's input devices and the configurations each supports (for `serve --mic DEVICE`).
    Devices,
}

#[derive(Subcommand)]
enum TableOp {
    Show {
        #[arg(long, default_value = "camera")]
        modality: String,
    },
    Export {
        #[arg(long, default_value = "camera")]
        modality: String,
        #[arg(long)]
        out: PathBuf,
    },
    Import {
        #[arg(long, default_value = "camera")]
        modality: String,
        #[arg(long)]
        file: PathBuf,
    },
}

/// Where a bench writes when `--out` is not given: `docs/results/NAME`, the results the docs
/// quote; a smoke run (`--quick`) goes to `out/NAME-quick` instead, so it never replaces them.
fn results_dir(out: &Option<PathBuf>, name: &str, quick: bool) -> PathBuf {
    out.clone().unwrap_or_else(|| if quick { PathBuf::from(format!("out/{name}-quick")) } else { PathBuf::from("docs/results").join(name) })
}

impl ImuArgs {
    fn out(&self) -> PathBuf {
        results_dir(&self.out, "imu", false)
    }
}

impl CochleaArgs {
    fn out(&self) -> PathBuf {
        results_dir(&self.out, "cochlea", self.quick)
    }
}

impl LapsArgs {
    fn out(&self) -> PathBuf {
        results_dir(&self.out, if self.camera == "sim" { "laps" } else { "device" }, self.quick)
    }
}

fn parse_kv(s: &str) -> Result<(String, f64), String> {
    let (k, v) = s.split_once('=').ok_or_else(|| format!("expected signal=value, got `{s}`"))?;
    let v: f64 = v.trim().parse().map_err(|e| format!("`{v}` is not a number: {e}"))?;
    Ok((k.trim().to_string(), v))
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("atid: error: {}", report(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes, each said once: a cause whose text its parent already contains (sqlx
/// wraps SQLite's message and also returns it as the source) is left out.
fn report(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    // `--config embedded` (or ATI_CONFIG=embedded): the embedded default, whatever config files exist.
    let embedded = cli.config.as_deref() == Some(std::path::Path::new("embedded"));
    let explicit = cli.config.clone().filter(|_| !embedded);
    let config_file = if embedded { None } else { explicit.clone().or_else(config::discover) };
    let cfg = match &config_file {
        Some(p) => Config::load(p)?,
        None => Config::embedded()?,
    };
    let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| cfg.log.filter.clone());
    // Colours only on a terminal: a log file or a pipe gets plain `key=value` lines.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let logs = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match cli.log_format.unwrap_or(cfg.log.format) {
        config::LogFormat::Text => logs.with_ansi(ansi).init(),
        config::LogFormat::Json => logs.json().with_current_span(false).init(),
    }
    tracing::debug!(config = %config_file.as_deref().map_or_else(|| config::DEFAULT_NAME.to_string(), |p| p.display().to_string()), "configuration");
    let db = cli.db.clone().unwrap_or_else(|| cfg.store.path.clone());
    let (config_path, explicit_db) = (explicit, cli.db.clone());
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        match cli.cmd {
            Cmd::Config => {
                print!("{}", config::DEFAULT);
                Ok(())
            }
            Cmd::Check { devices } => check(&cfg, &devices),
            Cmd::Replay { dir, out, rerun } => {
                let out = out.unwrap_or_else(|| dir.join("replay"));
                // Everything is checked before any store is opened or written.
                let p = atid::replay::prepare(&dir, config_path.as_deref(), &out)?;
                let db = match &explicit_db {
                    Some(db) => db.clone(),
                    None => atid::replay::fresh_store(&p)?,
                };
                let store = Store::open(&db).await?;
                let report = atid::replay::run(&p, &store, rerun.sink()).await?;
                let md = report.markdown(&dir);
                std::fs::write(out.join("comparison.md"), &md)?;
                std::fs::write(out.join("comparison.json"), serde_json::to_string_pretty(&report)?)?;
                print!("{md}");
                println!("\nreplay: run {} in {}; traces and comparison in {}", report.run, db.display(), out.display());
                Ok(())
            }
            Cmd::Serve { duration, sim_time, grpc, http, rerun, token, mic, camera, agent, record } => {
                let mut cfg = cfg;
                match camera.as_deref() {
                    None | Some("sim") => {}
                    Some(c) if c == "adb" || c.starts_with("adb:") => {
                        let agent = agent.map(|a| std::path::absolute(&a).unwrap_or(a));
                        if cfg.use_phone_camera(c.strip_prefix("adb:").unwrap_or(""), agent.as_deref()) == 0 {
                            bail!("--camera adb: no camera modality with a `sim_camera` source in the configuration");
                        }
                    }
                    Some(other) => bail!("--camera `{other}`: expected sim, adb or adb:SERIAL"),
                }
                if let Some(dev) = &mic
                    && cfg.use_live_audio(Some(dev.as_str()).filter(|d| !d.is_empty())) == 0 {
                        bail!("--mic: no audio modality with a `scenario` or `wav` source in the configuration");
                    }
                let duration = duration.map(|d| {
                    if d.is_finite() && d >= 0.0 { Ok(Duration::from_secs_f64(d)) } else { bail!("--duration must be >= 0") }
                });
                let opts = ServeOptions { duration: duration.transpose()?, sim_time, grpc, http, rerun: rerun.sink(), token, record, ..ServeOptions::default() };
                let store = Store::open(&db).await?;
                let s = serve(&cfg, &store, &opts).await?;
                let each: Vec<String> = s.per_modality.iter().map(|(m, f, l3)| format!("{m} {f}/{l3}")).collect();
                println!(
                    "run {}: {} frames, {} L3 inferences, {} decisions logged ({} frames clamped by L1, {} bad readings held) in {}; frames/L3 per modality: {}",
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
            Cmd::Doctor { json } => {
                let checks = atid::doctor::run(&cfg, config_file.as_deref(), &db).await;
                if json {
                    println!("{}", serde_json::to_string_pretty(&checks)?);
                } else {
                    print!("{}", atid::doctor::render(&checks));
                }
                if checks.iter().any(|c| c.status == atid::doctor::Status::Fail) {
                    bail!("some checks failed");
                }
                Ok(())
            }
            Cmd::Data { op } => data(&cfg, op),
            Cmd::Audio { op: AudioOp::Devices } => audio_devices(),
            Cmd::Enforce { modality, readings, propose } => enforce(&cfg, &modality, &readings, propose.as_deref()),
            Cmd::Table { op } => table(&cfg, &db, op).await,
            Cmd::Ope { modality, run, table } => ope(&cfg, &db, &modality, run, table).await,
            Cmd::Load { grpc, http, token, pid, seconds, baseline_seconds, callers, connections, streams, stream_hz, subscribers, pollers, poll_hz, json } => {
                let spec = atid::load::LoadSpec { grpc, http, token, pid, seconds, baseline_seconds, callers, connections, streams, stream_hz, subscribers, pollers, poll_hz };
                let r = atid::load::run(&spec).await?;
                if json {
                    println!("{}", serde_json::to_string(&r)?);
                } else {
                    print!("{}", r.markdown(&spec));
                }
                Ok(())
            }
            Cmd::Bench { which: BenchCmd::Laps(args) } => bench_laps(&cfg, &db, args).await,
            Cmd::Bench { which: BenchCmd::Peers(a) } => bench_peers(a).await,
            Cmd::Phone { op: PhoneOp::Probe { serial, server, connect, socket, agent, exposure_ms, iso, ae, ae_frames, timeout_ms } } => {
                use ati_phone::link::{LinkConfig, Wanted};
                use ati_phone::probe::Ask;
                if !(exposure_ms.is_finite() && exposure_ms > 0.0) || iso <= 0 {
                    bail!("--exposure-ms and --iso must be positive");
                }
                let cfg = LinkConfig { server: server.unwrap_or_else(ati_phone::adb::default_server), serial, connect, socket, agent: agent.map(|a| std::path::absolute(&a).unwrap_or(a)) };
                let ask = if ae { Ask::Ae { frames: ae_frames } } else { Ask::Manual(Wanted { exposure_ns: (exposure_ms * 1e6).round() as i64, iso, ae: false }) };
                let p = ati_phone::probe::probe(&cfg, ask, Duration::from_millis(timeout_ms)).await?;
                let applied = |f: &ati_phone::bridge::Frame| {
                    let a = f.applied.unwrap_or_default();
                    serde_json::json!({"frame": f.frame_number, "width": f.width, "height": f.height, "exposure_ms": a.exposure_ns as f64 * 1e-6, "iso": a.iso, "frame_duration_ms": a.frame_duration_ns as f64 * 1e-6, "ae": a.ae, "control": a.control_id})
                };
                let c = &p.camera;
                println!(
                    "{}",
                    serde_json::json!({
                        "serial": p.serial, "model": p.hello.model, "android": p.hello.android, "agent": p.hello.software,
                        "camera": {"id": c.id, "facing": c.facing, "manual_sensor": c.manual_sensor, "width": c.width, "height": c.height,
                                   "exposure_ms": [c.exposure_min_ns as f64 * 1e-6, c.exposure_max_ns as f64 * 1e-6], "iso": [c.iso_min, c.iso_max], "pipeline_depth": c.pipeline_depth},
                        "asked": if ae { serde_json::json!({"ae": true}) } else { serde_json::json!({"exposure_ms": exposure_ms, "iso": iso}) },
                        "first_frame": p.first.as_ref().map(applied),
                        "applied_frame": p.applied.as_ref().map(|(f, _)| applied(f)),
                        "settled_frame": p.settled.as_ref().map(applied),
                        "settings_to_frame_ms": p.applied.as_ref().map(|(_, d)| d.as_secs_f64() * 1e3),
                        "frames": p.frames, "sensor_samples": p.sensor_samples,
                    })
                );
                if p.applied.is_none() {
                    bail!("no frame applied the setting within {timeout_ms} ms ({} frames seen)", p.frames);
                }
                if ae && ae_frames > 0 && p.settled.is_none() {
                    bail!("AE ran, but {ae_frames} more frames did not come within {timeout_ms} ms ({} frames seen)", p.frames);
                }
                Ok(())
            }
            Cmd::L4 { op: L4Op::Probe { url, model, image, deadline_ms } } => {
                use ati_l4::client::{BreakerConfig, L4Client};
                let frame = ati_camera::photo::Frame::load(&image)?;
                let c = L4Client::new(&url, &model, BreakerConfig::default())?;
                let d = Duration::from_millis(deadline_ms);
                let live = c.live(d).await?;
                let ready = c.model_ready(d).await?;
                let md = c.metadata(d).await?;
                let a = c.classify(frame.width, frame.height, frame.rgb, d).await?;
                let inputs: Vec<_> = md.inputs.iter().map(|t| serde_json::json!({"name": t.name, "datatype": t.datatype, "shape": t.shape})).collect();
                println!(
                    "{}",
                    serde_json::json!({
                        "live": live, "ready": ready, "model": md.name, "platform": md.platform, "inputs": inputs,
                        "label": a.label, "class_id": a.class_id, "confidence": a.confidence, "latency_ms": a.latency.as_secs_f64() * 1e3,
                    })
                );
                Ok(())
            }
            Cmd::Bench { which: BenchCmd::Imu(a) } => {
                let out = a.out();
                let opts = atid::bench::imu::ImuBenchOptions {
                    data: or_asset(&cfg, a.data, "data/imu")?,
                    out: out.clone(),
                    passes: a.passes,
                    seed: a.seed,
                    strategy: l2_of(&cfg, "imu").0,
                    consolidation: l2_of(&cfg, "imu").1,
                };
                let run = atid::bench::imu::run(&opts)?;
                println!("{} configurations on {} recordings; wrote {}/table.md and table.csv", run.rows.len(), run.learned.len(), out.display());
                Ok(())
            }
            Cmd::Bench { which: BenchCmd::Cochlea(a) } => {
                let out = a.out();
                let opts = atid::bench::cochlea::CochleaOptions {
                    out: out.clone(),
                    models: asset_dir(&cfg, "models/kws")?,
                    data: asset_dir(&cfg, "data/audio")?,
                    model_stems: a.models,
                    train_sessions: if a.quick { 40 } else { a.train_sessions },
                    test_sessions: if a.quick { 10 } else { a.test_sessions },
                    quick: a.quick,
                    seed: a.seed,
                    strategy: l2_of(&cfg, "cochlea").0,
                    consolidation: l2_of(&cfg, "cochlea").1,
                };
                let run = atid::bench::cochlea::run(&opts)?;
                for m in &run.runs {
                    for r in &m.rows {
                        println!("{}: {:<12} accuracy {:5.1} %  SNR gain {:+.2} dB  clipped {}", m.model, r.strategy, r.accuracy, r.snr_gain_db, r.clipped_samples);
                    }
                }
                println!("wrote {}/table.md, table.csv, results.json, accuracy.png in {:.1} s", out.display(), run.wall_s);
                Ok(())
            }
            Cmd::Token { scope } => {
                let (token, lines) = atid::api::auth::new_token(scope);
                println!("token: {token}\n\n# add to atid.toml:\n{lines}");
                Ok(())
            }
            Cmd::Runs => {
                let store = Store::open(&db).await?;
                for r in store.runs().await? {
                    println!("{}", serde_json::to_string(&r)?);
                }
                Ok(())
            }
        }
    })
}

fn runtime_for(cfg: &Config, modality: &str) -> Result<EpisodeLoop> {
    let m = cfg.modalities.iter().find(|m| m.name == modality).with_context(|| {
        let known: Vec<&str> = cfg.modalities.iter().map(|m| m.name.as_str()).collect();
        format!("unknown modality `{modality}` (configured: {})", known.join(", "))
    })?;
    Ok(m.episode_loop()?)
}

fn check(cfg: &Config, extra: &[PathBuf]) -> Result<()> {
    for m in &cfg.modalities {
        let rt = m.episode_loop()?;
        let env = rt.reflex.envelope();
        println!("modality `{}`: device `{}` ({}), envelope {:016x}, source `{}`", m.name, env.device(), rt.device_file, env.id(), m.kind());
        for s in env.signals() {
            println!("  signal {:<10} [{}, {}] {}", s.name, s.min, s.max, s.unit);
        }
        for k in env.knobs() {
            println!("  knob   {:<10} {} steps, {} … {} {}", k.name, k.grid.len(), k.grid.min(), k.grid.max(), k.unit);
        }
        println!(
            "  L2: {} contexts × {} arms on {:?}, strategy {:?}, mode {:?}",
            rt.l2.contexts.len(),
            rt.l2.arms.len(),
            rt.l2.arms.knob_names(),
            m.strategy,
            m.mode
        );
    }
    println!("backends:");
    for (kind, about) in atid::backends::registry().kinds() {
        println!("  {kind:<11} {about}");
    }
    for p in extra {
        let r = ati_core::Reflex::load(p)?;
        println!("{}: ok (device `{}`, {} knobs)", p.display(), r.envelope().device(), r.envelope().knobs().len());
    }
    Ok(())
}

fn enforce(cfg: &Config, modality: &str, readings: &[(String, f64)], propose: Option<&[i32]>) -> Result<()> {
    let rt = runtime_for(cfg, modality)?;
    let env = rt.reflex.envelope();
    let named: Vec<(&str, f64)> = readings.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    let r = env.readings_named(&named)?;
    let baseline = rt.reflex.baseline(&r, None);
    let proposal = match propose {
        Some(idx) => Proposal::new(idx).with_context(|| format!("at most {} indices", ati_core::knob::MAX_KNOBS))?,
        None => baseline,
    };
    let e = rt.reflex.enforce(&proposal, &r, None);
    let s: Setting = e.setting();
    let view = env.view(&proposal, &e);
    let knobs: Vec<_> = env
        .knobs()
        .iter()
        .zip(view.knobs())
        .enumerate()
        .map(|(k, (knob, v))| {
            serde_json::json!({
                "knob": knob.name, "unit": knob.unit.symbol,
                "proposed": proposal.indices().get(k), "index": v.index, "value": v.value,
                "clamped": clamp_names(v.clamped),
            })
        })
        .collect();
    let out = serde_json::json!({
        "modality": modality,
        "context": rt.l2.contexts.decompose(rt.l2.contexts.context(&r)),
        "safe": env.is_safe(&s, &r),
        "knobs": knobs,
        "violations": e.violations,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

async fn table(cfg: &Config, db: &std::path::Path, op: TableOp) -> Result<()> {
    let store = Store::open(db).await?;
    match op {
        TableOp::Show { modality } => {
            let rt = runtime_for(cfg, &modality)?;
            let b = &rt.l2.bandit;
            let t = store.load_table(&modality, b.contexts(), b.arms()).await?;
            println!("{modality}: {} of {} contexts consolidated", t.consolidated(), t.contexts);
            for (c, e) in t.entries.iter().enumerate() {
                if let Some(e) = e {
                    let bins = rt.l2.contexts.decompose(c as u16);
                    println!("  context {c:>3} {bins:?}: arm {} {:?}, value {:.3}, visits {}", e.arm, rt.l2.arms.offsets(e.arm), e.value, e.visits);
                }
            }
        }
        TableOp::Export { modality, out } => {
            let rt = runtime_for(cfg, &modality)?;
            let b = &rt.l2.bandit;
            let t = store.load_table(&modality, b.contexts(), b.arms()).await?;
            std::fs::write(&out, serde_json::to_string_pretty(&t)?).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
        TableOp::Import { modality, file } => {
            let rt = runtime_for(cfg, &modality)?;
            let t = read_table(&file)?;
            let b = &rt.l2.bandit;
            t.validate(b.contexts(), b.arms()).with_context(|| format!("{}", file.display()))?;
            store.register_policy(&modality, rt.reflex.envelope().device(), b.contexts(), b.arms()).await?;
            let arms = rt.l2.arms.clone();
            store.save_table(&modality, &t, &|a| arms.offsets(a).to_vec()).await?;
            println!("imported {} entries into `{modality}`", t.consolidated());
        }
    }
    Ok(())
}

fn data(cfg: &Config, op: DataOp) -> Result<()> {
    match op {
        DataOp::Install { dir } => {
            let dir = match dir {
                Some(d) => d,
                None => atid::assets::user_data_dir().context("no HOME or XDG_DATA_HOME: name the folder, `atid data install DIR`")?,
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

fn audio_devices() -> Result<()> {
    let inputs = ati_audio::source::describe_inputs()?;
    println!("host {}; default input: {}", inputs.host, inputs.default.as_deref().unwrap_or("none"));
    for (d, configs) in inputs.devices {
        println!("{}  (id {})", d.name, if d.id.is_empty() { "?" } else { &d.id });
        match configs {
            Ok(cs) if cs.is_empty() => println!("    no configuration offered"),
            Ok(cs) => {
                // A device lists one range per channel count and format: one line per rate range
                // and channel span, with its formats.
                // (min Hz, max Hz, fewest channels, most channels) → formats.
                type Span = (u32, u32, u16, u16);
                let mut lines: Vec<(Span, Vec<String>)> = Vec::new();
                for c in &cs {
                    let (lo, hi) = cs
                        .iter()
                        .filter(|o| (o.min_hz, o.max_hz, &o.format) == (c.min_hz, c.max_hz, &c.format))
                        .fold((u16::MAX, 0), |(lo, hi), o| (lo.min(o.channels), hi.max(o.channels)));
                    let key = (c.min_hz, c.max_hz, lo, hi);
                    match lines.iter_mut().find(|(k, _)| *k == key) {
                        Some((_, f)) if !f.contains(&c.format) => f.push(c.format.clone()),
                        Some(_) => {}
                        None => lines.push((key, vec![c.format.clone()])),
                    }
                }
                for ((min_hz, max_hz, lo, hi), formats) in lines {
                    let ch = if lo == hi { lo.to_string() } else { format!("{lo}-{hi}") };
                    println!("    {ch} ch, {min_hz}-{max_hz} Hz: {}", formats.join(", "));
                }
            }
            Err(e) => println!("    cannot list its configurations: {e}"),
        }
    }
    Ok(())
}

fn asset_dir(cfg: &Config, rel: &str) -> Result<PathBuf> {
    Ok(cfg.assets().resolve(std::path::Path::new(rel))?)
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

async fn bench_peers(a: PeersArgs) -> Result<()> {
    use atid::bench::peers;
    let started = std::time::Instant::now();
    let root = std::path::absolute(&a.root)?;
    // Absolute once, here: child processes (MLServer) start in folders under it.
    let out = std::path::absolute(&a.out)?;
    let opts =
        peers::PeersOptions { root: root.clone(), python: a.python.clone(), out: out.clone(), rounds: a.rounds, samples: a.samples, no_curves: a.no_curves };
    let local = tokio::task::block_in_place(|| peers::run_local(&opts))?;
    let (mut rows, mut curves) = (local.rows, local.curves);
    if !a.no_control {
        let co = atid::peers::ControlOptions {
            root: root.clone(),
            python: a.python,
            out: out.clone(),
            seconds: a.seconds,
            rounds: 2,
            rate: a.rate,
            rss_seconds: a.rss_seconds,
        };
        let (r, c) = atid::peers::run(&co, local.machine.loopback_rtt_ns).await?;
        rows.extend(r);
        curves.extend(c);
        rows.extend(atid::peers::l4::run(&co).await?);
    }
    if !a.no_curves {
        curves.push(atid::peers::laps_vs_workers(&root, &out, &[1, 2, 4]).await?);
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

async fn bench_laps(cfg: &Config, db: &std::path::Path, a: LapsArgs) -> Result<()> {
    let out = a.out();
    use atid::bench::{laps, report, sweep};
    match a.camera.clone().as_str() {
        "sim" => {}
        c if c == "adb" || c.starts_with("adb:") => return bench_device(cfg.clone(), c.strip_prefix("adb:").unwrap_or(""), a).await,
        other => bail!("--camera `{other}`: expected sim, adb or adb:SERIAL"),
    }
    if a.sweep {
        let opts = sweep::SweepOptions {
            out: out.clone(),
            scenes: or_asset(cfg, a.scenes, "data/scenes")?,
            models: or_asset(cfg, a.models, "models/efficientnet-lite0")?,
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
        scenes: or_asset(cfg, a.scenes, "data/scenes")?,
        models: or_asset(cfg, a.models, "models/efficientnet-lite0")?,
        db: db.to_path_buf(),
        laps: if a.quick { 4 } else { a.laps },
        train_laps: if a.quick { 12 } else { a.train_laps },
        train_scene: a.train_scene,
        seed: a.seed,
        light,
        ablation_tau: a.ablation.is_some(),
        workers: a.workers,
        max_scenes: a.quick.then_some(2),
        strategy: l2_of(cfg, "camera").0,
        consolidation: l2_of(cfg, "camera").1,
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
    println!("wall time {:.1} s; run {} recorded in {}; files in {}", run.wall_s, run.run_id, db.display(), out.display());
    Ok(())
}

/// `atid bench laps --camera adb`: the configuration's camera on the phone, alone, with a fresh
/// L2 and its own store in `--out`.
async fn bench_device(mut cfg: Config, serial: &str, a: LapsArgs) -> Result<()> {
    let out = a.out();
    use atid::bench::device;
    let agent = a.agent.map(|p| std::path::absolute(&p).unwrap_or(p));
    cfg.use_phone_camera(serial, agent.as_deref());
    cfg.modalities.retain(|m| m.kind() == "adb");
    cfg.modalities.truncate(1);
    let Some(name) = cfg.modalities.first().map(|m| m.name.clone()) else {
        bail!("--camera adb: the configuration has no camera modality (a `sim_camera` or `adb` source)");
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
    let config = serde_json::json!({ "modality": name, "train_episodes": opts.train_episodes, "blocks": opts.blocks, "labels": opts.labels });
    let run_id = store.begin_run("bench-laps-device", None, &config.to_string()).await?;
    let router = atid::hub::router_config(&cfg);
    let run = {
        let m = m.clone();
        let bus = bus.clone();
        let opts = opts.clone();
        tokio::task::spawn_blocking(move || device::run(&m.core, &bus, router, &opts)).await?
    };
    let run = match run {
        Ok(r) => r,
        Err(e) => {
            let _ = store.finish_run(run_id, "failed").await;
            return Err(e.into());
        }
    };
    // Every episode's decision as the loop made it (the row `serve` logs).
    let decisions: Vec<atid::store::LoggedDecision> =
        run.training.iter().chain(run.warmups.iter().chain(&run.evaluation)).filter_map(|s| s.decision.clone()).collect();
    store.log_decisions(run_id, &name, &decisions).await?;
    let arms = run.trained.arms.clone();
    store.save_table(&name, run.trained.bandit.table(), &|x| arms.offsets(x).to_vec()).await?;
    store.save_stats(&name, &run.trained.bandit).await?;
    store.finish_run(run_id, "finished").await?;
    store.checkpoint().await?;
    let md = run.write(&out)?;
    println!("{md}");
    println!("wall time {:.1} s; run {run_id} (decisions, the trained table) in {}; files in {}", run.wall_s, db.display(), out.display());
    Ok(())
}

fn read_table(p: &std::path::Path) -> Result<LookupTable> {
    let s = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_str(&s).with_context(|| format!("{} is not a lookup table", p.display()))
}

async fn ope(cfg: &Config, db: &std::path::Path, modality: &str, run: Option<i64>, file: Option<PathBuf>) -> Result<()> {
    let rt = runtime_for(cfg, modality)?;
    let store = Store::open(db).await?;
    let b = &rt.l2.bandit;
    let t = match file {
        Some(p) => read_table(&p)?,
        None => store.load_table(modality, b.contexts(), b.arms()).await?,
    };
    t.validate(b.contexts(), b.arms())?;
    let logs = store.decisions(modality, run).await?;
    let est = evaluate(&logs, &TablePolicy { table: &t, fallback: rt.l2.arms.zero() });
    println!("{}", serde_json::to_string_pretty(&est)?);
    Ok(())
}
