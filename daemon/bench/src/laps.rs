//! `atid bench laps`: trains L2 on one scene in low light (§5.2), then runs every sensing strategy
//! over every scene and derives the three inference paths from the same laps (§5.3), with the τ
//! ablation (§5.4) and the alternating-light run (§5.5) as options.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use ati_camera::classifier::{Classifier, ModelError};
use ati_camera::experiment::{
    Inference, LapOptions, LapRecord, Outcome, Rig, RigConfig, Scratch, Sensing, SensingState,
};
use ati_camera::lap::LapRule;
use ati_camera::scene::{Scene, SceneError, load_scenes, short_labels};
use ati_camera::track::Light;
use ati_core::calibration::{Calibration, Consolidation, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use ati_core::{SpecError, Timestamp};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use ati_store::{LapFrameRow, LapRow, LoggedDecision, Store, StoreError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LightMode {
    /// Each scene: half its laps bright, half dark.
    Both,
    Bright,
    Dark,
    /// §5.5: AE vs ATI on the training scene, light alternating every lap.
    Alternating,
}

#[derive(Debug, Clone)]
pub struct LapsOptions {
    pub out: PathBuf,
    pub scenes: PathBuf,
    pub models: PathBuf,
    pub db: PathBuf,
    pub laps: u64,
    pub train_laps: u64,
    pub train_scene: Option<String>,
    pub seed: u64,
    pub light: LightMode,
    pub ablation_tau: bool,
    pub workers: usize,
    /// Only the first `max_scenes` scenes (quick runs).
    pub max_scenes: Option<usize>,
    pub strategy: Strategy,
    pub consolidation: Consolidation,
    pub rule: LapRule,
    pub progress: bool,
    /// Network conditions for L4 (none: the paper's fixed 2.22 s round trip).
    pub network: Option<ati_core::network::NetworkProfile>,
    /// An OIP v2 server (URL, model) that answers escalations instead of the in-process L4.
    pub remote_l4: Option<(String, String)>,
}

/// Escalations to an Open Inference Protocol v2 server, from the bench's (blocking) lap code: the
/// client lives on its own runtime and each call is handed over to it.
pub struct RemoteOip {
    rt: Option<tokio::runtime::Runtime>,
    client: std::sync::Arc<ati_l4::client::L4Client>,
    deadline: std::time::Duration,
    /// Wall-clock round trips of the answered calls, and the calls without an answer.
    pub log: Mutex<(Vec<f64>, u64)>,
}

impl RemoteOip {
    pub fn new(url: &str, model: &str, deadline: std::time::Duration) -> Result<Self, BenchError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| BenchError::Io(e.to_string()))?;
        let client = {
            let _g = rt.enter();
            ati_l4::client::L4Client::new(url, model, ati_l4::client::BreakerConfig::default())
                .map_err(|e| BenchError::Io(e.to_string()))?
        };
        Ok(Self { rt: Some(rt), client: std::sync::Arc::new(client), deadline, log: Mutex::new((Vec::new(), 0)) })
    }
}

impl Drop for RemoteOip {
    fn drop(&mut self) {
        if let Some(rt) = self.rt.take() {
            rt.shutdown_background();
        }
    }
}

impl ati_camera::experiment::RemoteL4 for RemoteOip {
    fn classify(
        &self,
        frame: &ati_camera::photo::Frame,
    ) -> Result<Option<ati_camera::classifier::Prediction>, ModelError> {
        let Some(rt) = &self.rt else { return Ok(None) };
        let (tx, rx) = std::sync::mpsc::channel();
        let (c, d, f) = (self.client.clone(), self.deadline, frame.clone());
        rt.spawn(async move {
            let _ = tx.send(c.classify(f.width, f.height, f.rgb, d).await);
        });
        let answer = rx.recv().ok().and_then(Result::ok);
        let mut log = self.log.lock().unwrap_or_else(|p| p.into_inner());
        match answer.and_then(|a| a.class_id.and_then(|c| usize::try_from(c).ok()).map(|c| (c, a))) {
            Some((class, a)) => {
                log.0.push(a.latency.as_secs_f64());
                Ok(Some(ati_camera::classifier::Prediction { class, confidence: a.confidence, margin: None }))
            }
            None => {
                log.1 += 1;
                Ok(None)
            }
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Io(String),
    #[error("{0}")]
    Invalid(String),
}

/// One training lap, for the learning curve.
#[derive(Debug, Clone, Serialize)]
pub struct TrainPoint {
    pub lap: u64,
    pub context: u16,
    pub arm: u16,
    /// The arm L1 let through on most frames (the one credited).
    pub realised: u16,
    /// Whether the lap's context held a table entry after the lap (the rule runs every lap).
    pub consolidated: bool,
    pub mean_exposure_s: f64,
    pub mean_iso: f64,
    pub max_confidence: f64,
    pub reward: Option<f64>,
    pub correct: bool,
}

/// Everything a run produced.
pub struct LapsRun {
    pub scenes: Vec<Scene>,
    pub class_names: Vec<String>,
    pub rig: Rig,
    pub train_scene: usize,
    pub training: Vec<TrainPoint>,
    pub consolidated: usize,
    pub table: ati_core::calibration::table::LookupTable,
    /// (phase, lap) in a stable order.
    pub laps: Vec<(String, LapRecord)>,
    pub run_id: i64,
    pub wall_s: f64,
    /// With `--l4`: how the remote server answered.
    pub remote_l4: Option<RemoteSummary>,
}

/// The remote L4's record over a run: answered calls and their wall-clock round trips.
#[derive(Debug, Clone, Serialize)]
pub struct RemoteSummary {
    pub url: String,
    pub model: String,
    pub answered: usize,
    pub failed: u64,
    pub mean_ms: f64,
    pub p95_ms: f64,
}

pub(crate) fn progress(n: u64, msg: &str, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(n);
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{elapsed_precise}] {bar:40} {pos}/{len} laps (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_message(msg.to_string());
    pb
}

/// One lap-running thread's own L3 session and buffers.
pub(crate) struct Worker {
    pub clf: Classifier,
    pub scratch: Scratch,
}

impl Worker {
    /// `n` workers, each with a session of `threads` ORT threads on the model in `models`.
    pub(crate) fn pool(models: &std::path::Path, n: usize, threads: usize) -> Result<Vec<Worker>, BenchError> {
        let (model, labels) = (models.join("efficientnet_lite0.onnx"), models.join("imagenet_labels.txt"));
        (0..n)
            .map(|_| Ok(Worker { clf: Classifier::load(&model, &labels, threads)?, scratch: Scratch::default() }))
            .collect()
    }
}

/// Runs every job on the pool (one thread per worker, jobs taken in order) and returns the
/// results in job order; the first error stops the remaining jobs and is returned.
pub(crate) fn on_workers<J: Sync, R: Send>(
    pool: &mut [Worker],
    jobs: &[J],
    run: impl Fn(&J, &mut Worker) -> Result<R, BenchError> + Sync,
) -> Result<Vec<R>, BenchError> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, R)>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<BenchError>> = Mutex::new(None);
    std::thread::scope(|s| {
        for w in pool.iter_mut() {
            let (next, results, failure, run) = (&next, &results, &failure, &run);
            s.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    match run(job, w) {
                        Ok(r) => results.lock().unwrap_or_else(|p| p.into_inner()).push((i, r)),
                        Err(e) => {
                            failure.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
                            next.store(jobs.len(), Ordering::Relaxed);
                            break;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|(i, _)| *i);
    Ok(results.into_iter().map(|(_, r)| r).collect())
}

/// A batch of consecutive laps of one (sensing, scene, light) with its own sensing state.
#[derive(Debug, Clone, Copy)]
struct Job {
    sensing: Sensing,
    scene: usize,
    light: Light,
    first_lap: u64,
    laps: u64,
}

pub async fn run(opts: &LapsOptions) -> Result<LapsRun, BenchError> {
    let started = Instant::now();
    if opts.laps == 0 {
        return Err(BenchError::Invalid("--laps must be at least 1".into()));
    }
    let model = opts.models.join("efficientnet_lite0.onnx");
    let labels = opts.models.join("imagenet_labels.txt");
    let workers = opts.workers.clamp(1, 8);
    let pool = Worker::pool(&opts.models, workers, if workers == 1 { 2 } else { 1 })?;
    let class_names = short_labels(pool[0].clf.labels());
    let mut scenes = load_scenes(&opts.scenes, &class_names, 480)?;
    if let Some(n) = opts.max_scenes {
        scenes.truncate(n.max(1));
    }
    let train_scene = match &opts.train_scene {
        None => 0,
        Some(name) => scenes.iter().position(|s| &s.name == name).ok_or_else(|| {
            BenchError::Invalid(format!("--train-scene `{name}` is not in {}", opts.scenes.display()))
        })?,
    };
    let reflex = ati_camera::rule::reflex("<embedded sim-camera.toml>", SIM_CAMERA)?;
    let rig_cfg = RigConfig { seed: opts.seed, network: opts.network, ..RigConfig::default() };
    let mut rig = Rig::new(rig_cfg, reflex);
    let remote = match &opts.remote_l4 {
        Some((url, model)) => {
            Some(std::sync::Arc::new(RemoteOip::new(url, model, std::time::Duration::from_secs(30))?))
        }
        None => None,
    };
    rig.remote = remote.clone().map(|r| r as std::sync::Arc<dyn ati_camera::experiment::RemoteL4>);

    let store = Store::open(&opts.db).await?;
    let config = serde_json::json!({
        "laps": opts.laps, "train_laps": opts.train_laps, "train_scene": scenes[train_scene].name,
        "light": opts.light, "seed": opts.seed, "tau_conf": opts.rule.tau_conf, "tau_valid": opts.rule.tau_valid,
        "scenes": scenes.iter().map(|s| &s.name).collect::<Vec<_>>(), "strategy": format!("{:?}", opts.strategy),
    });
    let run_id = store.begin_run("bench-laps", Some(opts.seed), &config.to_string()).await?;

    match simulate(
        opts,
        &store,
        run_id,
        started,
        rig,
        scenes,
        class_names,
        train_scene,
        pool,
        (&model, &labels),
        workers,
    )
    .await
    {
        Ok(mut run) => {
            if let (Some(r), Some((url, model))) = (&remote, &opts.remote_l4) {
                let (mut ms, failed) =
                    r.log.lock().map(|l| (l.0.iter().map(|s| s * 1e3).collect::<Vec<f64>>(), l.1)).unwrap_or_default();
                ms.sort_by(f64::total_cmp);
                let mean_ms = if ms.is_empty() { 0.0 } else { ms.iter().sum::<f64>() / ms.len() as f64 };
                let p95_ms =
                    ms.get(((ms.len() as f64 * 0.95).ceil() as usize).saturating_sub(1)).copied().unwrap_or(0.0);
                run.remote_l4 = Some(RemoteSummary {
                    url: url.clone(),
                    model: model.clone(),
                    answered: ms.len(),
                    failed,
                    mean_ms,
                    p95_ms,
                });
            }
            store.finish_run(run_id, "finished").await?;
            store.checkpoint().await?;
            Ok(run)
        }
        Err(e) => {
            // Keep the run's record honest; the original error is what the caller sees.
            let _ = store.finish_run(run_id, "failed").await;
            Err(e)
        }
    }
}

/// Training, evaluation and recording of one run (the part that can fail after the run began).
#[allow(clippy::too_many_arguments)]
async fn simulate(
    opts: &LapsOptions,
    store: &Store,
    run_id: i64,
    started: Instant,
    rig: Rig,
    scenes: Vec<Scene>,
    class_names: Vec<String>,
    train_scene: usize,
    mut pool: Vec<Worker>,
    (model, labels): (&std::path::Path, &std::path::Path),
    workers: usize,
) -> Result<LapsRun, BenchError> {
    // §5.2: L2 learns on one scene in sustained low light, in the runtime's loop (learn mode).
    let learning = ati_runtime::LoopConfig {
        strategy: opts.strategy,
        seed: opts.seed,
        mode: Mode::Learn,
        consolidation: opts.consolidation,
    };
    let mut state = SensingState::with_loop(rig.episode_loop(&learning)?);
    let max_tau = if opts.ablation_tau { 0.9f64.max(opts.rule.tau_conf) } else { opts.rule.tau_conf };
    let base_opts =
        LapOptions { l4_if_conf_at_most: max_tau, tau_valid: opts.rule.tau_valid, l4_only: true, infer: true };
    let mut laps: Vec<(String, LapRecord)> = Vec::new();
    let mut training = Vec::new();
    {
        let pb = progress(opts.train_laps, "L2 training", opts.progress);
        // Training is sequential: give its session every core.
        let mut w = Worker { clf: Classifier::load(model, labels, workers.max(2))?, scratch: Scratch::default() };
        let w = &mut w;
        let train_opts = LapOptions { l4_only: false, l4_if_conf_at_most: -1.0, ..base_opts };
        for lap in 0..opts.train_laps {
            let rec = rig.run_lap(
                &scenes,
                train_scene,
                lap,
                Light::Dark,
                Sensing::L1L2,
                &mut state,
                &mut w.clf,
                &mut w.scratch,
                train_opts,
            )?;
            // The loop ran the consolidation rule after the lap's update.
            let l2 = state.control.as_ref().map(|c| &c.l2);
            let consolidated = rec.l2.zip(l2).is_some_and(|(r, l2)| l2.bandit.table().get(r.context).is_some());
            let (exp, iso) = rec.mean_setting();
            let best = rec.best.map(|(_, p, _)| p);
            training.push(TrainPoint {
                lap,
                context: rec.l2.map_or(0, |r| r.context),
                arm: rec.l2.map_or(0, |r| r.arm),
                realised: rec.l2.map_or(0, |r| r.realised),
                consolidated,
                mean_exposure_s: exp,
                mean_iso: iso,
                max_confidence: best.map_or(0.0, |p| f64::from(p.confidence)),
                reward: rec.l2.and_then(|r| r.reward),
                correct: best.is_some_and(|p| scenes[train_scene].accepts(p.class)),
            });
            laps.push(("train".into(), rec));
            pb.inc(1);
        }
        pb.finish_and_clear();
    }
    let now = Timestamp::from_secs_f64(opts.train_laps as f64 * rig.cfg.track.lap_s);
    let mut trained = state.control.ok_or_else(|| BenchError::Invalid("L1/L2 training lost its loop".into()))?;
    let consolidated = trained.l2.bandit.consolidate(now);
    let table = trained.l2.bandit.table().clone();
    trained.l2.bandit.set_mode(Mode::Infer);
    let l2 = trained.l2;

    // The jobs: every sensing strategy on every scene (or, for §5.5, AE vs ATI on the training scene).
    let mut jobs = Vec::new();
    let phase = if opts.light == LightMode::Alternating { "alternating" } else { "eval" };
    match opts.light {
        LightMode::Alternating => {
            for sensing in [Sensing::Ae, Sensing::L1L2] {
                jobs.push(Job {
                    sensing,
                    scene: train_scene,
                    light: Light::Alternating,
                    first_lap: 10_000,
                    laps: opts.laps,
                });
            }
        }
        mode => {
            for sensing in Sensing::ALL {
                for scene in 0..scenes.len() {
                    let blocks: Vec<(Light, u64, u64)> = match mode {
                        LightMode::Bright => vec![(Light::Bright, 0, opts.laps)],
                        LightMode::Dark => vec![(Light::Dark, 0, opts.laps)],
                        _ => {
                            let bright = opts.laps / 2;
                            vec![(Light::Bright, 0, bright), (Light::Dark, bright, opts.laps - bright)]
                        }
                    };
                    for (light, first, n) in blocks {
                        if n > 0 {
                            jobs.push(Job { sensing, scene, light, first_lap: 1_000 + first, laps: n });
                        }
                    }
                }
            }
        }
    }
    let total: u64 = jobs.iter().map(|j| j.laps + 1).sum();
    let pb = progress(total, if phase == "eval" { "evaluation" } else { "alternating" }, opts.progress);
    let results = on_workers(&mut pool, &jobs, |job, w| run_job(&rig, &scenes, *job, &l2, w, base_opts, &pb));
    pb.finish_and_clear();
    for recs in results? {
        laps.extend(recs.into_iter().map(|r| (phase.to_string(), r)));
    }
    let run = LapsRun {
        scenes,
        class_names,
        rig,
        train_scene,
        training,
        consolidated,
        table,
        laps,
        run_id,
        wall_s: started.elapsed().as_secs_f64(),
        remote_l4: None,
    };
    run.record(store, &opts.rule).await?;
    Ok(run)
}

fn run_job(
    rig: &Rig,
    scenes: &[Scene],
    job: Job,
    trained: &Calibration,
    w: &mut Worker,
    opts: LapOptions,
    pb: &ProgressBar,
) -> Result<Vec<LapRecord>, BenchError> {
    let mut state = SensingState::new(job.sensing, rig)?;
    if let (Sensing::L1L2, Some(control)) = (job.sensing, state.control.as_mut()) {
        // The trained L2, frozen (infer mode: the table decides, the zero arm elsewhere).
        control.l2 = trained.clone();
    }
    // One warm-up lap (no inference) so AE has converged and ATI's loop has a previous lap.
    let warm = LapOptions { infer: false, ..opts };
    rig.run_lap(
        scenes,
        job.scene,
        job.first_lap.wrapping_sub(1),
        job.light,
        job.sensing,
        &mut state,
        &mut w.clf,
        &mut w.scratch,
        warm,
    )?;
    pb.inc(1);
    let mut out = Vec::with_capacity(job.laps as usize);
    for k in 0..job.laps {
        let rec = rig.run_lap(
            scenes,
            job.scene,
            job.first_lap + k,
            job.light,
            job.sensing,
            &mut state,
            &mut w.clf,
            &mut w.scratch,
            opts,
        )?;
        out.push(rec);
        pb.inc(1);
    }
    Ok(out)
}

/// Accuracy and L4 use of one configuration, from its laps.
#[derive(Debug, Clone, Serialize)]
pub struct ConfigResult {
    pub sensing: &'static str,
    pub inference: &'static str,
    /// Per scene: accuracy in percent.
    pub per_scene: Vec<f64>,
    /// Mean of the per-scene accuracies (the paper's "Total").
    pub total: f64,
    pub l4_call_rate: f64,
    pub mean_decision_s: f64,
    pub deadline_miss_rate: f64,
    /// L4 answers lost or late, % of the laps that called L4.
    pub l4_drop_rate: f64,
    pub laps: usize,
}

/// Derives the matrix from the evaluation laps.
pub fn matrix(run: &LapsRun, rule: &LapRule) -> Vec<ConfigResult> {
    let rig = &run.rig;
    let mut out = Vec::new();
    for sensing in Sensing::ALL {
        for inference in Inference::ALL {
            let mut per_scene = Vec::new();
            let (mut calls, mut n, mut time, mut missed, mut dropped) = (0usize, 0usize, 0.0, 0usize, 0usize);
            for (si, scene) in run.scenes.iter().enumerate() {
                let outcomes: Vec<Outcome> = run
                    .laps
                    .iter()
                    .filter(|(ph, l)| ph == "eval" && l.sensing == sensing && l.scene == si)
                    .map(|(_, l)| rig.outcome(scene, l, inference, rule))
                    .collect();
                if outcomes.is_empty() {
                    continue;
                }
                let correct = outcomes.iter().filter(|o| o.correct).count();
                per_scene.push(100.0 * correct as f64 / outcomes.len() as f64);
                calls += outcomes.iter().filter(|o| o.l4_called).count();
                time += outcomes.iter().map(|o| o.decision_s).sum::<f64>();
                missed += outcomes.iter().filter(|o| o.deadline_missed).count();
                dropped += outcomes.iter().filter(|o| o.l4_dropped).count();
                n += outcomes.len();
            }
            if n == 0 {
                continue;
            }
            out.push(ConfigResult {
                sensing: sensing.name(),
                inference: inference.name(),
                total: per_scene.iter().sum::<f64>() / per_scene.len() as f64,
                per_scene,
                l4_call_rate: 100.0 * calls as f64 / n as f64,
                mean_decision_s: time / n as f64,
                deadline_miss_rate: 100.0 * missed as f64 / n as f64,
                l4_drop_rate: if calls == 0 { 0.0 } else { 100.0 * dropped as f64 / calls as f64 },
                laps: n,
            });
        }
    }
    out
}

impl LapsRun {
    /// The store's rows for `laps` (the run's phase and lap records, outcomes under `rule`).
    fn rows(&self, laps: &[(String, LapRecord)], rule: &LapRule) -> Vec<LapRow> {
        let label = |c: usize| self.class_names.get(c).cloned().unwrap_or_default();
        laps.iter()
            .map(|(phase, lap)| {
                let scene = &self.scenes[lap.scene];
                let outcomes: serde_json::Map<String, serde_json::Value> = Inference::ALL
                    .iter()
                    .map(|inf| {
                        let o = self.rig.outcome(scene, lap, *inf, rule);
                        let v = serde_json::json!({
                            "label": o.prediction.map(|p| label(p.class)),
                                "confidence": o.prediction.map(|p| p.confidence),
                            "correct": o.correct, "l4_called": o.l4_called, "decision_s": o.decision_s,
                        });
                        (inf.name().to_string(), v)
                    })
                    .collect();
                let (mean_exposure_s, mean_iso) = lap.mean_setting();
                LapRow {
                    phase: phase.clone(),
                    sensing: lap.sensing.name().into(),
                    scene: scene.name.clone(),
                    lap: lap.lap as i64,
                    light: if lap.light == Light::Bright { "bright" } else { "dark" }.into(),
                    best_frame: lap.best.map(|b| i64::from(b.0)),
                    l3_label: lap.best.map(|b| label(b.1.class)),
                    l3_conf: lap.best.map(|b| f64::from(b.1.confidence)),
                    best_laplacian_var: lap.best.map(|b| b.2),
                    l4_best_label: lap.l4_best.map(|p| label(p.class)),
                    l4_best_conf: lap.l4_best.map(|p| f64::from(p.confidence)),
                    l4_sharpest_label: lap.l4_sharpest.map(|p| label(p.1.class)),
                    l4_sharpest_conf: lap.l4_sharpest.map(|p| f64::from(p.1.confidence)),
                    l2_context: lap.l2.map(|r| i64::from(r.context)),
                    l2_arm: lap.l2.map(|r| i64::from(r.arm)),
                    l2_propensity: lap.l2.map(|r| r.propensity),
                    l2_reward: lap.l2.and_then(|r| r.reward),
                    mean_exposure_s,
                    mean_iso,
                    outcomes: serde_json::Value::Object(outcomes).to_string(),
                    frames: lap
                        .frames
                        .iter()
                        .map(|f| LapFrameRow {
                            frame: i64::from(f.index),
                            t_s: f.t_s,
                            lux: f.lux_reading,
                            acc: f.acc,
                            gyro: f.gyro,
                            exposure_s: f.exposure_s,
                            iso: f.iso,
                            clamped: f.clamped,
                            visible: f.visible,
                            qv: f.qv.map(|q| serde_json::to_string(&q).unwrap_or_default()),
                            l3_label: f.l3.map(|(c, _)| label(c)),
                            l3_conf: f.l3.map(|(_, p)| f64::from(p)),
                        })
                        .collect(),
                }
            })
            .collect()
    }

    /// Every lap into the store (through its API, a few hundred at a time), and L2's choices with
    /// their propensities as decisions of the modality `bench:camera`.
    async fn record(&self, store: &Store, rule: &LapRule) -> Result<(), StoreError> {
        for chunk in self.laps.chunks(200) {
            store.record_laps(self.run_id, &self.rows(chunk, rule)).await?;
        }
        let decisions: Vec<LoggedDecision> = self
            .laps
            .iter()
            .filter_map(|(_, lap)| {
                let r = lap.l2?;
                Some(LoggedDecision {
                    at: Timestamp::from_secs_f64(lap.frames.first().map_or(0.0, |f| f.t_s)),
                    context: r.context,
                    arm: r.arm,
                    propensity: r.propensity,
                    reward: r.reward,
                    setting: Vec::new(),
                    clamped: lap.frames.iter().any(|f| f.clamped),
                })
            })
            .collect();
        store.log_decisions(self.run_id, "bench:camera", &decisions).await?;
        Ok(())
    }
}
