//! `atid serve`, the main job: every configured modality's closed loop (`ati-runtime`) at its own
//! rate on the injected clock, and the control plane beside it on the async runtime — gRPC, REST
//! and the dashboard, Rerun. Modalities linked through the bus (the IMU riding the camera's track)
//! share a loop thread; the others get one each, so a camera frame's L3 never delays a 10 ms audio
//! frame. With `--sim-time` every modality runs on one thread in simulated time: a deterministic
//! replay. Decisions reach the store through a writer task, so neither a loop nor an RPC waits on
//! SQLite. On SIGINT/SIGTERM (or after `--duration`) the loops stop, the servers drain, the store
//! and the Rerun stream are flushed, and the process exits 0; a loop thread that panics makes it
//! exit non-zero with the panic in the log.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ati_core::escalation::Advice;
use ati_core::router::frame::Route;
use ati_core::{Clock, SimClock, SystemClock, Timestamp};
use ati_runtime::episode::{EpisodeLoop, LoopConfig};
use ati_runtime::schedule::{self, Slot, Time};
use ati_runtime::{BackendError, BuildContext, Bus, ModalitySpec};
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use crate::api::auth::{Auth, OpenBind};
use crate::config::{Config, load_device};
use crate::event::{Event, RgbImage};
use crate::hub::{Hub, Modality};
use crate::store::{Store, StoreError};

#[derive(Debug, Clone, Default)]
pub struct ServeOptions {
    pub duration: Option<Duration>,
    pub sim_time: bool,
    /// Override `[server] grpc` / `http` ("" disables a listener) and `[rerun] sink`.
    pub grpc: Option<String>,
    pub http: Option<String>,
    pub rerun: Option<crate::config::RerunSink>,
    /// The token from `ATI_TOKEN`, overriding `[server] token`.
    pub token: Option<String>,
    /// Record into this folder (`--record`): raw inputs and decisions ([`crate::record`]).
    pub record: Option<std::path::PathBuf>,
    /// Record the decisions only, not the inputs (a replay's output).
    pub trace_only: bool,
    /// The run's kind in the store (`serve` unless set).
    pub run_kind: Option<&'static str>,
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
    /// (modality, ticks enforced, L3 answers) per modality.
    pub per_modality: Vec<(String, u64, u64)>,
    /// What `--record` wrote, per modality.
    pub recorded: Vec<crate::record::Written>,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
    #[error("modality `{modality}`: {error}")]
    Source { modality: String, error: BackendError },
    #[error("loop thread `{thread}` panicked: {message}")]
    LoopPanic { thread: String, message: String },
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
    #[error(transparent)]
    Recording(#[from] crate::record::RecordingError),
    #[error(transparent)]
    Tls(#[from] crate::tls::TlsError),
    #[error(
        "refusing to listen on non-loopback address {0} without TLS: set [server.tls] cert and key, or [server] \
            insecure = true to send tokens and decisions in the clear"
    )]
    Cleartext(SocketAddr),
}

/// The L4 that `[escalation] l4` names: the higher-capacity classifier in-process ("local"), a
/// vision-language model ("openai+URL"), an OIP v2 server (URL), or none. Remote L4s back off on
/// the loop's clock.
fn l4_target(cfg: &Config, clock: &Arc<dyn Clock>) -> Result<Option<Arc<dyn ati_l4::Escalator>>, ServeError> {
    use ati_l4::client::{BreakerConfig, L4Client};
    let e = &cfg.escalation;
    let err = |reason: String| ServeError::L4 { target: e.l4.clone(), reason };
    let l4: Arc<dyn ati_l4::Escalator> = match e.l4.as_str() {
        "" => return Ok(None),
        "local" => {
            let dir = cfg.assets().resolve(&e.local_model).map_err(|x| err(x.to_string()))?;
            let local = ati_l4_models::ImagenetL4::local(&dir).map_err(err)?;
            info!(model = %dir.display(), "L4: local imagenet-l4 (test-time augmentation)");
            Arc::new(local)
        }
        url if url.starts_with("openai+") => {
            let base = &url["openai+".len()..];
            let labels_path =
                cfg.assets().resolve(&e.local_model.join("imagenet_labels.txt")).map_err(|x| err(x.to_string()))?;
            let labels = ati_l4::vlm::Labels::load(&labels_path).map_err(|x| err(x.to_string()))?;
            let key = std::env::var("ATI_VLM_API_KEY").ok().filter(|k| !k.is_empty());
            let c = ati_l4::vlm::VlmClient::new(base, &e.model, key, labels, BreakerConfig::default())
                .map_err(|x| err(x.to_string()))?;
            info!(url = base, model = %e.model, "L4: vision-language model (OpenAI-compatible chat completions)");
            Arc::new(c.with_clock(clock.clone()))
        }
        url => {
            let c = L4Client::new(url, &e.model, BreakerConfig::default()).map_err(|x| err(x.to_string()))?;
            info!(url, model = %e.model, "L4: Open Inference Protocol v2");
            Arc::new(c.with_clock(clock.clone()))
        }
    };
    Ok(Some(l4))
}

fn parse_addr(what: &'static str, a: &str) -> Result<Option<SocketAddr>, ServeError> {
    if a.is_empty() {
        return Ok(None);
    }
    a.parse().map(Some).map_err(|e: std::net::AddrParseError| ServeError::Listen {
        what,
        addr: a.into(),
        reason: e.to_string(),
    })
}

/// What protects the HTTP server from slow or numerous clients.
#[derive(Debug, Clone, Copy)]
struct HttpLimits {
    header_timeout: Duration,
    max_connections: usize,
}

/// The HTTP/1.1 + HTTP/2 server: hyper with a header-read timeout (a client that trickles its
/// headers is cut off) and a cap on open connections; on stop, open connections finish their
/// requests.
async fn serve_http(
    l: TcpListener,
    app: axum::Router,
    limits: HttpLimits,
    tls: Option<Arc<crate::tls::Tls>>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
    use hyper_util::server::conn::auto::Builder;
    use hyper_util::service::TowerToHyperService;
    let mut builder = Builder::new(TokioExecutor::new());
    builder.http1().timer(TokioTimer::new()).header_read_timeout(limits.header_timeout);
    builder
        .http2()
        .timer(TokioTimer::new())
        .keep_alive_interval(Some(Duration::from_secs(20)))
        .keep_alive_timeout(limits.header_timeout);
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let slots = Arc::new(tokio::sync::Semaphore::new(limits.max_connections));
    let mut stopping = std::pin::pin!(async move {
        let _ = stop.wait_for(|s| *s).await;
    });
    loop {
        let permit = tokio::select! {
            p = slots.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => break },
            _ = &mut stopping => break,
        };
        let (stream, peer) = tokio::select! {
            a = crate::admission::accept(&l, "HTTP") => a,
            _ = &mut stopping => break,
        };
        let (builder, app, watcher, tls) = (builder.clone(), app.clone(), graceful.watcher(), tls.clone());
        let handshake = limits.header_timeout;
        tokio::spawn(async move {
            // The handshake on the connection's own task, within the header timeout.
            let io = match tokio::time::timeout(handshake, crate::admission::Io::accept(stream, tls.as_deref())).await {
                Ok(Ok(io)) => io,
                Ok(Err(e)) => return tracing::debug!(%peer, error = %e, "HTTP: TLS handshake failed; closed"),
                Err(_) => return tracing::debug!(%peer, "HTTP: no TLS handshake within the header timeout; closed"),
            };
            let conn =
                builder.serve_connection_with_upgrades(TokioIo::new(io), TowerToHyperService::new(app)).into_owned();
            let _ = watcher.watch(conn).await;
            drop(permit);
        });
    }
    tokio::select! {
        _ = graceful.shutdown() => {}
        _ = tokio::time::sleep(Duration::from_secs(5)) => warn!("HTTP connections still open after 5 s at stop; \
            closing them"),
    }
}

async fn bind(what: &'static str, a: SocketAddr) -> Result<TcpListener, ServeError> {
    TcpListener::bind(a).await.map_err(|e| ServeError::Listen { what, addr: a.to_string(), reason: e.to_string() })
}

/// Runs until `opts.duration` elapses on the loop's clock or a shutdown signal arrives.
pub async fn serve(cfg: &Config, store: &Store, opts: &ServeOptions) -> Result<Summary, ServeError> {
    let shutdown = shutdown_signal();
    let mut running = start(cfg, store, opts).await?;
    tokio::select! {
        _ = shutdown => info!("shutdown signal"),
        _ = running.loops_done() => info!("loops finished"),
    }
    running.stop().await
}

/// A started daemon: its loop threads, servers, writer and sinks.
pub struct Running {
    pub hub: Arc<Hub>,
    run: i64,
    store: Store,
    stop_loop: Arc<AtomicBool>,
    threads: Vec<(String, std::thread::JoinHandle<()>)>,
    done_rx: mpsc::Receiver<()>,
    stop_tx: watch::Sender<bool>,
    servers: Vec<tokio::task::JoinHandle<()>>,
    rerun_task: Option<tokio::task::JoinHandle<()>>,
    finish_tx: tokio::sync::oneshot::Sender<()>,
    writer: tokio::task::JoinHandle<Result<u64, StoreError>>,
    recorder: Option<crate::record::Recording>,
}

/// Builds every modality, binds the listeners (a taken port fails the start), starts the decision
/// writer, the servers, the Rerun sink and the loop threads, and prints the `atid listening` line.
pub async fn start(cfg: &Config, store: &Store, opts: &ServeOptions) -> Result<Running, ServeError> {
    let sv = &cfg.server;
    let grpc_addr = parse_addr("gRPC", opts.grpc.as_deref().unwrap_or(&sv.grpc))?;
    let http_addr = parse_addr("HTTP", opts.http.as_deref().unwrap_or(&sv.http))?;
    let token = opts.token.clone().filter(|t| !t.is_empty()).unwrap_or_else(|| sv.token.clone());
    let addrs: Vec<SocketAddr> = grpc_addr.iter().chain(http_addr.iter()).copied().collect();
    let auth = Arc::new(Auth::new(&token, &sv.tokens, &addrs)?);
    if let Some(a) = addrs.iter().find(|a| !a.ip().is_loopback()) {
        match (&sv.tls, sv.insecure) {
            (Some(_), _) => {}
            (None, true) => {
                warn!(address = %a, "listening off loopback without TLS ([server] insecure = true): tokens and \
                    decisions go in the clear")
            }
            (None, false) => return Err(ServeError::Cleartext(*a)),
        }
    }
    let tls_grpc = sv.tls.as_ref().map(|t| crate::tls::Tls::load(t, crate::tls::Alpn::H2)).transpose()?.map(Arc::new);
    let tls_http = sv.tls.as_ref().map(|t| crate::tls::Tls::load(t, crate::tls::Alpn::Http)).transpose()?.map(Arc::new);
    let sink = match &opts.rerun {
        Some(s) => s.clone(),
        None => crate::config::RerunSink::parse(&cfg.rerun.sink).map_err(crate::rerun_sink::RerunError::from)?,
    };

    let bus = Arc::new(Bus::default());
    let modalities = build_modalities(cfg, store, &bus).await?;
    let recording = crate::rerun_sink::open(&sink, &modalities)?;
    let config_json =
        serde_json::json!({ "modalities": cfg.modalities.iter().map(|m| &m.name).collect::<Vec<_>>() }).to_string();
    let run = store.begin_run(opts.run_kind.unwrap_or("serve"), None, &config_json).await?;
    let sim = opts.sim_time.then(|| SimClock::new(Timestamp::ZERO));
    let clock: Arc<dyn Clock> = match &sim {
        Some(s) => Arc::new(s.clone()),
        None => Arc::new(SystemClock::new()),
    };
    let l4 = l4_target(cfg, &clock)?;
    let (hub, log_rx) = Hub::new(modalities, store.clone(), clock, run, bus, cfg, l4);
    let recorder = match &opts.record {
        Some(dir) => {
            let cores: Vec<_> = hub.modalities().iter().map(|m| &m.runtime).collect();
            let (recording, taps) =
                crate::record::start(dir, cfg, store, &cores, opts.sim_time, !opts.trace_only).await?;
            // The hub was made above: no modality has a tap yet.
            for (m, tap) in hub.modalities().iter().zip(taps) {
                if let Some(tap) = tap {
                    let _ = m.set_recorder(tap);
                }
            }
            Some(recording)
        }
        None => None,
    };
    let hub = Arc::new(hub);
    let (finish_tx, finish_rx) = tokio::sync::oneshot::channel();
    let writer = {
        let hub = hub.clone();
        let names: Vec<String> = hub.modalities().iter().map(|m| m.name.clone()).collect();
        tokio::spawn(async move { hub.decisions().write(hub.store(), hub.run(), &names, log_rx, finish_rx).await })
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let rerun_task =
        recording.map(|rec| tokio::spawn(crate::rerun_sink::run(hub.clone(), rec, cfg.rerun.clone(), stop_rx.clone())));

    // Listeners are bound before anything is announced, so a taken port fails the start.
    let timeout = Duration::from_millis(sv.request_timeout_ms);
    let mut reporter = None;
    let mut servers = Vec::new();
    let mut announce = Vec::new();
    if let Some(a) = grpc_addr {
        let l = bind("gRPC", a).await?;
        let local = l.local_addr().map_err(|e| ServeError::Listen {
            what: "gRPC",
            addr: a.to_string(),
            reason: e.to_string(),
        })?;
        announce.push(format!("grpc={local}"));
        let (routes, health) =
            crate::api::grpc::router(crate::api::grpc::Services::new(hub.clone(), auth.clone()), sv.max_request_bytes)
                .map_err(|e| ServeError::Grpc(e.to_string()))?;
        reporter = Some(health);
        let timed = axum::middleware::from_fn_with_state(hub.servers().rpc_times.clone(), crate::timing::rpc);
        let routes = tonic::service::Routes::from(routes.into_axum_router().layer(timed));
        let mut stop = stop_rx.clone();
        let header_timeout = Duration::from_millis(sv.header_timeout_ms.max(1));
        let incoming = crate::admission::incoming(
            l,
            header_timeout,
            sv.max_grpc_connections,
            hub.servers().grpc_refused.clone(),
            tls_grpc.clone(),
        );
        servers.push(tokio::spawn(async move {
            let r = tonic::transport::Server::builder()
                .timeout(timeout)
                .concurrency_limit_per_connection(256)
                .max_concurrent_streams(Some(256))
                // A peer that stops answering pings is closed.
                .http2_keepalive_interval(Some(Duration::from_secs(20)))
                .http2_keepalive_timeout(Some(header_timeout))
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
        let local = l.local_addr().map_err(|e| ServeError::Listen {
            what: "HTTP",
            addr: a.to_string(),
            reason: e.to_string(),
        })?;
        announce.push(format!("http={local}"));
        let app = crate::api::rest::router(hub.clone(), auth.clone(), sv.max_request_bytes, timeout);
        let stop = stop_rx.clone();
        let limits = HttpLimits {
            header_timeout: Duration::from_millis(sv.header_timeout_ms.max(1)),
            max_connections: sv.max_http_connections.max(1),
        };
        servers.push(tokio::spawn(serve_http(l, app, limits, tls_http.clone(), stop)));
    }
    // SIGHUP: the certificates are read again; connections already open keep theirs. Handled
    // without TLS too, so that a stray hang-up (a closed terminal, a reload) never ends the daemon.
    // Installed here, before the loops start, so none is lost in between.
    let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())
        .map_err(|e| ServeError::Grpc(format!("cannot handle SIGHUP: {e}")))?;
    {
        let (tls, mut stop) = ([tls_grpc.clone(), tls_http.clone()], stop_rx.clone());
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = hup.recv() => {}
                    _ = stop.changed() => return,
                }
                if tls.iter().all(Option::is_none) {
                    info!("SIGHUP: nothing to reload (no [server.tls])");
                    continue;
                }
                let r: Result<(), crate::tls::TlsError> = tls.iter().flatten().try_for_each(|t| t.reload());
                match r {
                    Ok(()) => info!("SIGHUP: TLS certificates reloaded"),
                    Err(e) => warn!(error = %e, "SIGHUP: TLS reload failed; the previous certificates stay"),
                }
            }
        });
    }
    // Health follows the wall clock (links, fresh readings); in simulated time it is not judged.
    if opts.sim_time {
        for m in hub.modalities() {
            m.judge_health(None);
        }
    } else {
        tokio::spawn(crate::health::watch(hub.clone(), reporter, stop_rx.clone()));
    }
    if auth.generated {
        info!(token = %auth.token(), "no token configured: mutations need `authorization: Bearer <token>` with this \
            one (set ATI_TOKEN to choose)");
    }
    if let Some(h) = announce.iter().find_map(|a| a.strip_prefix("http=")) {
        // A configured token is the operator's secret: never in the log. A generated one exists
        // only for this run and is how the operator learns it.
        let scheme = if tls_http.is_some() { "https" } else { "http" };
        if auth.generated {
            info!("dashboard: {scheme}://{h}/#token={}", auth.token());
        } else {
            info!("dashboard: {scheme}://{h}/ (enter the configured token in the page)");
        }
    }
    // One line on stdout that scripts can parse (ports may have been chosen by the OS).
    println!("atid listening {}", if announce.is_empty() { "nowhere".to_string() } else { announce.join(" ") });

    let stop_loop = Arc::new(AtomicBool::new(false));
    let end = opts.duration.map(|d| Timestamp::ZERO.after(d));
    let (done_tx, done_rx) = mpsc::channel::<()>(8);
    let mut threads = Vec::new();
    for (g, group) in loop_groups(&hub, sim.is_some()).into_iter().enumerate() {
        let name = format!("atid-loop-{g}");
        let (hub, stop, sim, done) = (hub.clone(), stop_loop.clone(), sim.clone(), done_tx.clone());
        let names: Vec<&str> = group.iter().map(|&i| hub.modalities()[i].name.as_str()).collect();
        info!(thread = %name, modalities = %names.join(", "), "loop thread");
        let t = std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                run_group(&hub, &group, &stop, sim.as_ref(), end);
                let _ = done.blocking_send(());
            })
            .map_err(|e| ServeError::Grpc(format!("cannot start the loop thread: {e}")))?;
        threads.push((name, t));
    }
    drop(done_tx);
    info!(run, sim_time = opts.sim_time, "serving; Ctrl-C to stop");
    Ok(Running {
        hub,
        run,
        store: store.clone(),
        stop_loop,
        threads,
        done_rx,
        stop_tx,
        servers,
        rerun_task,
        finish_tx,
        writer,
        recorder,
    })
}

impl Running {
    /// Resolves when every loop thread has ended (`--duration` reached, or a panic).
    pub async fn loops_done(&mut self) {
        // Every loop thread sends once when it ends (or drops its sender when it panics).
        let mut n = 0;
        while n < self.threads.len() && self.done_rx.recv().await.is_some() {
            n += 1;
        }
    }

    /// Stops the loops, drains the servers and the Rerun sink, ends the episodes in progress
    /// without a reward, flushes the writer and saves every table and its statistics. A loop
    /// thread that panicked makes this an error (the run is recorded as failed).
    pub async fn stop(self) -> Result<Summary, ServeError> {
        let Running {
            hub,
            run,
            store,
            stop_loop,
            threads,
            stop_tx,
            servers,
            rerun_task,
            finish_tx,
            writer,
            recorder,
            ..
        } = self;
        stop_loop.store(true, Ordering::Relaxed);
        let mut panicked = None;
        for (name, t) in threads {
            if let Ok(Err(p)) = tokio::task::spawn_blocking(move || t.join()).await {
                let message = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "(no message)".into());
                tracing::error!(thread = %name, panic = %message, "a loop thread panicked");
                panicked.get_or_insert(ServeError::LoopPanic { thread: name, message });
            }
        }
        // The loops have stopped: the recording's writers drain and close their files.
        let recorded = match recorder {
            Some(r) => Some(
                tokio::task::spawn_blocking(move || r.finish())
                    .await
                    .unwrap_or_else(|_| Err(crate::record::RecordingError::Panicked("all".into()))),
            ),
            None => None,
        };
        let _ = stop_tx.send(true);
        for s in servers {
            let _ = s.await;
        }
        if let Some(t) = rerun_task {
            let _ = t.await;
        }
        // Episodes in progress end without a reward; then the writer drains and stops.
        let mut summary = Summary { run, ..Summary::default() };
        let now = hub.clock().now();
        for (i, m) in hub.modalities().iter().enumerate() {
            let row = m.runtime.finish(now);
            if let Some(row) = row {
                hub.decisions().last(i, row).await;
            }
        }
        let _ = finish_tx.send(());
        let logged = match writer.await {
            Ok(r) => r?,
            Err(e) => return Err(ServeError::Grpc(format!("decision writer panicked: {e}"))),
        };
        for m in hub.modalities() {
            let (bandit, offsets) = {
                let rt = m.episode_loop();
                let l2 = &rt.l2;
                (l2.bandit.clone(), (0..l2.bandit.arms()).map(|a| l2.arms.offsets(a).to_vec()).collect::<Vec<_>>())
            };
            store.save_stats(&m.name, &bandit).await?;
            store
                .save_table(&m.name, bandit.table(), &|a| offsets.get(usize::from(a)).cloned().unwrap_or_default())
                .await?;
            summary.frames += m.counters.frames.load(Ordering::Relaxed);
            summary.clamped += m.counters.clamped.load(Ordering::Relaxed);
            summary.reading_faults += m.counters.reading_faults.load(Ordering::Relaxed);
            summary.l3_runs += m.counters.l3_runs.load(Ordering::Relaxed);
            summary.per_modality.push((
                m.name.clone(),
                m.counters.frames.load(Ordering::Relaxed),
                m.counters.l3_runs.load(Ordering::Relaxed),
            ));
        }
        summary.decisions = logged;
        // A recording that failed (a full disk) fails the run, after everything else is saved.
        let failed = panicked.is_some() || matches!(recorded, Some(Err(_)));
        store.finish_run(run, if failed { "failed" } else { "finished" }).await?;
        store.checkpoint().await?;
        if let Some(e) = panicked {
            return Err(e);
        }
        summary.recorded = recorded.transpose()?.unwrap_or_default();
        info!(?summary, "stopped");
        Ok(summary)
    }
}

/// Builds every configured modality: its device spec and L1/L2 loop (with the table and the
/// statistics the store holds for it) and its backend, through the registry.
pub async fn build_modalities(cfg: &Config, store: &Store, bus: &Arc<Bus>) -> Result<Vec<Arc<Modality>>, ServeError> {
    let registry = crate::backends::registry();
    let mut out = Vec::new();
    for m in &cfg.modalities {
        let (device_file, reflex) = load_device(&m.device)?;
        let lc = LoopConfig { strategy: m.strategy, seed: m.seed, mode: m.mode, consolidation: m.consolidation };
        let mut control = EpisodeLoop::new(device_file, reflex, &lc)?;
        let b = &mut control.l2.bandit;
        store.register_policy(&m.name, control.reflex.envelope().device(), b.contexts(), b.arms()).await?;
        let table = store.load_table(&m.name, b.contexts(), b.arms()).await?;
        b.set_table(table).map_err(|source| StoreError::Shape { modality: m.name.clone(), source })?;
        store.load_stats(&m.name, b).await?;
        let assets = cfg.assets();
        let resolve = move |p: &std::path::Path| assets.resolve(p).map_err(|e| e.to_string());
        let ctx = BuildContext {
            name: &m.name,
            reflex: &control.reflex,
            seed: m.seed,
            reward_alpha: m.reward_alpha,
            bus: bus.clone(),
            resolve: &resolve,
        };
        let err = |error| ServeError::Source { modality: m.name.clone(), error };
        let links = registry.check(&m.source).map_err(err)?.links.into_iter().map(|(name, _)| name).collect();
        let backend = registry.build(&m.source, &ctx).map_err(err)?;
        let spec = ModalitySpec { name: m.name.clone(), signals_from: m.signals_from.clone(), links };
        let core = ati_runtime::Modality::new(&spec, control, backend);
        {
            let (c, control) = (&core.caps, core.control());
            let b = &control.l2.bandit;
            info!(
                modality = %m.name, backend = c.kind, device = %control.device_file, rate_hz = format!("{:.1}",
                    1.0 / c.period.as_secs_f64()),
                consolidated = b.table().consolidated(), mode = ?b.mode(), l3 = c.l3.as_deref().unwrap_or("none"),
                "modality ready"
            );
        }
        out.push(Arc::new(Modality::new(core)));
    }
    if let Some(f) = ati_onnx::loaded() {
        info!(library = %f.path.display(), found = f.origin, version = f.version().as_deref().unwrap_or("unknown"),
            "ONNX Runtime");
    }
    Ok(out)
}

/// Which modalities share a loop thread: those linked through the bus (a backend reading
/// another's topic, a modality borrowing another's readings) run together, in config order, so
/// what one publishes the other reads in the same order every run; all of them in simulated time.
fn loop_groups(hub: &Hub, sim: bool) -> Vec<Vec<usize>> {
    let n = hub.modalities().len();
    if sim {
        return vec![(0..n).collect()];
    }
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for (i, m) in hub.modalities().iter().enumerate() {
        for other in m.runtime.links() {
            if let Some((j, _)) = hub.find(other) {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for i in 0..n {
        let r = root(&mut parent, i);
        match groups.iter_mut().find(|g| g[0] == r) {
            Some(g) => g.push(i),
            None => groups.push(vec![i]),
        }
    }
    groups
}

/// One loop thread: its modalities, each at its own period, until stopped or `end`.
fn run_group(hub: &Arc<Hub>, group: &[usize], stop: &AtomicBool, sim: Option<&SimClock>, end: Option<Timestamp>) {
    let periods: Vec<Duration> = group.iter().map(|&i| hub.modalities()[i].runtime.caps.period).collect();
    let time = match sim {
        Some(s) => Time::Sim(s),
        None => Time::Wall(hub.clock().as_ref()),
    };
    // This thread is the only reader of its modalities' L4 answers, for the whole run.
    let mut advice: Vec<Option<mpsc::UnboundedReceiver<Advice>>> =
        group.iter().map(|&i| hub.modalities()[i].escalation.take_advice()).collect();
    schedule::run(&periods, time, stop, end, |slot: Slot| {
        let index = group[slot.index];
        let m = &hub.modalities()[index];
        if slot.skipped > 0 {
            m.counters.skipped_ticks.fetch_add(slot.skipped, Ordering::Relaxed);
        }
        let now = if sim.is_some() { slot.due } else { hub.clock().now() };
        let (t, cpu) = (Instant::now(), crate::timing::thread_cpu());
        step(hub, index, m, slot.tick, now, advice[slot.index].as_mut());
        m.record_step(t.elapsed(), crate::timing::thread_cpu().saturating_sub(cpu));
        // The frame's deadline is the next tick's due time; in simulated time nothing is late.
        if sim.is_none() && hub.clock().now() > slot.due.after(periods[slot.index]) {
            m.counters.deadline_misses.fetch_add(1, Ordering::Relaxed);
        }
    });
}

/// One tick of one modality through the runtime, then what the daemon adds: counters, the
/// e-stop log line, the decision log, escalation, telemetry.
fn step(
    hub: &Arc<Hub>,
    index: usize,
    m: &Arc<Modality>,
    tick: u64,
    now: Timestamp,
    advice: Option<&mut mpsc::UnboundedReceiver<Advice>>,
) {
    let mut t = m.runtime.tick(tick, now, hub.bus(), hub.router());
    m.escalation.enter_scene(t.scene);
    let raw = t.raw.take();
    m.record_inputs(tick, t.ended.as_ref(), raw);
    // The clock is read once, and only on ticks that decided (a frame): the telemetry's last-frame
    // time and the frame's copy below both use it; `observe` reads it only then.
    let uptime_ms = if t.step.is_some() { hub.uptime_ms() } else { 0 };
    m.observe(&t, uptime_ms);
    if let Some(row) = t.ended.take() {
        hub.decisions().from_loop(index, row, &m.waits.log);
    }
    let Some(s) = t.step else { return };
    let obs = t.obs;
    // The frame is copied only while the dashboard watches it or Rerun's next frame is due.
    let image = match &obs.payload {
        Some(ati_core::escalation::Payload::Image { width, height, channels: 3, data })
            if m.image_wanted(uptime_ms, now.0) =>
        {
            Some(Arc::new(RgbImage { width: *width, height: *height, rgb: data.clone() }))
        }
        _ => None,
    };
    // Escalated only what the configured L4 says it can answer about (`Escalator::accepts`).
    if let Some((Route::Escalate, _)) = &t.route
        && let Some(p) = obs.payload
        && hub.l4().is_some_and(|l4| l4.accepts(&p).is_ok())
        && let Some(handoff) = hub.handoff()
    {
        handoff.submit(&m.escalation, p, now, t.scene);
    }
    // The latest answer merged since the last frame, if any.
    let mut l4 = None;
    if let Some(rx) = advice {
        while let Ok(a) = rx.try_recv() {
            l4 = Some(a);
        }
    }
    let e = Event {
        at: now,
        frame: tick,
        readings: s.readings,
        view: s.view,
        context: s.context,
        arm: s.arm,
        qv: obs.qv,
        l3: obs.l3,
        detections: obs.detections,
        route: t.route,
        l4,
        image,
        trace: obs.trace,
    };
    m.publish(e);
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
