//! `atid load`: a bounded load generator against a running `atid serve`, on loopback only.
//!
//! For a fixed time it runs, at once: closed-loop `Decide` callers spread over a few connections,
//! `DecideStream` streams sending at a fixed rate, telemetry subscribers taking every frame, and
//! dashboard pollers (the live cards, the camera's frame, `…/table`, `…/qv`, `/metrics`, as the page does). Before the
//! load
//! it watches the daemon idle for as long, so the loop's deadline misses and waits are compared
//! with and without load in the same run. With the daemon's pid it samples resident memory and
//! open descriptors every second (RSS slope by least squares).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ati_proto::v1 as pb;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// What to run, and for how long (`atid load`'s options).
#[derive(Debug, Clone, clap::Args)]
pub struct LoadSpec {
    /// The daemon's gRPC address (loopback only).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub grpc: std::net::SocketAddr,
    /// The daemon's HTTP address (loopback only).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// Bearer token, if the daemon's reads need one (`ATI_TOKEN`).
    #[arg(long, env = "ATI_TOKEN", default_value = "")]
    pub token: String,
    /// The daemon's pid, to sample its memory and descriptors.
    #[arg(long)]
    pub pid: Option<u32>,
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Idle seconds watched before the load.
    #[arg(long, default_value_t = 20.0)]
    pub baseline_seconds: f64,
    /// Closed-loop Decide callers.
    #[arg(long, default_value_t = 32)]
    pub callers: usize,
    /// gRPC connections the callers, streams and subscribers share.
    #[arg(long, default_value_t = 4)]
    pub connections: usize,
    #[arg(long, default_value_t = 16)]
    pub streams: usize,
    #[arg(long, default_value_t = 100.0)]
    pub stream_hz: f64,
    #[arg(long, default_value_t = 8)]
    pub subscribers: usize,
    /// Dashboard pollers (what an open page asks: the live cards, the camera frame, table, QV, /metrics).
    #[arg(long, default_value_t = 4)]
    pub pollers: usize,
    #[arg(long, default_value_t = 5.0)]
    pub poll_hz: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{what} {addr} is not a loopback address: `atid load` loads only this machine's daemon")]
    NotLoopback { what: &'static str, addr: SocketAddr },
    #[error("cannot reach the daemon's {what} at {addr}: {reason}")]
    Unreachable { what: &'static str, addr: SocketAddr, reason: String },
}

/// The camera loop's counters, from `/metrics`.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LoopSample {
    pub frames: f64,
    pub deadline_misses: f64,
    pub skipped_ticks: f64,
    pub waits: f64,
    pub wait_seconds: f64,
    pub telemetry_dropped: f64,
    pub step_p99_ms: f64,
    pub step_cpu_p99_ms: f64,
}

/// One phase's loop figures: what changed over it.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LoopPhase {
    pub seconds: f64,
    pub frames: f64,
    pub deadline_misses: f64,
    pub skipped_ticks: f64,
    pub waits: f64,
    pub wait_ms: f64,
    pub telemetry_dropped: f64,
    /// At the end of the phase (over the last 4096 frames).
    pub step_p99_ms: f64,
    pub step_cpu_p99_ms: f64,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Latency {
    pub count: u64,
    pub errors: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LoadReport {
    pub idle: LoopPhase,
    pub loaded: LoopPhase,
    pub decide: Latency,
    pub stream_replies: u64,
    pub stream_errors: u64,
    pub telemetry_events: u64,
    pub telemetry_errors: u64,
    pub polls: Latency,
    pub concurrent_streams: usize,
    pub rss_mb_start: f64,
    pub rss_mb_end: f64,
    pub rss_mb_per_min: f64,
    pub fds_start: u64,
    pub fds_max: u64,
    pub fds_end: u64,
}

fn loopback(what: &'static str, a: SocketAddr) -> Result<(), LoadError> {
    if a.ip().is_loopback() { Ok(()) } else { Err(LoadError::NotLoopback { what, addr: a }) }
}

/// `GET path` over a fresh connection; the body, or why not.
pub async fn get(http: SocketAddr, path: &str, token: &str) -> Result<String, String> {
    let mut s = tokio::net::TcpStream::connect(http).await.map_err(|e| e.to_string())?;
    let auth = if token.is_empty() { String::new() } else { format!("Authorization: Bearer {token}\r\n") };
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: {http}\r\n{auth}Connection: close\r\n\r\n").as_bytes())
        .await
        .map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    s.read_to_end(&mut out).await.map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&out);
    let (head, body) = text.split_once("\r\n\r\n").ok_or("no HTTP response")?;
    if !head.starts_with("HTTP/1.1 200") {
        return Err(head.lines().next().unwrap_or("").to_string());
    }
    Ok(body.to_string())
}

fn metric(text: &str, series: &str) -> f64 {
    text.lines().find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.trim().parse().ok()).unwrap_or(0.0)
}

/// A histogram's cumulative buckets in a Prometheus text exposition, `(le, count)` in order
/// (`+Inf` last), for the series whose labels start with `labels` (`method="/ati.v1.Decision/Decide"`).
pub fn buckets(text: &str, family: &str, labels: &str) -> Vec<(f64, f64)> {
    let prefix = format!("{family}_bucket{{{labels},le=\"");
    text.lines()
        .filter_map(|l| {
            let (le, rest) = l.strip_prefix(&prefix)?.split_once('"')?;
            let le = if le == "+Inf" { f64::INFINITY } else { le.parse().ok()? };
            Some((le, rest.rsplit(' ').next()?.trim().parse().ok()?))
        })
        .collect()
}

/// The smallest bucket bound at or under which a fraction `q` of the observations of cumulative
/// `buckets` fall (`None` when there are none): an upper bound on the `q` quantile.
pub fn bucket_quantile(buckets: &[(f64, f64)], q: f64) -> Option<f64> {
    let total = buckets.last()?.1;
    if total <= 0.0 {
        return None;
    }
    buckets.iter().find(|(_, n)| *n >= q * total).map(|(le, _)| *le)
}

async fn sample(http: SocketAddr, token: &str) -> Result<LoopSample, LoadError> {
    let m = get(http, "/metrics", token).await.map_err(|reason| LoadError::Unreachable {
        what: "HTTP port",
        addr: http,
        reason,
    })?;
    let cam = |name: &str| metric(&m, &format!("{name}{{modality=\"camera\"}}"));
    // Every lock the daemon counts, whatever it calls them.
    let total = |family: &str| -> f64 {
        let prefix = format!("{family}{{modality=\"camera\",");
        m.lines().filter(|l| l.starts_with(&prefix)).filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok()).sum()
    };
    let (waits, wait_seconds) = (total("atid_loop_waits_total"), total("atid_loop_wait_seconds_total"));
    Ok(LoopSample {
        frames: cam("atid_frames_total"),
        deadline_misses: cam("atid_deadline_misses_total"),
        skipped_ticks: cam("atid_skipped_ticks_total"),
        waits,
        wait_seconds,
        telemetry_dropped: metric(&m, "atid_telemetry_dropped_total"),
        step_p99_ms: 1e3 * metric(&m, "atid_frame_step_seconds{modality=\"camera\",quantile=\"0.99\"}"),
        step_cpu_p99_ms: 1e3 * metric(&m, "atid_frame_step_cpu_seconds{modality=\"camera\",quantile=\"0.99\"}"),
    })
}

fn phase(a: LoopSample, b: LoopSample, seconds: f64) -> LoopPhase {
    LoopPhase {
        seconds,
        frames: b.frames - a.frames,
        deadline_misses: b.deadline_misses - a.deadline_misses,
        skipped_ticks: b.skipped_ticks - a.skipped_ticks,
        waits: b.waits - a.waits,
        wait_ms: 1e3 * (b.wait_seconds - a.wait_seconds),
        telemetry_dropped: b.telemetry_dropped - a.telemetry_dropped,
        step_p99_ms: b.step_p99_ms,
        step_cpu_p99_ms: b.step_cpu_p99_ms,
    }
}

/// The resident memory (MB) and open descriptors of process `pid`.
pub fn proc_sample(pid: u32) -> Option<(f64, u64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kib: f64 = s.lines().find_map(|l| l.strip_prefix("VmRSS:"))?.split_whitespace().next()?.parse().ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some((kib / 1024.0, fds))
}

fn latency(mut v: Vec<Duration>, errors: u64) -> Latency {
    v.sort();
    let q = |p: f64| v.get(((v.len().max(1) - 1) as f64 * p).round() as usize).map_or(0.0, |d| d.as_secs_f64() * 1e3);
    Latency { count: v.len() as u64, errors, p50_ms: q(0.5), p99_ms: q(0.99), max_ms: q(1.0) }
}

fn request(lux: f64) -> pb::DecideRequest {
    pb::DecideRequest {
        modality: "camera".into(),
        readings: [("lux".to_string(), lux), ("acc".to_string(), 1.4), ("gyro".to_string(), 0.4)].into_iter().collect(),
        ..Default::default()
    }
}

/// Runs the idle phase, then the load, and reports.
pub async fn run(spec: &LoadSpec) -> Result<LoadReport, LoadError> {
    use pb::decision_client::DecisionClient;
    use pb::telemetry_client::TelemetryClient;
    loopback("gRPC", spec.grpc)?;
    loopback("HTTP", spec.http)?;
    let unreachable = |reason: String| LoadError::Unreachable { what: "gRPC port", addr: spec.grpc, reason };
    let mut channels = Vec::new();
    for _ in 0..spec.connections.max(1) {
        let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", spec.grpc))
            .map_err(|e| unreachable(e.to_string()))?
            .tcp_nodelay(true)
            .connect()
            .await
            .map_err(|e| unreachable(e.to_string()))?;
        channels.push(ch);
    }
    let mut report = LoadReport::default();
    let mut mem: Vec<(f64, f64)> = Vec::new();
    if let Some((rss, fds)) = spec.pid.and_then(proc_sample) {
        (report.rss_mb_start, report.fds_start, report.fds_max) = (rss, fds, fds);
    }

    // Idle: the loop with nothing but this sampler.
    let s0 = sample(spec.http, &spec.token).await?;
    tokio::time::sleep(Duration::from_secs_f64(spec.baseline_seconds)).await;
    let s1 = sample(spec.http, &spec.token).await?;
    report.idle = phase(s0, s1, spec.baseline_seconds);

    let stop = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let mut tasks = tokio::task::JoinSet::new();
    enum Done {
        Calls(Vec<Duration>, u64),
        Stream(u64, u64),
        Events(u64, u64),
        Polls(Vec<Duration>, u64),
    }
    for i in 0..spec.callers {
        let (mut c, stop) = (DecisionClient::new(channels[i % channels.len()].clone()), stop.clone());
        tasks.spawn(async move {
            let (mut lat, mut errors) = (Vec::new(), 0);
            while !stop.load(Ordering::Relaxed) {
                let t = Instant::now();
                match c.decide(request(12.0 + i as f64)).await {
                    Ok(_) => lat.push(t.elapsed()),
                    Err(_) => errors += 1,
                }
            }
            Done::Calls(lat, errors)
        });
    }
    let period = Duration::from_secs_f64(1.0 / spec.stream_hz.max(0.1));
    for i in 0..spec.streams {
        let (mut c, stop) = (DecisionClient::new(channels[i % channels.len()].clone()), stop.clone());
        tasks.spawn(async move {
            let stop2 = stop.clone();
            let requests = async_stream_of(period, stop2);
            let (mut replies, mut errors) = (0, 0);
            match c.decide_stream(requests).await {
                Ok(r) => {
                    let mut r = r.into_inner();
                    loop {
                        match r.message().await {
                            Ok(Some(_)) => replies += 1,
                            Ok(None) => break,
                            Err(_) => {
                                errors += 1;
                                break;
                            }
                        }
                    }
                }
                Err(_) => errors += 1,
            }
            Done::Stream(replies, errors)
        });
    }
    for i in 0..spec.subscribers {
        let (mut c, stop) = (TelemetryClient::new(channels[i % channels.len()].clone()), stop.clone());
        tasks.spawn(async move {
            let (mut events, mut errors) = (0, 0);
            match c.subscribe(pb::SubscribeRequest { modalities: vec![], max_hz: 0.0, only_with_qv: false }).await {
                Ok(r) => {
                    let mut r = r.into_inner();
                    while !stop.load(Ordering::Relaxed) {
                        match tokio::time::timeout(Duration::from_millis(200), r.message()).await {
                            Ok(Ok(Some(_))) => events += 1,
                            Ok(Ok(None)) => break,
                            Ok(Err(_)) => {
                                errors += 1;
                                break;
                            }
                            Err(_) => {}
                        }
                    }
                }
                Err(_) => errors += 1,
            }
            Done::Events(events, errors)
        });
    }
    let poll_period = Duration::from_secs_f64(1.0 / spec.poll_hz.max(0.1));
    for _ in 0..spec.pollers {
        let (http, token, stop) = (spec.http, spec.token.clone(), stop.clone());
        tasks.spawn(async move {
            let (mut lat, mut errors, mut since) = (Vec::new(), 0, 0u64);
            let mut tick = tokio::time::interval(poll_period);
            while !stop.load(Ordering::Relaxed) {
                tick.tick().await;
                let t = Instant::now();
                let qv = format!("/api/v1/modalities/camera/qv?since_frame={since}");
                let mut ok = true;
                // What an open dashboard asks each second: the live cards, the camera's frame, the QV
                // history, the table (every 3 s in the page; here each poll) and /metrics.
                for path in [
                    "/api/v1/modalities/camera/live",
                    "/api/v1/modalities/imu/live",
                    "/api/v1/modalities/cochlea/live",
                    "/api/v1/modalities/camera/frame",
                    "/api/v1/modalities/camera/table",
                    qv.as_str(),
                    "/metrics",
                ] {
                    match get(http, path, &token).await {
                        Ok(body) if path == qv => {
                            since = body
                                .rsplit("\"frame\":")
                                .next()
                                .and_then(|v| v.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok())
                                .unwrap_or(since);
                        }
                        Ok(_) => {}
                        // Until a frame has been measured since the first ask, there is none.
                        Err(e) if path.ends_with("/frame") && e.contains(" 404 ") => {}
                        Err(_) => ok = false,
                    }
                }
                if ok { lat.push(t.elapsed()) } else { errors += 1 }
            }
            Done::Polls(lat, errors)
        });
    }
    report.concurrent_streams = spec.streams + spec.subscribers;

    // Sample memory and descriptors every second while the load runs.
    let until = started + Duration::from_secs_f64(spec.seconds);
    while Instant::now() < until {
        tokio::time::sleep(Duration::from_secs(1).min(until.saturating_duration_since(Instant::now()))).await;
        if let Some((rss, fds)) = spec.pid.and_then(proc_sample) {
            mem.push((started.elapsed().as_secs_f64(), rss));
            report.fds_max = report.fds_max.max(fds);
        }
    }
    let s2 = sample(spec.http, &spec.token).await?;
    report.loaded = phase(s1, s2, started.elapsed().as_secs_f64());
    stop.store(true, Ordering::Relaxed);
    let (mut calls, mut call_errors, mut polls, mut poll_errors) = (Vec::new(), 0, Vec::new(), 0);
    while let Some(r) = tasks.join_next().await {
        match r {
            Ok(Done::Calls(l, e)) => {
                calls.extend(l);
                call_errors += e;
            }
            Ok(Done::Stream(n, e)) => {
                report.stream_replies += n;
                report.stream_errors += e;
            }
            Ok(Done::Events(n, e)) => {
                report.telemetry_events += n;
                report.telemetry_errors += e;
            }
            Ok(Done::Polls(l, e)) => {
                polls.extend(l);
                poll_errors += e;
            }
            Err(_) => call_errors += 1,
        }
    }
    report.decide = latency(calls, call_errors);
    report.polls = latency(polls, poll_errors);
    drop(channels);
    // Descriptors once the clients are gone (the server closes its side within a moment).
    tokio::time::sleep(Duration::from_millis(500)).await;
    if let Some((rss, fds)) = spec.pid.and_then(proc_sample) {
        (report.rss_mb_end, report.fds_end) = (rss, fds);
    }
    report.rss_mb_per_min = 60.0 * slope(&mem);
    Ok(report)
}

/// `DecideRequest`s every `period` until `stop`, with the light stepping so the slew limit works.
fn async_stream_of(
    period: Duration,
    stop: Arc<AtomicBool>,
) -> impl tokio_stream::Stream<Item = pb::DecideRequest> + Send + 'static {
    let tick = tokio_stream::wrappers::IntervalStream::new(tokio::time::interval(period));
    let mut k = 0u64;
    tokio_stream::StreamExt::map_while(tick, move |_| {
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        k += 1;
        Some(request(if k % 20 < 10 { 150.0 } else { 5.0 }))
    })
}

/// Least-squares slope of (x, y), y per x.
fn slope(p: &[(f64, f64)]) -> f64 {
    let n = p.len() as f64;
    if p.len() < 2 {
        return 0.0;
    }
    let (mx, my) = (p.iter().map(|q| q.0).sum::<f64>() / n, p.iter().map(|q| q.1).sum::<f64>() / n);
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    if sxx == 0.0 { 0.0 } else { p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum::<f64>() / sxx }
}

impl LoadReport {
    /// The report as a Markdown table.
    pub fn markdown(&self, spec: &LoadSpec) -> String {
        let mut s = format!(
            "Load: {} Decide callers over {} connections, {} DecideStream streams at {} Hz, {} telemetry subscribers, \
                {} dashboard pollers at {} Hz, {:.0} s (after {:.0} s idle).\n\n",
            spec.callers,
            spec.connections,
            spec.streams,
            spec.stream_hz,
            spec.subscribers,
            spec.pollers,
            spec.poll_hz,
            spec.seconds,
            spec.baseline_seconds
        );
        s += "| | idle | loaded |\n|---|---|---|\n";
        let (i, l) = (&self.idle, &self.loaded);
        let per_min = |v: f64, p: &LoopPhase| if p.seconds > 0.0 { 60.0 * v / p.seconds } else { 0.0 };
        s += &format!("| camera frames | {} | {} |\n", i.frames, l.frames);
        s += &format!(
            "| deadline misses (per min) | {} ({:.1}) | {} ({:.1}) |\n",
            i.deadline_misses,
            per_min(i.deadline_misses, i),
            l.deadline_misses,
            per_min(l.deadline_misses, l)
        );
        s += &format!("| skipped ticks | {} | {} |\n", i.skipped_ticks, l.skipped_ticks);
        s += &format!("| loop waits (total ms) | {} ({:.2}) | {} ({:.2}) |\n", i.waits, i.wait_ms, l.waits, l.wait_ms);
        s += &format!(
            "| step p99 wall / CPU, ms | {:.2} / {:.2} | {:.2} / {:.2} |\n",
            i.step_p99_ms, i.step_cpu_p99_ms, l.step_p99_ms, l.step_cpu_p99_ms
        );
        s += &format!(
            "| telemetry events dropped for slow subscribers | {} | {} |\n\n",
            i.telemetry_dropped, l.telemetry_dropped
        );
        let d = &self.decide;
        s += &format!(
            "Decide: {} calls ({:.0}/s), {} errors, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms. DecideStream: {} \
                replies, {} errors. Telemetry: {} events, {} errors. Dashboard polls (7 requests each: 3 live cards, \
                the camera frame, table, QV, metrics): {}, {} errors, p50 {:.2} ms, p99 {:.2} ms.\n",
            d.count,
            d.count as f64 / l.seconds.max(1e-9),
            d.errors,
            d.p50_ms,
            d.p99_ms,
            d.max_ms,
            self.stream_replies,
            self.stream_errors,
            self.telemetry_events,
            self.telemetry_errors,
            self.polls.count,
            self.polls.errors,
            self.polls.p50_ms,
            self.polls.p99_ms
        );
        if spec.pid.is_some() {
            s += &format!(
                "Memory: RSS {:.1} MB → {:.1} MB, slope {:+.2} MB/min. Descriptors: {} before, {} at most, {} after.\n",
                self.rss_mb_start, self.rss_mb_end, self.rss_mb_per_min, self.fds_start, self.fds_max, self.fds_end
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_is_loaded() {
        let a: SocketAddr = "10.0.0.1:50051".parse().unwrap();
        assert!(matches!(loopback("gRPC", a), Err(LoadError::NotLoopback { .. })));
        assert!(loopback("gRPC", "127.0.0.1:1".parse().unwrap()).is_ok());
        assert!(loopback("gRPC", "[::1]:1".parse().unwrap()).is_ok());
    }

    #[test]
    fn a_histograms_buckets_are_read_and_bound_its_quantiles() {
        let text = "# TYPE atid_rpc_seconds histogram\n\
            atid_rpc_seconds_bucket{method=\"/a\",le=\"0.001\"} 98\n\
            atid_rpc_seconds_bucket{method=\"/a\",le=\"0.0025\"} 99\n\
            atid_rpc_seconds_bucket{method=\"/a\",le=\"+Inf\"} 100\n\
            atid_rpc_seconds_bucket{method=\"/b\",le=\"0.001\"} 7\n\
            atid_rpc_seconds_count{method=\"/a\"} 100\n";
        let b = buckets(text, "atid_rpc_seconds", "method=\"/a\"");
        assert_eq!(b, [(0.001, 98.0), (0.0025, 99.0), (f64::INFINITY, 100.0)]);
        assert_eq!(bucket_quantile(&b, 0.5), Some(0.001));
        assert_eq!(bucket_quantile(&b, 0.99), Some(0.0025));
        assert_eq!(bucket_quantile(&b, 0.999), Some(f64::INFINITY));
        assert_eq!(bucket_quantile(&[], 0.99), None);
    }

    #[test]
    fn the_slope_of_a_line_is_its_gradient() {
        assert_eq!(slope(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]), 2.0);
        assert_eq!(slope(&[(0.0, 1.0)]), 0.0);
    }
}
