//! `atid serve`, the main job: every configured modality's closed loop on a dedicated thread at
//! 30 Hz on the injected clock (wall time, or simulated time with `--sim-time` for a
//! deterministic replay), and the control plane beside it on the async runtime — gRPC, REST and
//! the dashboard, Rerun. Decisions reach the store through a writer task, so neither the loop nor
//! an RPC waits on SQLite. On SIGINT/SIGTERM (or after `--duration`) the loop stops, the servers
//! drain, the store and the Rerun stream are flushed, and the process exits 0.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ati_core::calibration::Mode;
use ati_core::router::frame::Route;
use ati_core::{Clock, SimClock, SystemClock, Timestamp};
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use crate::api::auth::{Auth, OpenBind};
use crate::config::Config;
use crate::hub::{Event, Hub, LogRow, Modality};
use crate::runtime::ModalityRuntime;
use crate::source::{Source, SourceError};
use crate::store::{Store, StoreError};

pub const FRAME: Duration = Duration::from_nanos(33_333_333);

#[derive(Debug, Clone, Default)]
pub struct ServeOptions {
    pub duration: Option<Duration>,
    pub sim_time: bool,
    /// Override `[server] grpc` / `http` / `rerun` ("" disables a listener).
    pub grpc: Option<String>,
    pub http: Option<String>,
    pub rerun: Option<String>,
    /// The token from `ATI_TOKEN`, overriding `[server] token`.
    pub token: Option<String>,
}

#[derive(Debug, Default, Clone, PartialEq)]
pub struct Summary {
    /// Frames enforced by L1.
    pub frames: u64,
    /// Decisions logged (one per episode, plus one per API decision).
    pub decisions: u64,
    pub clamped: u64,
    pub reading_faults: u64,
    pub l3_runs: u64,
    pub run: i64,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
    #[error("modality `{modality}`: {source}")]
    Source { modality: String, source: SourceError },
    #[error(transparent)]
    OpenBind(#[from] OpenBind),
    #[error("{what} address `{addr}`: {reason}")]
    Listen { what: &'static str, addr: String, reason: String },
    #[error(transparent)]
    Rerun(#[from] crate::rerun_sink::RerunError),
    #[error("gRPC server: {0}")]
    Grpc(String),
    #[error("L4 `{target}`: {reason}")]
    L4 { target: String, reason: String },
}

/// The L4 that `[escalation] l4` names: the higher-capacity classifier in-process ("local"), an
/// OIP v2 server, or none.
fn l4_target(cfg: &Config) -> Result<Option<Arc<ati_l4::client::L4>>, ServeError> {
    use ati_l4::client::{BreakerConfig, L4, L4Client};
    let e = &cfg.escalation;
    let err = |reason: String| ServeError::L4 { target: e.l4.clone(), reason };
    match e.l4.as_str() {
        "" => Ok(None),
        "local" => {
            let dir = cfg
                .modalities
                .iter()
                .find_map(|m| match &m.source {
                    crate::config::SourceConfig::SimCamera { model: Some(d), .. } => Some(d.clone()),
                    _ => None,
                })
                .unwrap_or_else(|| crate::config::resolve_asset(std::path::Path::new("."), std::path::Path::new("models/efficientnet-lite0")));
            let m = ati_l4::server::ImagenetL4::load(&dir, 1).map_err(|x| err(x.to_string()))?;
            info!(model = %dir.display(), "L4: local imagenet-l4 (test-time augmentation)");
            Ok(Some(Arc::new(L4::local(Arc::new(m)).map_err(|x| err(x.to_string()))?)))
        }
        url if url.starts_with("openai+") => {
            let base = &url["openai+".len()..];
            let labels_path = crate::config::resolve_asset(std::path::Path::new("."), std::path::Path::new("models/efficientnet-lite0/imagenet_labels.txt"));
            let labels = ati_l4::vlm::Labels::load(&labels_path).map_err(|x| err(x.to_string()))?;
            let key = std::env::var("ATI_VLM_API_KEY").ok().filter(|k| !k.is_empty());
            let c = ati_l4::vlm::VlmClient::new(base, &e.model, key, labels, BreakerConfig::default()).map_err(|x| err(x.to_string()))?;
            info!(url = base, model = %e.model, "L4: vision-language model (OpenAI-compatible chat completions)");
            Ok(Some(Arc::new(L4::Vlm(c))))
        }
        url => {
            let c = L4Client::new(url, &e.model, BreakerConfig::default()).map_err(|x| err(x.to_string()))?;
            info!(url, model = %e.model, "L4: Open Inference Protocol v2");
            Ok(Some(Arc::new(L4::Remote(c))))
        }
    }
}

fn parse_addr(what: &'static str, a: &str) -> Result<Option<SocketAddr>, ServeError> {
    if a.is_empty() {
        return Ok(None);
    }
    a.parse().map(Some).map_err(|e: std::net::AddrParseError| ServeError::Listen { what, addr: a.into(), reason: e.to_string() })
}

async fn bind(what: &'static str, a: SocketAddr) -> Result<TcpListener, ServeError> {
    TcpListener::bind(a).await.map_err(|e| ServeError::Listen { what, addr: a.to_string(), reason: e.to_string() })
}

/// Runs until `opts.duration` elapses on the loop's clock or a shutdown signal arrives.
pub async fn serve(cfg: &Config, store: &Store, opts: &ServeOptions) -> Result<Summary, ServeError> {
    let shutdown = shutdown_signal();
    let sv = &cfg.server;
    let grpc_addr = parse_addr("gRPC", opts.grpc.as_deref().unwrap_or(&sv.grpc))?;
    let http_addr = parse_addr("HTTP", opts.http.as_deref().unwrap_or(&sv.http))?;
    let token = opts.token.clone().filter(|t| !t.is_empty()).unwrap_or_else(|| sv.token.clone());
    let addrs: Vec<SocketAddr> = grpc_addr.iter().chain(http_addr.iter()).copied().collect();
    let auth = Arc::new(Auth::new(&token, &addrs)?);
    let rerun_spec = opts.rerun.clone().unwrap_or_else(|| sv.rerun.clone());
    let recording = if rerun_spec.is_empty() { None } else { Some(crate::rerun_sink::open(&rerun_spec)?) };

    let mut modalities = Vec::new();
    for m in &cfg.modalities {
        let mut rt = ModalityRuntime::new(m)?;
        let b = &mut rt.l2.bandit;
        store.register_policy(&rt.name, rt.reflex.envelope().device(), b.contexts(), b.arms()).await?;
        let table = store.load_table(&rt.name, b.contexts(), b.arms()).await?;
        b.set_table(table).map_err(|source| StoreError::Shape { modality: rt.name.clone(), source })?;
        store.load_stats(&rt.name, b).await?;
        let source = Source::new(&m.source, &rt.reflex, m.seed, m.reward_alpha)
            .map_err(|source| ServeError::Source { modality: m.name.clone(), source })?;
        let has_l3 = matches!(&source, Source::Camera(c) if c.classifier.is_some());
        info!(modality = %rt.name, device = %rt.device_file, consolidated = rt.l2.bandit.table().consolidated(), mode = ?rt.l2.bandit.mode(), l3 = has_l3, "modality ready");
        modalities.push(Arc::new(Modality::new(m.name.clone(), rt, source)));
    }
    let config_json = serde_json::json!({ "modalities": cfg.modalities.iter().map(|m| &m.name).collect::<Vec<_>>() }).to_string();
    let run = store.begin_run("serve", None, &config_json).await?;
    let sim = opts.sim_time.then(|| SimClock::new(Timestamp::ZERO));
    let clock: Arc<dyn Clock> = match &sim {
        Some(s) => Arc::new(s.clone()),
        None => Arc::new(SystemClock::new()),
    };
    let (log_tx, log_rx) = mpsc::channel::<LogRow>(65_536);
    let mut hub = Hub::new(modalities, store.clone(), clock, run, log_tx, cfg);
    hub.l4 = l4_target(cfg)?;
    let hub = Arc::new(hub);
    let (finish_tx, finish_rx) = tokio::sync::oneshot::channel();
    let writer = tokio::spawn(write_decisions(hub.clone(), log_rx, finish_rx));
    let (stop_tx, stop_rx) = watch::channel(false);
    let rerun_task = recording.map(|rec| tokio::spawn(crate::rerun_sink::run(hub.clone(), rec, stop_rx.clone())));

    // Listeners are bound before anything is announced, so a taken port fails the start.
    let timeout = Duration::from_millis(sv.request_timeout_ms);
    let mut servers = Vec::new();
    let mut announce = Vec::new();
    if let Some(a) = grpc_addr {
        let l = bind("gRPC", a).await?;
        let local = l.local_addr().map_err(|e| ServeError::Listen { what: "gRPC", addr: a.to_string(), reason: e.to_string() })?;
        announce.push(format!("grpc={local}"));
        let routes = crate::api::grpc::router(crate::api::grpc::Services::new(hub.clone(), auth.clone()), sv.max_request_bytes)
            .map_err(|e| ServeError::Grpc(e.to_string()))?;
        let mut stop = stop_rx.clone();
        servers.push(tokio::spawn(async move {
            let incoming = tonic::transport::server::TcpIncoming::from(l).with_nodelay(Some(true));
            let r = tonic::transport::Server::builder()
                .timeout(timeout)
                .concurrency_limit_per_connection(256)
                .tcp_nodelay(true)
                .add_routes(routes)
                .serve_with_incoming_shutdown(incoming, async move {
                    let _ = stop.wait_for(|s| *s).await;
                })
                .await;
            if let Err(e) = r {
                warn!(error = %e, "gRPC server stopped");
            }
        }));
    }
    if let Some(a) = http_addr {
        let l = bind("HTTP", a).await?;
        let local = l.local_addr().map_err(|e| ServeError::Listen { what: "HTTP", addr: a.to_string(), reason: e.to_string() })?;
        announce.push(format!("http={local}"));
        let app = crate::api::rest::router(hub.clone(), auth.clone(), sv.max_request_bytes, timeout);
        let mut stop = stop_rx.clone();
        servers.push(tokio::spawn(async move {
            let r = axum::serve(l, app)
                .with_graceful_shutdown(async move {
                    let _ = stop.wait_for(|s| *s).await;
                })
                .await;
            if let Err(e) = r {
                warn!(error = %e, "HTTP server stopped");
            }
        }));
    }
    if auth.generated {
        info!(token = %auth.token(), "no token configured: mutations need `authorization: Bearer <token>` with this one (set ATI_TOKEN to choose)");
    }
    if let Some(h) = announce.iter().find_map(|a| a.strip_prefix("http=")) {
        info!("dashboard: http://{h}/?token={}", auth.token());
    }
    // One line on stdout that scripts can parse (ports may have been chosen by the OS).
    println!("atid listening {}", if announce.is_empty() { "nowhere".to_string() } else { announce.join(" ") });

    let stop_loop = Arc::new(AtomicBool::new(false));
    let end = opts.duration.map(|d| Timestamp::ZERO.after(d.saturating_sub(FRAME / 2)));
    let loop_hub = hub.clone();
    let loop_stop = stop_loop.clone();
    let rt_handle = tokio::runtime::Handle::current();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let loop_thread = std::thread::Builder::new()
        .name("atid-loop".into())
        .spawn(move || {
            run_loop(&loop_hub, &loop_stop, sim.as_ref(), end, &rt_handle);
            let _ = done_tx.send(());
        })
        .map_err(|e| ServeError::Grpc(format!("cannot start the loop thread: {e}")))?;
    info!(run, sim_time = opts.sim_time, "serving; Ctrl-C to stop");
    tokio::select! {
        _ = shutdown => info!("shutdown signal"),
        _ = done_rx => info!("loop finished"),
    }
    stop_loop.store(true, Ordering::Relaxed);
    let _ = tokio::task::spawn_blocking(move || loop_thread.join()).await;
    let _ = stop_tx.send(true);
    for s in servers {
        let _ = s.await;
    }
    if let Some(t) = rerun_task {
        let _ = t.await;
    }
    // Episodes in progress end without a reward; then the writer drains and stops.
    let mut summary = Summary { run, ..Summary::default() };
    for (i, m) in hub.modalities.iter().enumerate() {
        let row = m.rt().end_episode(None);
        if let Some(row) = row {
            let _ = hub.log.send(LogRow { modality: i, row }).await;
        }
    }
    let _ = finish_tx.send(());
    let logged = match writer.await {
        Ok(r) => r?,
        Err(e) => return Err(ServeError::Grpc(format!("decision writer panicked: {e}"))),
    };
    for m in &hub.modalities {
        let (bandit, offsets) = {
            let rt = m.rt();
            let l2 = &rt.l2;
            (l2.bandit.clone(), (0..l2.bandit.arms()).map(|a| l2.arms.offsets(a).to_vec()).collect::<Vec<_>>())
        };
        store.save_stats(&m.name, &bandit).await?;
        store.save_table(&m.name, bandit.table(), &|a| offsets.get(usize::from(a)).cloned().unwrap_or_default()).await?;
        summary.frames += m.counters.frames.load(Ordering::Relaxed);
        summary.clamped += m.counters.clamped.load(Ordering::Relaxed);
        summary.reading_faults += m.counters.reading_faults.load(Ordering::Relaxed);
        summary.l3_runs += m.counters.l3_runs.load(Ordering::Relaxed);
    }
    summary.decisions = logged;
    store.finish_run(run, "finished").await?;
    store.checkpoint().await?;
    info!(?summary, "stopped");
    Ok(summary)
}

/// The writer task: batches decision rows per modality into the store. When `finish` fires (the
/// loop and the servers have stopped), it drains the queue, writes the rest and returns.
async fn write_decisions(
    hub: Arc<Hub>,
    mut rx: mpsc::Receiver<LogRow>,
    mut finish: tokio::sync::oneshot::Receiver<()>,
) -> Result<u64, StoreError> {
    let mut pending: Vec<Vec<crate::store::LoggedDecision>> = hub.modalities.iter().map(|_| Vec::new()).collect();
    let mut total = 0u64;
    // Rows are written in batches (at most every 100 ms, or per 256 rows): one transaction per
    // row would cost more than the decision itself at thousands of RPCs per second.
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    loop {
        let (done, ticked) = tokio::select! {
            row = rx.recv() => match row {
                Some(r) => { pending[r.modality].push(r.row); (false, false) }
                None => (true, false),
            },
            _ = tick.tick() => (false, true),
            _ = &mut finish => (true, false),
        };
        if done {
            while let Ok(r) = rx.try_recv() {
                pending[r.modality].push(r.row);
            }
        }
        if done || ticked || pending.iter().any(|p| p.len() >= 256) {
            for (i, p) in pending.iter_mut().enumerate() {
                if p.is_empty() {
                    continue;
                }
                hub.store.log_decisions(hub.run, &hub.modalities[i].name, p).await?;
                total += p.len() as u64;
                hub.decisions_logged.fetch_add(p.len() as u64, Ordering::Relaxed);
                p.clear();
            }
        }
        if done {
            return Ok(total);
        }
    }
}

/// The closed loop over every modality, one frame per tick.
fn run_loop(hub: &Arc<Hub>, stop: &AtomicBool, sim: Option<&SimClock>, end: Option<Timestamp>, rt: &tokio::runtime::Handle) {
    let started = Instant::now();
    let mut frame: u64 = 0;
    let mut warned = vec![0u64; hub.modalities.len()];
    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let now = hub.clock.now();
        if end.is_some_and(|e| now > e) {
            break;
        }
        for (i, m) in hub.modalities.iter().enumerate() {
            let t = Instant::now();
            step(hub, i, m, frame, now, &mut warned[i], rt);
            m.record_step(t.elapsed());
        }
        frame += 1;
        match sim {
            Some(s) => {
                s.advance(FRAME);
            }
            None => {
                let next = started + FRAME * u32::try_from(frame).unwrap_or(u32::MAX);
                if let Some(d) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(d);
                }
            }
        }
    }
}

/// One frame of one modality: readings → L1/L2 → the sensor → QV, L3, router → telemetry.
fn step(hub: &Arc<Hub>, index: usize, m: &Arc<Modality>, frame: u64, now: Timestamp, warned: &mut u64, rt: &tokio::runtime::Handle) {
    let mut source = m.source();
    let fpe = source.frames_per_episode().max(1);
    m.scene.store(frame / fpe, Ordering::Relaxed);
    if frame > 0 && frame % fpe == 0 {
        let reward = source.finish_episode();
        let mut rt = m.rt();
        let row = rt.end_episode(reward);
        if rt.l2.bandit.mode() == Mode::Learn {
            let rule = rt.consolidation;
            rt.l2.bandit.consolidate(&rule, now);
        }
        drop(rt);
        m.counters.episodes.fetch_add(1, Ordering::Relaxed);
        if let Some(row) = row {
            // Back-pressure rather than loss: one row per lap never fills the queue in practice.
            let _ = hub.log.blocking_send(LogRow { modality: index, row });
        }
    }
    let (f, values, setting) = {
        let mut rt = m.rt();
        let values = source.sample(frame, &rt.reflex, &hub.motion);
        let Some(f) = rt.frame(now, &values) else { return };
        let s = f.enforcement.setting();
        let vals = rt.reflex.envelope().values(&s);
        let setting: Vec<(u16, f64)> = s.indices().iter().zip(vals).map(|(&i, v)| (i, v)).collect();
        (f, values, setting)
    };
    let c = &m.counters;
    c.frames.fetch_add(1, Ordering::Relaxed);
    c.clamped.fetch_add(u64::from(f.enforcement.was_clamped()), Ordering::Relaxed);
    let over = f.enforcement.violations != 0;
    c.violations.fetch_add(u64::from(over), Ordering::Relaxed);
    // L1's e-stop: raised on the first frame over a kinematic limit.
    if over && !m.in_estop.swap(true, Ordering::Relaxed) {
        warn!(modality = %m.name, frame, readings = ?values, "e-stop: a kinematic limit was exceeded");
    } else if !over {
        m.in_estop.store(false, Ordering::Relaxed);
    }
    if let Some(e) = &f.fault {
        c.reading_faults.fetch_add(1, Ordering::Relaxed);
        // Rate-limited: one warning per 300 faults.
        if *warned % 300 == 0 {
            warn!(modality = %m.name, error = %e, "bad reading; holding the last good one");
        }
        *warned += 1;
    }
    let clamped = f.enforcement.was_clamped();
    let (context, arm) = (f.choice.context, f.choice.arm);
    let obs = match source.actuate(frame, f.enforcement.enforced, &hub.motion) {
        Ok(o) => o,
        Err(e) => {
            warn!(modality = %m.name, error = %e, "sensor refused the setting");
            return;
        }
    };
    drop(source);
    if let Some(e) = &obs.l3_error {
        c.l3_errors.fetch_add(1, Ordering::Relaxed);
        warn!(modality = %m.name, error = %e, "L3 failed on a frame");
    }
    let route = match (&obs.qv, &obs.l3) {
        (Some(qv), Some(a)) => {
            c.l3_runs.fetch_add(1, Ordering::Relaxed);
            c.l3_micros.fetch_add(a.latency.as_micros() as u64, Ordering::Relaxed);
            let r = hub.route_frame(now, qv, f64::from(a.confidence), 0.0, 0.0);
            match r.0 {
                Route::Local => &c.route_local,
                Route::Escalate => &c.route_escalate,
                Route::Resample => &c.route_resample,
            }
            .fetch_add(1, Ordering::Relaxed);
            Some(r)
        }
        _ => None,
    };
    if let (Some((Route::Escalate, _)), Some(l4), Some(f)) = (&route, &hub.l4, obs.frame) {
        escalate_frame(hub, m, l4, f, now, frame / fpe, rt);
    }
    let l4 = m.advice.lock().unwrap_or_else(|p| p.into_inner()).take();
    let e = Event { at: now, frame, readings: values, setting, clamped, context, arm, qv: obs.qv, l3: obs.l3, route, l4 };
    m.record(&e);
    // No subscriber is not an error.
    let _ = m.events.send(Arc::new(e));
}

/// Sends one escalation on a task (one in flight per modality); the loop never waits for it. The
/// answer is merged only if it is within its TTL, before the deadline and about the same scene.
fn escalate_frame(hub: &Arc<Hub>, m: &Arc<Modality>, l4: &Arc<ati_l4::client::L4>, f: ati_camera::photo::Frame, now: Timestamp, scene: u64, rt: &tokio::runtime::Handle) {
    use ati_core::escalation::{Budget, EscalationRequest, Payload};
    use ati_l4::escalate::NoAdvice;
    let c = &m.counters;
    if m.l4_inflight.swap(true, Ordering::AcqRel) {
        c.l4_busy.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let e = &hub.escalation;
    let ms = |v: f64| Duration::from_secs_f64(v.max(0.0) / 1e3);
    let req = EscalationRequest {
        id: now.0,
        origin: now,
        scene,
        payload: Payload::Image { width: f.width as u32, height: f.height as u32, channels: 3, data: f.rgb },
        budget: Budget { deadline: now.after(ms(e.deadline_ms)), max_bytes: 0 },
        ttl: ms(e.ttl_ms),
    };
    let (rtt, inference) = (ms(e.rtt_ms), ms(e.l4_inference_ms));
    let (hub, m, l4) = (hub.clone(), m.clone(), l4.clone());
    c.l4_sent.fetch_add(1, Ordering::Relaxed);
    rt.spawn(async move {
        let scene_now = || m.scene.load(Ordering::Relaxed);
        let r = ati_l4::escalate::escalate(&l4, hub.clock.as_ref(), &req, rtt, inference, scene_now).await;
        let c = &m.counters;
        match r {
            Ok(a) => {
                c.l4_merged.fetch_add(1, Ordering::Relaxed);
                *m.advice.lock().unwrap_or_else(|p| p.into_inner()) = Some(a);
            }
            Err(NoAdvice::Dropped(_)) => {
                c.l4_dropped.fetch_add(1, Ordering::Relaxed);
            }
            Err(NoAdvice::Infeasible) => {
                c.l4_infeasible.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                c.l4_failed.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(modality = %m.name, error = %e, "L4 gave no advice");
            }
        }
        m.l4_inflight.store(false, Ordering::Release);
    });
}

/// SIGINT or SIGTERM. The handlers are installed when this is called (at start), not when the
/// future is first polled, so a signal during start-up is not lost.
fn shutdown_signal() -> impl std::future::Future<Output = ()> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let term = signal(SignalKind::terminate());
        let int = signal(SignalKind::interrupt());
        async move {
            match (term, int) {
                (Ok(mut t), Ok(mut i)) => {
                    tokio::select! {
                        _ = t.recv() => {}
                        _ = i.recv() => {}
                    }
                }
                _ => {
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        }
    }
    #[cfg(not(unix))]
    {
        async {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
