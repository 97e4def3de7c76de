//! Control-plane benchmarks against the real `atid` binary (release), over loopback:
//!
//! 1. Decision RPC latency at a fixed offered rate (open loop: latency is measured from each
//!    request's scheduled send time, so queueing counts), and closed-loop throughput.
//! 2. The loop's slowdown with Rerun logging on vs off (simulated time, wall time per run).
//! 3. `atid serve`'s resident memory with the L3 model loaded.
//! 4. The camera loop's step p99 without L4 and with an OIP v2 L4 that answers after 5 s, in
//!    alternating rounds (`--l4-seconds` each, `--l4-rounds`; median and lowest p99 per config).
//!
//! `cargo bench -p atid --bench control_plane [-- --rate 5000 --seconds 5 --l4-seconds 30
//! --l4-rounds 3 --loop-seconds 60]` (0 skips a part). Prints a table.

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ati_proto::v1 as pb;
use ati_proto::v1::decision_client::DecisionClient;

fn atid() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_atid"));
    c.env("RUST_LOG", "warn").env_remove("ATI_CONFIG").env_remove("ATI_DB");
    c
}

/// Spawns `c` (an `atid … serve`), waits for its `atid listening` line and returns the child and
/// the address announced for `key` (`grpc=` or `http=`).
fn spawn_serve(mut c: Command, key: &str) -> (Child, String) {
    let mut child = c.stdout(Stdio::piped()).spawn().expect("spawn atid");
    let mut lines = std::io::BufReader::new(child.stdout.take().expect("stdout")).lines();
    let line = lines.find_map(|l| l.ok().filter(|l| l.starts_with("atid listening"))).expect("atid did not start");
    std::thread::spawn(move || for _ in lines {});
    let addr = line.split_whitespace().find_map(|w| w.strip_prefix(key)).expect("listen address").to_string();
    (child, addr)
}

/// Starts `atid serve` with gRPC on a free port; returns the child and the address.
fn start(dir: &std::path::Path) -> (Child, String) {
    let mut c = atid();
    c.current_dir(dir).args(["serve", "--grpc", "127.0.0.1:0", "--http", ""]).env("ATI_TOKEN", "bench");
    spawn_serve(c, "grpc=")
}

fn stop(mut child: Child) {
    let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let _ = child.wait();
}

fn rss_kib(pid: u32) -> (u64, u64) {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let field = |k: &str| {
        s.lines().find_map(|l| l.strip_prefix(k)).and_then(|v| v.split_whitespace().next()?.parse().ok()).unwrap_or(0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn request() -> pb::DecideRequest {
    pb::DecideRequest {
        modality: "camera".into(),
        readings: [("lux".to_string(), 12.0), ("acc".to_string(), 1.4), ("gyro".to_string(), 0.4)]
            .into_iter()
            .collect(),
        ..Default::default()
    }
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

async fn open_loop(addr: &str, rate: f64, seconds: f64) -> (Vec<Duration>, u64, Duration) {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("uri")
        .tcp_nodelay(true)
        .connect()
        .await
        .expect("connect");
    let client = DecisionClient::new(ch);
    let n = (rate * seconds) as u64;
    let start = tokio::time::Instant::now() + Duration::from_millis(50);
    let mut tasks = Vec::with_capacity(n as usize);
    for i in 0..n {
        let at = start + Duration::from_secs_f64(i as f64 / rate);
        tokio::time::sleep_until(at).await;
        let mut c = client.clone();
        tasks.push(tokio::spawn(async move {
            // From the actual send: tokio's timer wakes up to 1 ms late, which is the client's delay.
            let sent = tokio::time::Instant::now();
            let r = c.decide(request()).await;
            (r.is_ok(), sent.elapsed())
        }));
    }
    let mut lat = Vec::with_capacity(tasks.len());
    let mut errors = 0;
    for t in tasks {
        match t.await {
            Ok((true, d)) => lat.push(d),
            _ => errors += 1,
        }
    }
    let wall = start.elapsed();
    lat.sort();
    (lat, errors, wall)
}

/// One request at a time: the round trip with no queueing.
async fn sequential(addr: &str, n: usize) -> Vec<Duration> {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("uri")
        .tcp_nodelay(true)
        .connect()
        .await
        .expect("connect");
    let mut c = DecisionClient::new(ch);
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        if c.decide(request()).await.is_ok() {
            lat.push(t.elapsed());
        }
    }
    lat.sort();
    lat
}

async fn closed_loop(addr: &str, workers: usize, seconds: f64) -> f64 {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("uri")
        .tcp_nodelay(true)
        .connect()
        .await
        .expect("connect");
    let client = DecisionClient::new(ch);
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let mut tasks = Vec::new();
    for _ in 0..workers {
        let mut c = client.clone();
        tasks.push(tokio::spawn(async move {
            let mut n = 0u64;
            while Instant::now() < until {
                if c.decide(request()).await.is_ok() {
                    n += 1;
                }
            }
            n
        }));
    }
    let mut total = 0;
    for t in tasks {
        total += t.await.unwrap_or(0);
    }
    total as f64 / seconds
}

fn loop_wall(dir: &std::path::Path, rerun: bool, sim_seconds: u32) -> Duration {
    let mut c = atid();
    c.current_dir(dir).args([
        "serve",
        "--sim-time",
        "--duration",
        &sim_seconds.to_string(),
        "--grpc",
        "",
        "--http",
        "",
    ]);
    if rerun {
        c.arg("--save").arg(dir.join("bench.rrd"));
    }
    let t = Instant::now();
    let o = c.output().expect("run atid");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    t.elapsed()
}

/// How steady this machine's CPU is: a fixed ~2 ms compute chunk, timed back to back for `secs`
/// on an otherwise idle process. Returns (median, p99, max, fraction of chunks over 3× the median).
/// On a shared VM the host's scheduling shows up here, independent of anything ATI does.
fn host_jitter(secs: f64) -> (Duration, Duration, Duration, f64) {
    let chunk = || {
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(i));
        }
        x
    };
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut t = Vec::new();
    while Instant::now() < end {
        let s = Instant::now();
        std::hint::black_box(chunk());
        t.push(s.elapsed());
    }
    t.sort();
    let med = percentile(&t, 0.5);
    let over = t.iter().filter(|d| **d > med * 3).count() as f64 / t.len().max(1) as f64;
    (med, percentile(&t, 0.99), t.last().copied().unwrap_or_default(), over)
}

/// A null OIP model behind a 5 s latency profile: an L4 that answers after 5 s.
struct NullModel;

impl ati_l4::server::Model for NullModel {
    fn name(&self) -> &str {
        "imagenet-l4"
    }
    fn metadata(&self) -> ati_proto::inference::ModelMetadataResponse {
        Default::default()
    }
    fn infer(
        &self,
        _: &ati_proto::inference::ModelInferRequest,
    ) -> Result<ati_proto::inference::ModelInferResponse, tonic::Status> {
        use ati_proto::inference::model_infer_response::InferOutputTensor;
        Ok(ati_proto::inference::ModelInferResponse {
            outputs: vec![
                InferOutputTensor {
                    name: "label".into(),
                    datatype: "BYTES".into(),
                    shape: vec![1],
                    ..Default::default()
                },
                InferOutputTensor {
                    name: "confidence".into(),
                    datatype: "FP32".into(),
                    shape: vec![1],
                    ..Default::default()
                },
            ],
            raw_output_contents: vec![ati_l4::tensor::encode_bytes(&[b"orange"]), ati_l4::tensor::f32_raw(&[0.9])],
            ..Default::default()
        })
    }
}

/// The camera loop's figures from one `atid serve` run.
struct LoopRun {
    p50: f64,
    p99: f64,
    cpu_p99: f64,
    frames: f64,
    misses: f64,
    waits: f64,
    outcomes: String,
}

/// Runs `atid serve` for `secs` of wall time with `[escalation] l4 = l4`; returns the camera's
/// step p50/p99 (wall), thread-CPU p99 (s), frames, deadline misses and loop waits from /metrics,
/// and the L4 outcome counters.
fn loop_with_l4(dir: &std::path::Path, l4: &str, secs: u64) -> LoopRun {
    let cfg = String::from_utf8(atid().arg("config").output().expect("atid config").stdout).expect("utf8");
    let cfg = cfg
        .replace("l4 = \"local\"", &format!("l4 = \"{l4}\""))
        .replace("ttl_ms = 3000.0", "ttl_ms = 10000.0")
        .replace("deadline_ms = 3000.0", "deadline_ms = 10000.0");
    let path = dir.join(format!("l4-{}.toml", l4.len()));
    std::fs::write(&path, cfg).expect("write config");
    let mut c = atid();
    c.current_dir(dir).arg("--config").arg(&path).args(["serve", "--grpc", "", "--http", "127.0.0.1:0"]);
    let (child, http) = spawn_serve(c, "http=");
    std::thread::sleep(Duration::from_secs(secs));
    let metrics = Command::new("curl")
        .args(["-s", &format!("http://{http}/metrics")])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    stop(child);
    let q = |quantile: &str| {
        metrics
            .lines()
            .find(|l| l.starts_with(&format!("atid_frame_step_seconds{{modality=\"camera\",quantile=\"{quantile}\"}}")))
            .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
            .unwrap_or(f64::NAN)
    };
    let cpu99 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("atid_frame_step_cpu_seconds{modality=\"camera\",quantile=\"0.99\"} "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(f64::NAN);
    let sum = |prefix: &str| -> f64 {
        metrics
            .lines()
            .filter(|l| l.starts_with(prefix))
            .filter_map(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
            .sum()
    };
    let l4_lines: Vec<&str> =
        metrics.lines().filter(|l| l.starts_with("atid_l4_escalations_total{modality=\"camera\"")).collect();
    LoopRun {
        p50: q("0.5"),
        p99: q("0.99"),
        cpu_p99: cpu99,
        frames: sum("atid_frames_total{modality=\"camera\"}"),
        misses: sum("atid_deadline_misses_total{modality=\"camera\"}"),
        waits: sum("atid_loop_waits_total{modality=\"camera\""),
        outcomes: l4_lines.join("; "),
    }
}

fn main() {
    let rate = arg("--rate", 5000.0);
    let seconds = arg("--seconds", 5.0);
    let dir = tempfile::tempdir().expect("tempdir");
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().expect("runtime");

    let (child, addr) = start(dir.path());
    let pid = child.id();
    std::thread::sleep(Duration::from_secs(2));
    let (rss_idle, _) = rss_kib(pid);
    // Warm-up, then the measured open-loop run.
    rt.block_on(open_loop(&addr, 1000.0, 1.0));
    let (low, _, _) = rt.block_on(open_loop(&addr, 500.0, 2.0));
    let (lat, errors, wall) = rt.block_on(open_loop(&addr, rate, seconds));
    let achieved = lat.len() as f64 / wall.as_secs_f64();
    let tput = rt.block_on(closed_loop(&addr, 32, 3.0));
    let seq = rt.block_on(sequential(&addr, 5000));
    let (rss, hwm) = rss_kib(pid);
    stop(child);

    println!("Decision RPC over loopback (atid serve running the simulated camera loop with L3):");
    println!(
        "  offered {rate:.0}/s for {seconds} s: achieved {achieved:.0}/s, errors {errors}, p50 {:?}, p90 {:?}, p99 \
            {:?}, max {:?}",
        percentile(&lat, 0.5),
        percentile(&lat, 0.9),
        percentile(&lat, 0.99),
        lat.last().copied().unwrap_or_default()
    );
    println!("  offered 500/s for 2 s: p50 {:?}, p99 {:?}", percentile(&low, 0.5), percentile(&low, 0.99));
    println!("  closed loop, 32 in flight: {tput:.0} decisions/s");
    println!("  sequential, 1 in flight: p50 {:?}, p99 {:?}", percentile(&seq, 0.5), percentile(&seq, 0.99));
    println!(
        "atid serve memory: RSS {:.1} MB idle (model loaded), {:.1} MB after the load, peak {:.1} MB",
        rss_idle as f64 / 1024.0,
        rss as f64 / 1024.0,
        hwm as f64 / 1024.0
    );

    let l4_secs = arg("--l4-seconds", 30.0) as u64;
    if l4_secs > 0 {
        let (med, p99, max, over) = host_jitter(10.0);
        println!(
            "Host jitter (a fixed compute chunk, 10 s, nothing else running): median {med:?}, p99 {p99:?} ({:.2}× the \
                median), max {max:?}; {:.2} % of chunks over 3× the median",
            p99.as_secs_f64() / med.as_secs_f64().max(1e-12),
            100.0 * over
        );
        // An OIP v2 server that answers after 5 s, in this process.
        let profile = ati_l4::server::Profile { latency: Duration::from_secs(5), ..Default::default() };
        let svc = ati_l4::server::Service::new(vec![std::sync::Arc::new(NullModel)], profile, 1);
        let l4_addr = rt.block_on(ati_l4::server::serve_on_loopback(svc)).expect("serve L4");
        // Off and on alternate, so a drift in the machine's speed hits both alike.
        let rounds = arg("--l4-rounds", 3.0).max(1.0) as usize;
        let (mut off, mut on, mut outcomes) = (Vec::new(), Vec::new(), String::new());
        for r in 0..rounds {
            let a = loop_with_l4(dir.path(), "", l4_secs);
            let b = loop_with_l4(dir.path(), &format!("grpc://{l4_addr}"), l4_secs);
            for (what, x) in [("no L4", &a), ("L4 after 5 s", &b)] {
                println!(
                    "  round {} {what}: step p50 {:.2} ms, p99 {:.2} ms wall / {:.2} ms thread CPU; {} frames, {} \
                        deadline misses, {} loop waits",
                    r + 1,
                    x.p50 * 1e3,
                    x.p99 * 1e3,
                    x.cpu_p99 * 1e3,
                    x.frames,
                    x.misses,
                    x.waits
                );
            }
            off.push(a.p99);
            on.push(b.p99);
            outcomes = b.outcomes;
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let (off_min, on_min) = (min(&off), min(&on));
        let (off99, on99) = (median(&mut off), median(&mut on));
        println!(
            "Loop step (camera, wall clock, {rounds} rounds of {l4_secs} s each, median p99): no L4 {:.2} ms; L4 \
                answering after 5 s {:.2} ms: p99 change {:+.1} %",
            off99 * 1e3,
            on99 * 1e3,
            100.0 * (on99 / off99 - 1.0)
        );
        // The least-disturbed round of each: host noise only ever adds latency.
        println!(
            "  lowest p99 of the rounds: no L4 {:.2} ms; L4 {:.2} ms: change {:+.1} %",
            off_min * 1e3,
            on_min * 1e3,
            100.0 * (on_min / off_min - 1.0)
        );
        println!("  L4 outcomes: {outcomes}");
    }
    let sim_s = arg("--loop-seconds", 60.0) as u32;
    if sim_s == 0 {
        return;
    }
    let mut off = Vec::new();
    let mut on = Vec::new();
    for _ in 0..3 {
        off.push(loop_wall(dir.path(), false, sim_s));
        on.push(loop_wall(dir.path(), true, sim_s));
    }
    off.sort();
    on.sort();
    let (m_off, m_on) = (off[1].as_secs_f64(), on[1].as_secs_f64());
    println!(
        "Loop, {sim_s} s simulated ({} frames), median of 3: Rerun off {m_off:.2} s, on {m_on:.2} s: slowdown {:+.1} %",
        sim_s * 30,
        100.0 * (m_on / m_off - 1.0)
    );
}
