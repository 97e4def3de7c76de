//! `atid bench peers`: ATI against what a user would pick instead, in one run. The in-process
//! stages are `ati_bench::peers`; this module adds what needs the daemon itself:
//! - `Decide` over gRPC against a Python grpcio server with the same L1/L2 rule (`peers.py
//!   serve-decide`): both servers up at once, the same Rust client alternating between them, closed
//!   loop at 1–256 clients and open loop at a fixed rate (latency from each request's scheduled
//!   time, so a stalled server is not excused by coordinated omission);
//! - the resident memory of `atid serve` in the default configuration, sampled over its first
//!   seconds;
//! - the L4 path against MLServer ([`l4`]).

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::scaling::Curve;
use super::{PeersError, Row};
use ati_proto::v1 as pb;
use ati_runtime::histogram::quantile;

use atid::config::Config;

/// The control plane's part of a peers run.
#[derive(Debug, Clone)]
pub struct ControlOptions {
    pub root: PathBuf,
    pub python: PathBuf,
    pub out: PathBuf,
    /// Seconds per load point per server per round.
    pub seconds: f64,
    /// Rounds (each measures every point on both servers, alternating).
    pub rounds: usize,
    /// The open-loop rate of the latency goal.
    pub rate: f64,
    /// Seconds the default `atid serve` is watched for its memory.
    pub rss_seconds: f64,
}

pub(super) fn err(e: impl std::fmt::Display) -> PeersError {
    PeersError::Io(e.to_string())
}

/// A child process killed when dropped.
pub(super) struct Server {
    pub(super) child: Child,
    pub(super) what: &'static str,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub(super) fn free_port() -> Result<u16, PeersError> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(err)?;
    Ok(l.local_addr().map_err(err)?.port())
}

/// The `atid` binary: `$ATID_BIN` (what `atid bench` sets), else `atid` beside this binary.
fn atid_bin() -> Result<PathBuf, PeersError> {
    if let Some(p) = std::env::var_os("ATID_BIN") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().map_err(err)?;
    let atid = exe.with_file_name(format!("atid{}", std::env::consts::EXE_SUFFIX));
    if atid.is_file() {
        Ok(atid)
    } else {
        Err(PeersError::Ati(format!("no atid binary beside {} (build it: cargo build -p atid)", exe.display())))
    }
}

/// `atid serve` (the binary beside this one), with `config` (None: the embedded default), on its own store,
/// on `grpc` (and, given, its `/metrics` on `http`; else no HTTP listener).
fn start_atid(
    config: Option<&Path>,
    db: &Path,
    grpc: SocketAddr,
    http: Option<SocketAddr>,
) -> Result<Server, PeersError> {
    let exe = atid_bin()?;
    let _ = std::fs::remove_file(db);
    let mut c = Command::new(exe);
    if let Some(p) = config {
        c.arg("--config").arg(p);
    }
    c.arg("--db")
        .arg(db)
        .args(["serve", "--grpc", &grpc.to_string(), "--http", &http.map(|a| a.to_string()).unwrap_or_default()])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    let child = c.spawn().map_err(|e| PeersError::Ati(format!("starting atid serve: {e}")))?;
    Ok(Server { child, what: "atid serve" })
}

async fn connect(
    addr: SocketAddr,
    within: Duration,
    server: &mut Server,
) -> Result<tonic::transport::Channel, PeersError> {
    let t = Instant::now();
    loop {
        let ep = tonic::transport::Endpoint::from_shared(format!("http://{addr}")).map_err(err)?.tcp_nodelay(true);
        match ep.connect().await {
            Ok(ch) => return Ok(ch),
            Err(e) if t.elapsed() > within => {
                return Err(PeersError::Ati(format!(
                    "{} at {addr} did not answer within {within:?}: {e}",
                    server.what
                )));
            }
            Err(_) => {}
        }
        if let Ok(Some(st)) = server.child.try_wait() {
            return Err(PeersError::Ati(format!("{} exited with {st} before it served", server.what)));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

fn request(i: usize) -> pb::DecideRequest {
    // Readings spread over the context space, as a robot's are.
    let f = (i % 64) as f64 / 64.0;
    pb::DecideRequest {
        modality: "camera".into(),
        readings: [
            ("lux".to_string(), 2.0 + 400.0 * f * f),
            ("acc".to_string(), 6.0 * f),
            ("gyro".to_string(), 2.5 * (1.0 - f)),
        ]
        .into_iter()
        .collect(),
        ..Default::default()
    }
}

/// Latencies (ms) and errors of one load point.
#[derive(Debug, Default, Clone)]
struct Point {
    lat_ms: Vec<f64>,
    /// Open loop: how late each request left against its schedule (the client's own delay).
    lag_ms: Vec<f64>,
    errors: u64,
    seconds: f64,
}

impl Point {
    fn rps(&self) -> f64 {
        self.lat_ms.len() as f64 / self.seconds.max(1e-9)
    }
    fn q(&self, p: f64) -> f64 {
        quantile(&self.lat_ms, p)
    }
    fn merge(&mut self, o: Point) {
        self.lat_ms.extend(o.lat_ms);
        self.lag_ms.extend(o.lag_ms);
        self.errors += o.errors;
        self.seconds += o.seconds;
    }
}

fn channels_for(chs: &[tonic::transport::Channel], clients: usize) -> Vec<tonic::transport::Channel> {
    chs.iter().take(clients.clamp(1, chs.len())).cloned().collect()
}

/// `clients` closed-loop callers for `seconds`.
async fn closed(chs: &[tonic::transport::Channel], clients: usize, seconds: f64) -> Point {
    let stop = Arc::new(AtomicBool::new(false));
    let mut set = tokio::task::JoinSet::new();
    let chs = channels_for(chs, clients);
    for i in 0..clients {
        let (mut c, stop) = (pb::decision_client::DecisionClient::new(chs[i % chs.len()].clone()), stop.clone());
        set.spawn(async move {
            let mut p = Point::default();
            let mut k = i;
            while !stop.load(Ordering::Relaxed) {
                let t = Instant::now();
                k += 7;
                match c.decide(request(k)).await {
                    Ok(_) => p.lat_ms.push(t.elapsed().as_secs_f64() * 1e3),
                    Err(_) => p.errors += 1,
                }
            }
            p
        });
    }
    let t = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    stop.store(true, Ordering::Relaxed);
    let mut all = Point::default();
    while let Some(r) = set.join_next().await {
        if let Ok(p) = r {
            all.merge(Point { seconds: 0.0, ..p });
        }
    }
    all.seconds = t.elapsed().as_secs_f64();
    all
}

/// Requests at `rate` per second for `seconds`, each sent at its scheduled time (in bursts per
/// millisecond: tokio's timer ticks in ms), latency measured from that time.
async fn open(chs: &[tonic::transport::Channel], rate: f64, seconds: f64) -> Point {
    let start = Instant::now();
    let total = (rate * seconds) as usize;
    let mut set = tokio::task::JoinSet::new();
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut sent = 0usize;
    while sent < total {
        tick.tick().await;
        let due = ((start.elapsed().as_secs_f64() * rate) as usize).min(total);
        while sent < due {
            let scheduled = start + Duration::from_secs_f64(sent as f64 / rate);
            let mut c = pb::decision_client::DecisionClient::new(chs[sent % chs.len()].clone());
            let k = sent;
            set.spawn(async move {
                // From the actual send (tokio's timer wakes up to 1 ms late: the client's delay,
                // reported apart as the dispatch lag). Sends never wait for earlier answers, so a
                // stalled server still shows in the latency.
                let sent = Instant::now();
                let lag = sent.saturating_duration_since(scheduled).as_secs_f64() * 1e3;
                let r = tokio::time::timeout(Duration::from_secs(5), c.decide(request(k))).await;
                (sent.elapsed().as_secs_f64() * 1e3, lag, matches!(r, Ok(Ok(_))))
            });
            sent += 1;
        }
    }
    let mut p = Point::default();
    while let Some(r) = set.join_next().await {
        match r {
            Ok((ms, lag, true)) => {
                p.lat_ms.push(ms);
                p.lag_ms.push(lag);
            }
            _ => p.errors += 1,
        }
    }
    p.seconds = seconds;
    p
}

/// The daemon's `Decide` latency histogram, cumulative buckets, from its `/metrics`.
async fn decide_buckets(http: SocketAddr) -> Result<Vec<(f64, f64)>, PeersError> {
    let text = atid::load::get(http, "/metrics", "")
        .await
        .map_err(|e| PeersError::Ati(format!("reading atid's /metrics on {http}: {e}")))?;
    Ok(atid::load::buckets(&text, "atid_rpc_seconds", "method=\"/ati.v1.Decision/Decide\""))
}

/// Adds `after − before` (cumulative buckets of one histogram, the same bounds) into `sum`.
fn add_delta(sum: &mut Vec<(f64, f64)>, before: &[(f64, f64)], after: &[(f64, f64)]) {
    sum.resize(after.len(), (0.0, 0.0));
    for (s, &(le, n)) in sum.iter_mut().zip(after) {
        let was = before.iter().find(|(b, _)| *b == le).map_or(0.0, |&(_, m)| m);
        *s = (le, s.1 + n - was);
    }
}

/// The default `atid serve`'s resident memory, sampled every 200 ms over `seconds` once it serves:
/// the median and the largest sample.
async fn default_rss(out: &Path, seconds: f64) -> Result<(f64, f64), PeersError> {
    let grpc = SocketAddr::from(([127, 0, 0, 1], free_port()?));
    let mut s = start_atid(None, &out.join("peers-rss.db"), grpc, None)?;
    connect(grpc, Duration::from_secs(120), &mut s).await?;
    let mut v = Vec::new();
    let t = Instant::now();
    while t.elapsed().as_secs_f64() < seconds {
        tokio::time::sleep(Duration::from_millis(200)).await;
        v.extend(atid::load::proc_sample(s.child.id()).map(|(mb, _)| mb));
    }
    Ok((quantile(&v, 0.5), quantile(&v, 1.0)))
}

/// The lap bench's smoke run (`atid bench laps --quick`: 2 scenes, 4 laps each, 12 training laps)
/// with 1, 2 and 4 workers: its wall time, which should halve from 1 to 2 workers on 2 cores and
/// then stay.
pub async fn laps_vs_workers(root: &Path, out: &Path, workers: &[usize]) -> Result<Curve, PeersError> {
    use crate::laps;
    let cfg = Config::embedded().map_err(err)?;
    let camera = cfg.modalities.iter().find(|m| m.name == "camera");
    let mut pts = Vec::new();
    for &w in workers {
        let dir = out.join(format!("peers-laps-{w}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).map_err(err)?;
        let opts = laps::LapsOptions {
            out: dir.clone(),
            scenes: root.join("data/scenes"),
            models: root.join("models/efficientnet-lite0"),
            db: dir.join("laps.db"),
            laps: 4,
            train_laps: 12,
            train_scene: None,
            seed: 1,
            light: laps::LightMode::Both,
            ablation_tau: false,
            workers: w,
            max_scenes: Some(2),
            strategy: camera.map(|m| m.strategy).unwrap_or_default(),
            consolidation: camera.map(|m| m.consolidation).unwrap_or_default(),
            rule: cfg.router,
            progress: false,
            network: None,
            remote_l4: None,
        };
        let run = laps::run(&opts).await.map_err(|e| PeersError::Ati(format!("lap bench with {w} workers: {e}")))?;
        pts.push((w as f64, run.wall_s));
    }
    Ok(Curve {
        name: "laps_vs_workers".into(),
        title: "lap bench smoke run (2 scenes × 4 laps, 12 training laps) vs workers".into(),
        x: "workers".into(),
        y: "wall time, s".into(),
        log_x: false,
        series: vec![("wall time".into(), pts)],
    })
}

/// The default configuration with the camera's explorer set to ε-greedy: the rule the Python
/// server implements.
fn peer_config(path: &Path) -> Result<(), PeersError> {
    let mut cfg = Config::embedded().map_err(err)?;
    for m in &mut cfg.modalities {
        if m.name == "camera" {
            m.strategy = ati_core::calibration::Strategy::EPSILON_GREEDY;
        }
    }
    let text = toml::to_string(&cfg).map_err(err)?;
    std::fs::write(path, text).map_err(|e| err(format!("{}: {e}", path.display())))
}

/// Decide over gRPC, ATI against grpcio, and the default daemon's memory.
/// `rtt_ns`: the loopback round trip measured in the same run (the latency's floor).
pub async fn run(o: &ControlOptions, rtt_ns: f64) -> Result<(Vec<Row>, Vec<Curve>), PeersError> {
    let dir = o.out.join("peers-inputs");
    std::fs::create_dir_all(&dir).map_err(err)?;
    let (rss_median, rss_max) = default_rss(&dir, o.rss_seconds).await?;

    let cfg = dir.join("atid-peers.toml");
    peer_config(&cfg)?;
    let (a_addr, p_addr) =
        (SocketAddr::from(([127, 0, 0, 1], free_port()?)), SocketAddr::from(([127, 0, 0, 1], free_port()?)));
    let a_http = SocketAddr::from(([127, 0, 0, 1], free_port()?));
    let mut ati = start_atid(Some(&cfg), &dir.join("peers.db"), a_addr, Some(a_http))?;
    let device = dir.join("sim-camera.toml");
    std::fs::write(&device, ati_core::devices::SIM_CAMERA).map_err(err)?;
    let log = std::fs::File::create(o.out.join("peers-grpcio.log")).map_err(err)?;
    let mut child = Command::new(&o.python)
        .arg(o.root.join("daemon/bench/peers/peers.py"))
        .args(["serve-decide", "--port", &p_addr.port().to_string(), "--threads", "16"])
        .arg("--device")
        .arg(&device)
        .arg("--proto-root")
        .arg(o.root.join("proto"))
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .map_err(|e| PeersError::Python(format!("starting the grpcio server: {e}")))?;
    let stdout = child.stdout.take();
    let mut py = Server { child, what: "the grpcio server" };
    if let Some(s) = stdout {
        let mut line = String::new();
        let ready = tokio::task::spawn_blocking(move || BufReader::new(s).read_line(&mut line).map(|_| line))
            .await
            .map_err(err)?
            .map_err(err)?;
        if ready.trim() != "ready" {
            return Err(PeersError::Python(format!(
                "the grpcio server did not start (said {ready:?}); see target/bench/peers-grpcio.log"
            )));
        }
    }
    let mut a_ch = Vec::new();
    let mut p_ch = Vec::new();
    for _ in 0..4 {
        a_ch.push(connect(a_addr, Duration::from_secs(120), &mut ati).await?);
        p_ch.push(connect(p_addr, Duration::from_secs(30), &mut py).await?);
    }
    // Both answer before anything is timed (and warm up).
    let _ = closed(&a_ch, 4, 0.5).await;
    let _ = closed(&p_ch, 4, 0.5).await;

    let clients = [1usize, 4, 16, 64, 256];
    let mut a_pts = vec![Point::default(); clients.len()];
    let mut p_pts = vec![Point::default(); clients.len()];
    let (mut a_open, mut p_open) = (Point::default(), Point::default());
    // The daemon's own time per Decide over the open-loop runs (`atid_rpc_seconds`, request to
    // response headers), beside the client's: the difference is the network, the client and the
    // server's queueing before the method runs.
    let mut server_open: Vec<(f64, f64)> = Vec::new();
    for _ in 0..o.rounds.max(1) {
        for (i, &c) in clients.iter().enumerate() {
            a_pts[i].merge(closed(&a_ch, c, o.seconds).await);
            p_pts[i].merge(closed(&p_ch, c, o.seconds).await);
        }
        let before = decide_buckets(a_http).await?;
        a_open.merge(open(&a_ch, o.rate, o.seconds).await);
        let after = decide_buckets(a_http).await?;
        add_delta(&mut server_open, &before, &after);
        p_open.merge(open(&p_ch, o.rate, o.seconds).await);
    }
    let server_p99_ms = atid::load::bucket_quantile(&server_open, 0.99).map(|s| s * 1e3);
    let ati_alive = ati.child.try_wait().ok().flatten().is_none();
    drop(ati);
    drop(py);
    if !ati_alive {
        return Err(PeersError::Ati("atid serve exited during the load".into()));
    }

    let rtt_ms = rtt_ns / 1e6;
    let peer = "Python grpcio 1.81 server, 16 threads, the same rule (peers.py serve-decide)";
    let mut rows = Vec::new();
    let k16 = clients.iter().position(|&c| c == 16).unwrap_or(0);
    let mut r = Row::new("control plane", "Decide throughput, 16 closed-loop clients over 4 connections", "rps");
    r.ati = a_pts[k16].rps();
    let r = r.peer(peer, Some(p_pts[k16].rps()));
    let met = r.advantage.is_some_and(|a| a >= 3.0);
    rows.push(
        r.goal("≥ 3× the grpcio server", met)
            .outputs(format!("errors ATI {}, peer {}", a_pts[k16].errors, p_pts[k16].errors))
            .note(
                "ATI's Decide does more than the peer's: it validates every reading against the envelope, reports \
                the baseline and the clamp reasons, counts, and logs the decision (with its propensity) to SQLite \
                through the store's writer; the peer answers from memory. The daemon's own loops (camera, IMU, \
                cochlea) run beside it, and take the same cores from both servers.",
            ),
    );
    let mut r = Row::new("control plane", &format!("Decide p99, open loop at {:.0}/s", o.rate), "ms");
    r.ati = a_open.q(0.99);
    let r = r.peer(peer, Some(p_open.q(0.99)));
    // The goal is relative to this machine: 25 loopback round trips, measured in the same run.
    let limit = 25.0 * rtt_ms;
    let met = r.ati <= limit && a_open.errors == 0;
    rows.push(r.bound(rtt_ms, "one loopback TCP round trip").goal(&format!("p99 ≤ 25 round trips ({limit:.2} \
        ms) at {:.0}/s", o.rate), met).outputs(format!(
        "answered ATI {:.0}/s ({} errors), peer {:.0}/s ({} errors); the p10–p90 column is ATI's p50–p90; the client \
            sent {:.2} ms late at p99; inside the daemon (atid_rpc_seconds, request to response headers) p99 ≤ {}",
        a_open.rps(),
        a_open.errors,
        p_open.rps(),
        p_open.errors,
        quantile(&a_open.lag_ms, 0.99),
        match server_p99_ms {
            Some(ms) if ms.is_finite() => format!("{ms} ms (its histogram's bucket)"),
            Some(_) => "more than its largest bucket".to_string(),
            None => "(no Decide counted)".to_string(),
        }
    )));
    let mut r = Row::new("memory", "atid serve RSS, default configuration (median of 200 ms samples)", "MB");
    r.ati = rss_median;
    rows.push(r.goal("≤ 150 MB", rss_median <= 150.0).outputs(format!("largest sample {rss_max:.1} MB over {:.0} \
        s", o.rss_seconds)).note(
        "The in-process L4 (the camera's TTA classifier) runs its six views one at a time without ONNX Runtime's \
            arena and hands the freed pages back after each call (`Memory::Lean` + malloc_trim): between calls the \
            daemon holds about 133–140 MB, during a call up to ~155 MB. With the arena and the 6-view batch it held \
            256–263 MB.",
    ));

    let series = |name: &str, pts: &[Point], f: &dyn Fn(&Point) -> f64| {
        (name.to_string(), clients.iter().zip(pts).map(|(&c, p)| (c as f64, f(p))).collect())
    };
    let curves = vec![
        Curve {
            name: "decide_p99_vs_clients".into(),
            title: "Decide p99 latency vs closed-loop clients".into(),
            x: "clients".into(),
            y: "p99 ms".into(),
            log_x: true,
            series: vec![series("ATI", &a_pts, &|p| p.q(0.99)), series("grpcio peer", &p_pts, &|p| p.q(0.99))],
        },
        Curve {
            name: "decide_rps_vs_clients".into(),
            title: "Decide throughput vs closed-loop clients".into(),
            x: "clients".into(),
            y: "decisions per second".into(),
            log_x: true,
            series: vec![series("ATI", &a_pts, &|p| p.rps()), series("grpcio peer", &p_pts, &|p| p.rps())],
        },
    ];
    Ok((rows, curves))
}
