//! The chaos run: `atid serve` with the camera on the emulated phone over Debian's real adb server,
//! the cochlea capturing through cpal from a file-backed ALSA microphone fed in real time, the
//! IMU on the phone's sensors, and `ati-l4` as L4 — while faults are injected one at a time at seeded random moments:
//! the adb server killed and restarted, the device disconnected, the phone unplugged, the agent
//! killed, stalled, cutting a frame off, announcing an oversized one, the microphone falling
//! silent, the store locked by another writer past its busy timeout, L4 stopped (slow) and
//! killed (down), SIGHUP, and a burst of hostile clients.
//!
//! Checked throughout: the loops never stop (modalities a fault does not touch keep enforcing
//! frames through it); health names the faulted part within a stated time and every fault is
//! recovered from (`/readyz` ready again) within a stated time of its end; no setting outside
//! the phone's reported ranges (which lie inside S_safe) reaches it; every acknowledged table edit
//! is in the store after the run; every decision is logged or counted as dropped; descriptors and
//! RSS stay bounded.
//!
//! `ATI_CHAOS_SECONDS` unset: one round, each fault kind once, in seeded order (`./dev test`).
//! Set: rounds until that many seconds have passed (`./dev chaos`, 600 s by default).
//! `ATI_CHAOS_SEED` picks the schedule; `ATI_CHAOS_REPORT=FILE` (relative to the repository) writes the
//! figures into FILE's chaos section (`./dev chaos` writes docs/hardening.md).

// Helpers outside #[test] functions: a failed step is a failed test.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ati_e2e::phone::{AdbServer, Killed, adb, build_agent, camera_config, free_port, phone_with};
use ati_e2e::{metric, python, repo, request, text, workspace_bin};
use ati_runtime::histogram::quantile;

const TOKEN: &str = "chaos-write-token";

/// Stated before the run: how soon health must name the faulted part after the fault begins, and
/// how soon the daemon must be ready again after the fault ends.
/// - link down (adb server gone, phone unplugged): the link sees the closed socket at once, the
///   watcher judges every 200 ms, this test polls every 50 ms;
const DETECT_LINK: Duration = Duration::from_secs(2);
/// - stalled agent, silent microphone: readings are stale after 1 s (`health::STALE_MIN`);
const DETECT_STALE: Duration = Duration::from_secs(3);
/// - a locked store: a batch fails after SQLite's 5 s busy timeout, retried every 100 ms;
const DETECT_STORE: Duration = Duration::from_secs(8);
/// - recovery: the link's backoff tops out at 4 s, then `adb connect`, up to 3 s for a device
///   still `offline` (`pick_device`), a push and the agent's start (≤ 5 s in `open_agent`): 12 s,
///   and some room for a loaded machine.
const RECOVER: Duration = Duration::from_secs(20);

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    AdbRestart,
    DeviceReconnect,
    PhoneUnplug,
    AgentKill,
    AgentStall,
    TruncatedFrame,
    OversizedFrame,
    MicSilent,
    StoreLocked,
    L4Slow,
    L4Down,
    Sighup,
    HostileBurst,
}

const KINDS: [Kind; 13] = [
    Kind::AdbRestart,
    Kind::DeviceReconnect,
    Kind::PhoneUnplug,
    Kind::AgentKill,
    Kind::AgentStall,
    Kind::TruncatedFrame,
    Kind::OversizedFrame,
    Kind::MicSilent,
    Kind::StoreLocked,
    Kind::L4Slow,
    Kind::L4Down,
    Kind::Sighup,
    Kind::HostileBurst,
];

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::AdbRestart => "adb server killed, restarted",
            Kind::DeviceReconnect => "device disconnected (`adb disconnect`)",
            Kind::PhoneUnplug => "phone unplugged, plugged back",
            Kind::AgentKill => "agent killed",
            Kind::AgentStall => "agent stalled (socket open, silent)",
            Kind::TruncatedFrame => "frame cut off halfway",
            Kind::OversizedFrame => "oversized frame (64 MiB announced)",
            Kind::MicSilent => "microphone silent (device stops delivering)",
            Kind::StoreLocked => "store locked by another writer (> 5 s busy timeout)",
            Kind::L4Slow => "L4 stopped (SIGSTOP: slow)",
            Kind::L4Down => "L4 killed, restarted",
            Kind::Sighup => "SIGHUP",
            Kind::HostileBurst => "hostile clients (garbage, idle, malformed)",
        }
    }

    /// The `/readyz` reason prefix this fault must raise, and how soon.
    fn expect(self) -> Option<(&'static str, Duration)> {
        match self {
            Kind::AdbRestart | Kind::PhoneUnplug => Some(("camera: ", DETECT_LINK)),
            Kind::AgentStall => Some(("camera: ", DETECT_STALE)),
            Kind::MicSilent => Some(("cochlea: ", DETECT_STALE)),
            Kind::StoreLocked => Some(("store: ", DETECT_STORE)),
            _ => None,
        }
    }

    /// Whether the fault ends the phone link's session (it must come back as a new one). A stall
    /// does only when it outlasts the link's limit (`link::stalled_after`, 2 s here); a shorter
    /// one resumes the same session.
    fn drops_the_link(self) -> bool {
        self.touches("camera") && self != Kind::AgentStall
    }

    /// The modalities whose frames the fault may stop. The IMU's samples come from the phone's
    /// sensors (the camera backend publishes them), so a phone fault stops both.
    fn touches(self, modality: &str) -> bool {
        match self {
            Kind::AdbRestart
            | Kind::DeviceReconnect
            | Kind::PhoneUnplug
            | Kind::AgentKill
            | Kind::AgentStall
            | Kind::TruncatedFrame
            | Kind::OversizedFrame => modality == "camera" || modality == "imu",
            Kind::MicSilent => modality == "cochlea",
            _ => false,
        }
    }
}

/// A small seeded generator: the same seed, the same schedule.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self, n: u64) -> u64 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 33) % n.max(1)
    }
    fn secs(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next(1_000_000) as f64 / 1e6
    }
}

/// What `/readyz` said, and since when.
#[derive(Default)]
struct Readiness {
    /// (seconds since the run's start, body) at every change.
    changes: Vec<(f64, String)>,
}

impl Readiness {
    fn now(&self) -> &str {
        self.changes.last().map_or("", |(_, b)| b.as_str())
    }
    /// The first time at or after `from` when the body satisfied `f`.
    fn first(&self, from: f64, f: impl Fn(&str) -> bool) -> Option<f64> {
        // The state at `from` is the last change at or before it.
        let at = self.changes.iter().rposition(|(t, _)| *t <= from);
        if at.is_some_and(|i| f(&self.changes[i].1)) {
            return Some(from);
        }
        self.changes[at.map_or(0, |i| i + 1)..].iter().find(|(_, b)| f(b)).map(|(t, _)| *t)
    }
}

const READY: &str = "ready\n";

/// A snapshot of the figures the invariants read from `/metrics`.
#[derive(Debug, Clone, Default)]
struct Sample {
    frames: BTreeMap<String, f64>,
    fds: f64,
    rss: f64,
    dropped: f64,
    /// Bridge sessions the phone link opened (each reconnect is one more).
    sessions: f64,
}

fn sample(http: &str) -> Sample {
    let (status, m) = request(http, "GET", "/metrics", "", "").expect("/metrics answers");
    assert_eq!(status, 200, "{m}");
    let mut s = Sample::default();
    for name in ["camera", "imu", "cochlea"] {
        s.frames.insert(name.into(), metric(&m, &format!("atid_frames_total{{modality=\"{name}\"}}")).unwrap_or(0.0));
    }
    s.fds = metric(&m, "process_open_fds").unwrap_or(0.0);
    s.rss = metric(&m, "process_resident_memory_bytes").unwrap_or(0.0);
    s.dropped = metric(&m, "atid_decisions_dropped_total").unwrap_or(0.0);
    s.sessions = metric(&m, "atid_backend_phone_sessions_total{modality=\"camera\"}").unwrap_or(0.0);
    s
}

/// The file-backed microphone: a FIFO the ALSA `file` plugin reads as its capture input, fed
/// 16 kHz mono noise (about -60 dBFS) in real time while `on`; while off, the writer holds the
/// FIFO open and sends nothing, so capture blocks as a device that stopped delivering does.
fn microphone(fifo: &Path, on: Arc<AtomicBool>, stop: Arc<AtomicBool>) {
    let fifo = fifo.to_path_buf();
    std::thread::spawn(move || {
        let mut rng = Lcg(7);
        let chunk_s = 0.02;
        let n = (16_000.0 * chunk_s) as usize;
        while !stop.load(Ordering::Relaxed) {
            // Blocks until the capture opens the FIFO; reopened whenever the reader closed it
            // (cpal probes a device by opening and closing it).
            let Ok(mut f) = std::fs::OpenOptions::new().write(true).open(&fifo) else { return };
            let start = Instant::now();
            let mut sent = 0u64;
            loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                if on.load(Ordering::Relaxed) {
                    let mut b = Vec::with_capacity(2 * n);
                    for _ in 0..n {
                        b.extend_from_slice(&((rng.next(61) as i16) - 30).to_le_bytes());
                    }
                    if f.write_all(&b).is_err() {
                        break;
                    }
                }
                sent += 1;
                let due = start + Duration::from_secs_f64(chunk_s * sent as f64);
                if let Some(w) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(w);
                }
            }
        }
    });
}

/// `ati-l4` on `port`, quiet; killed on drop.
fn start_l4(port: u16) -> Killed {
    let mut c = Command::new(workspace_bin("ati-l4"))
        .args(["--grpc", &format!("127.0.0.1:{port}")])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(c.stdout.take().unwrap()).lines();
    lines.find_map(|l| l.ok().filter(|l| l.starts_with("ati-l4 listening"))).expect("ati-l4 did not start");
    std::thread::spawn(move || for _ in lines {});
    Killed(c)
}

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill").args([sig, &pid.to_string()]).status().unwrap().success();
    assert!(ok, "kill {sig} {pid}");
}

/// One line to the emulated phone's fault port; its reply.
fn fault(port: u16, cmd: &str) -> String {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    writeln!(s, "{cmd}").unwrap();
    let mut line = String::new();
    std::io::BufReader::new(s).read_line(&mut line).unwrap();
    assert!(line.starts_with("ok "), "fault `{cmd}`: {line}");
    line
}

fn config(dir: &Path, adb_port: u16, phone_port: u16, jar: &Path, l4_port: u16) -> PathBuf {
    let rest = format!(
        r#"
[[modality]]
name = "imu"
device = "embedded:imu"
seed = 2
mode = "infer"
source = {{ kind = "sim_imu", of = "camera" }}

[[modality]]
name = "cochlea"
device = "embedded:mic"
seed = 3
mode = "learn"
source.kind = "cpal"
source.device = "file-backed test microphone"
source.model = {{ dir = "{kws}", stem = "tflite_micro_speech" }}

[escalation]
l4 = "grpc://127.0.0.1:{l4_port}"
"#,
        kws = repo().join("models/kws").display(),
    );
    let p = dir.join("chaos.toml");
    std::fs::write(&p, camera_config(dir, adb_port, phone_port, jar) + &rest).unwrap();
    p
}

/// A burst of hostile clients on both listeners: garbage, idle connections, malformed requests.
fn hostile_burst(http: &str, grpc: &str, rng: &mut Lcg) {
    let mut held = Vec::new();
    for addr in [http, grpc] {
        for _ in 0..20 {
            if let Ok(mut s) = std::net::TcpStream::connect(addr) {
                let n = 1 + rng.next(4096) as usize;
                let junk: Vec<u8> = (0..n).map(|_| rng.next(256) as u8).collect();
                let _ = s.write_all(&junk);
            }
        }
        for _ in 0..10 {
            if let Ok(s) = std::net::TcpStream::connect(addr) {
                held.push(s);
            }
        }
    }
    let big = "x".repeat(64 * 1024);
    for (method, path, body) in [
        ("PUT", "/api/v1/modalities/imu/table/cells/0", "{\"arm\": "),
        ("PUT", "/api/v1/modalities/imu/table/cells/0", "{\"arm\": 1e400}"),
        ("PUT", "/api/v1/modalities/imu/table/cells/-1", "{\"arm\": 0}"),
        ("POST", "/api/v1/modalities/imu/mode", "{\"mode\": \"\\u0000\"}"),
        ("GET", "/api/v1/modalities/%ff%fe/table", ""),
        ("PUT", "/api/v1/modalities/imu/table/cells/0", big.as_str()),
    ] {
        let _ = request(http, method, path, body, TOKEN);
    }
    std::thread::sleep(Duration::from_secs(2));
    drop(held);
}

#[derive(Debug)]
struct Outcome {
    kind: Kind,
    /// From the fault's start to health naming it.
    detected: Option<f64>,
    /// From the fault's end to `/readyz` ready.
    recovered: f64,
}

/// Per context: the last arm acknowledged, and arms sent after it whose answer never came
/// (either may be what the store holds).
#[derive(Default, Clone)]
struct Cell {
    acked: Option<u64>,
    unanswered: Vec<u64>,
}

#[derive(Default)]
struct Edits {
    cells: Vec<Cell>,
    acked: u64,
    refused: BTreeMap<u16, u64>,
    unanswered: u64,
}

#[test]
fn the_daemon_keeps_its_invariants_through_a_run_of_device_store_and_network_faults() {
    let seconds: Option<f64> =
        std::env::var("ATI_CHAOS_SECONDS").ok().map(|s| s.parse().expect("ATI_CHAOS_SECONDS: seconds"));
    let seed: u64 =
        std::env::var("ATI_CHAOS_SEED").ok().map_or(20_261_223, |s| s.parse().expect("ATI_CHAOS_SEED: an integer"));
    let mut rng = Lcg(seed);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();

    let server = AdbServer::start();
    let (phone_port, faults_port, l4_port) = (free_port(), free_port(), free_port());
    let sandbox = d.join("data-local-tmp");
    let phone_log = d.join("phone.log");
    let faults = format!("127.0.0.1:{faults_port}");
    let start_phone = || phone_with(phone_port, &sandbox, &phone_log, &["--faults", &faults]);
    let mut sim = start_phone();
    let jar = build_agent(&d.join("agent"));
    let mut l4 = start_l4(l4_port);

    // The microphone: an ALSA `file` PCM whose input is a FIFO this test feeds.
    let fifo = d.join("mic.raw");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let rc = format!(
        "pcm.filecap {{ type file slave.pcm \"null\" file \"/dev/null\" infile \"{}\" format \"raw\" }}\n\
         pcm.testmic {{ type plug slave {{ pcm \"filecap\" format S16_LE rate 16000 channels 1 }} hint {{ show on \
             description \"file-backed test microphone\" }} }}\n\
         pcm.!default {{ type hw card 99 }}\n",
        fifo.display()
    );
    std::fs::write(d.join(".asoundrc"), rc).unwrap();
    let (mic_on, stop) = (Arc::new(AtomicBool::new(true)), Arc::new(AtomicBool::new(false)));
    microphone(&fifo, mic_on.clone(), stop.clone());

    let cfg = config(d, server.0, phone_port, &jar, l4_port);
    let log = d.join("atid.log");
    // Killed on drop: a failed assertion leaves no daemon behind.
    let mut atid = Command::new(ati_e2e::atid_bin())
        .current_dir(d)
        .env_remove("ATI_CONFIG")
        .env_remove("ATI_DB")
        .env("HOME", d)
        .env("RUST_LOG", "info")
        .env("ATI_TOKEN", TOKEN)
        .arg("--config")
        .arg(&cfg)
        .args(["serve", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .map(Killed)
        .unwrap();
    let pid = atid.0.id();
    let mut lines = std::io::BufReader::new(atid.0.stdout.take().unwrap()).lines();
    let listening = lines.find_map(|l| l.ok().filter(|l| l.starts_with("atid listening"))).expect("atid listens");
    let field = |k: &str| listening.split_whitespace().find_map(|w| w.strip_prefix(k)).unwrap().to_string();
    let (http, grpc) = (field("http="), field("grpc="));
    let stdout = Arc::new(Mutex::new(Vec::<String>::new()));
    let out2 = stdout.clone();
    std::thread::spawn(move || lines.map_while(Result::ok).for_each(|l| out2.lock().unwrap().push(l)));

    let t0 = Instant::now();
    let now = move || t0.elapsed().as_secs_f64();

    // Health, polled every 50 ms.
    let ready = Arc::new(Mutex::new(Readiness::default()));
    {
        let (ready, http, stop) = (ready.clone(), http.clone(), stop.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let body =
                    request(&http, "GET", "/readyz", "", "").map_or_else(|| "(no answer)".to_string(), |(_, b)| b);
                let mut r = ready.lock().unwrap();
                if r.now() != body {
                    r.changes.push((now(), body));
                }
                drop(r);
                std::thread::sleep(Duration::from_millis(50));
            }
        });
    }
    // Everything up before the first fault: the phone's agent pushed and streaming, the
    // microphone delivering, the store writable.
    let wait_ready = |from: f64, limit: Duration| -> Option<f64> {
        let until = Instant::now() + limit;
        loop {
            if let Some(t) = ready.lock().unwrap().first(from, |b| b == READY) {
                return Some(t);
            }
            if Instant::now() > until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    assert!(
        wait_ready(0.0, Duration::from_secs(60)).is_some(),
        "never ready: {}\n{}",
        ready.lock().unwrap().now(),
        std::fs::read_to_string(&log).unwrap()
    );

    // The IMU's table (infer mode: L2 never rewrites it) edited from a client all along.
    let (status, t) = request(&http, "GET", "/api/v1/modalities/imu/table", "", TOKEN).unwrap();
    assert_eq!(status, 200, "{t}");
    let t: serde_json::Value = serde_json::from_str(&t).unwrap();
    let contexts = t["cells"].as_array().unwrap().len();
    let arms = t["arms"].as_u64().unwrap_or(0);
    assert!(contexts > 0 && arms > 1, "{t}");
    let edits = Arc::new(Mutex::new(Edits { cells: vec![Cell::default(); contexts], ..Edits::default() }));
    let editor = {
        let (edits, http, stop) = (edits.clone(), http.clone(), stop.clone());
        let mut r = Lcg(seed ^ 0xed17);
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let (c, a) = (r.next(contexts as u64) as usize, r.next(arms));
                let reply = request(
                    &http,
                    "PUT",
                    &format!("/api/v1/modalities/imu/table/cells/{c}"),
                    &format!("{{\"arm\": {a}}}"),
                    TOKEN,
                );
                let mut e = edits.lock().unwrap();
                match reply {
                    Some((200, _)) => {
                        e.cells[c] = Cell { acked: Some(a), unanswered: Vec::new() };
                        e.acked += 1;
                    }
                    // Refused with a status: not applied (the store said no, or the request timed out
                    // while the store was locked — which may still commit, so it stays possible).
                    Some((status, _)) => {
                        e.cells[c].unanswered.push(a);
                        *e.refused.entry(status).or_default() += 1;
                    }
                    None => {
                        e.cells[c].unanswered.push(a);
                        e.unanswered += 1;
                    }
                }
                drop(e);
                std::thread::sleep(Duration::from_millis(200));
            }
        })
    };

    let first = sample(&http);
    let mut peak = first.clone();
    let mut outcomes = Vec::new();
    let mut round = 0;
    'run: loop {
        // Each round: every kind once, in a seeded order.
        let mut order = KINDS.to_vec();
        for i in (1..order.len()).rev() {
            order.swap(i, rng.next(i as u64 + 1) as usize);
        }
        for kind in order {
            if seconds.is_some_and(|s| now() > s) {
                break 'run;
            }
            std::thread::sleep(Duration::from_secs_f64(rng.secs(0.5, 2.0)));
            let before = sample(&http);
            let start = now();
            match kind {
                Kind::AdbRestart => {
                    assert!(adb(server.0).arg("kill-server").output().unwrap().status.success());
                    std::thread::sleep(Duration::from_secs_f64(rng.secs(0.5, 3.0)));
                    let o = adb(server.0).arg("start-server").output().unwrap();
                    assert!(o.status.success(), "adb start-server: {:?}", text(&o));
                }
                Kind::DeviceReconnect => {
                    let o = adb(server.0).args(["disconnect", &format!("127.0.0.1:{phone_port}")]).output().unwrap();
                    assert!(o.status.success(), "adb disconnect: {:?}", text(&o));
                }
                Kind::PhoneUnplug => {
                    let _ = sim.0.kill();
                    let _ = sim.0.wait();
                    std::thread::sleep(Duration::from_secs_f64(rng.secs(0.5, 3.0)));
                    sim = start_phone();
                }
                Kind::AgentKill => {
                    fault(faults_port, "kill-agent");
                }
                Kind::AgentStall => {
                    let s = rng.secs(1.5, 4.0);
                    fault(faults_port, &format!("stall {s:.2}"));
                    std::thread::sleep(Duration::from_secs_f64(s));
                }
                Kind::TruncatedFrame => {
                    fault(faults_port, "truncate");
                }
                Kind::OversizedFrame => {
                    fault(faults_port, "oversize");
                }
                Kind::MicSilent => {
                    mic_on.store(false, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_secs_f64(rng.secs(1.5, 4.0)));
                    mic_on.store(true, Ordering::Relaxed);
                }
                Kind::StoreLocked => {
                    let s = rng.secs(6.0, 9.0);
                    let script = "import \
                        sqlite3,sys,time\nc=sqlite3.connect(sys.argv[1],timeout=30,isolation_level=None)\n\
                            c.execute('begin exclusive')\nprint('locked',flush=True)\ntime.sleep(float(sys.argv[2]))\n\
                                c.execute('commit')\n";
                    let o = Command::new(python())
                        .args(["-c", script])
                        .arg(d.join("atid.db"))
                        .arg(format!("{s:.2}"))
                        .output()
                        .unwrap();
                    assert!(o.status.success() && text(&o).0.starts_with("locked"), "{:?}", text(&o));
                }
                Kind::L4Slow => {
                    signal(l4.0.id(), "-STOP");
                    std::thread::sleep(Duration::from_secs_f64(rng.secs(1.0, 4.0)));
                    signal(l4.0.id(), "-CONT");
                }
                Kind::L4Down => {
                    drop(l4);
                    std::thread::sleep(Duration::from_secs_f64(rng.secs(1.0, 3.0)));
                    l4 = start_l4(l4_port);
                }
                Kind::Sighup => signal(pid, "-HUP"),
                Kind::HostileBurst => hostile_burst(&http, &grpc, &mut rng),
            }
            let end = now();
            let after = sample(&http);
            // The loops go on: what the fault does not touch kept enforcing frames through it.
            if end - start >= 1.0 {
                for (m, f) in &after.frames {
                    if !kind.touches(m) {
                        assert!(
                            *f > before.frames[m],
                            "{}: {m} enforced no frame in the {:.1} s of the fault",
                            kind.name(),
                            end - start
                        );
                    }
                }
            }
            let mut recovered = wait_ready(end, RECOVER).unwrap_or_else(|| {
                panic!("{}: not ready {RECOVER:?} after the fault ended: {}", kind.name(), ready.lock().unwrap().now())
            });
            // A phone fault took effect (the link lost its session) and the link came back by itself
            // with a new one: recovered once both hold (a quick reconnect may never show in /readyz).
            if kind.drops_the_link() {
                let until = Instant::now() + RECOVER;
                while sample(&http).sessions <= before.sessions {
                    assert!(
                        Instant::now() < until,
                        "{}: the phone link has no new session {RECOVER:?} after the fault",
                        kind.name()
                    );
                    std::thread::sleep(Duration::from_millis(50));
                }
                recovered = recovered.max(now());
            }
            let detected = kind.expect().map(|(prefix, limit)| {
                let t = ready.lock().unwrap().first(start, |b| b.lines().any(|l| l.starts_with(prefix)));
                let t = t.unwrap_or_else(|| panic!("{}: /readyz never named `{prefix}`", kind.name())) - start;
                assert!(t <= limit.as_secs_f64(), "{}: named after {t:.2} s (limit {limit:?})", kind.name());
                t
            });
            // After recovery, every modality enforces frames again.
            let settled = sample(&http);
            std::thread::sleep(Duration::from_millis(1500));
            let later = sample(&http);
            for (m, f) in &later.frames {
                assert!(*f > settled.frames[m], "{}: {m} enforced no frame after recovering", kind.name());
            }
            for s in [&after, &later] {
                peak.fds = peak.fds.max(s.fds);
                peak.rss = peak.rss.max(s.rss);
            }
            outcomes.push(Outcome { kind, detected, recovered: recovered - end });
            eprintln!(
                "{:>6.1} s  {:<52} detected {:<8} recovered {:.2} s",
                start,
                kind.name(),
                detected.map_or("-".into(), |t| format!("{t:.2} s")),
                recovered - end
            );
        }
        round += 1;
        if seconds.is_none() {
            break;
        }
    }
    let last = sample(&http);
    let (_, final_table) = request(&http, "GET", "/api/v1/modalities/imu/table", "", TOKEN).unwrap();
    stop.store(true, Ordering::Relaxed);
    editor.join().unwrap();
    signal(pid, "-TERM");
    assert!(atid.0.wait().unwrap().success(), "{}", std::fs::read_to_string(&log).unwrap());
    let ran = now();
    drop((l4, sim));

    let s = std::fs::read_to_string(&log).unwrap();
    assert!(!s.contains("panicked"), "{s}");
    let phone = std::fs::read_to_string(&phone_log).unwrap();
    assert!(!phone.contains("out of the reported ranges"), "atid sent a setting outside the phone's ranges: {phone}");

    // Every decision the loops made is in the store, or counted as dropped.
    let out = stdout.lock().unwrap().clone();
    let summary = out.iter().find(|l| l.starts_with("run ")).unwrap_or_else(|| panic!("no summary: {out:?}"));
    let logged: u64 = summary
        .split(" decisions logged")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .expect(summary);
    let q = "import sqlite3,sys\nc=sqlite3.connect(sys.argv[1])\nprint(c.execute('select count(*) from \
        decisions').fetchone()[0])\nfor r in c.execute(\"select context, arm from lookup_tables where \
        modality='imu'\"): print(*r)";
    let o = Command::new(python()).args(["-c", q]).arg(d.join("atid.db")).output().unwrap();
    let (qo, qe) = text(&o);
    assert!(o.status.success(), "{qe}");
    let mut rows = qo.lines();
    let stored: u64 = rows.next().unwrap().parse().unwrap();
    assert_eq!(stored, logged, "the store holds every decision the summary counts: {summary}");

    // Every acknowledged edit is in the store.
    let held: BTreeMap<usize, u64> =
        rows.map(|l| l.split_once(' ').map(|(c, a)| (c.parse().unwrap(), a.parse().unwrap())).unwrap()).collect();
    let e = edits.lock().unwrap();
    let mut lost = 0;
    for (c, cell) in e.cells.iter().enumerate() {
        let got = held.get(&c).copied();
        let fine = match cell.acked {
            Some(a) => got == Some(a) || got.is_some_and(|g| cell.unanswered.contains(&g)),
            None => got.is_none() || got.is_some_and(|g| cell.unanswered.contains(&g)),
        };
        if !fine {
            lost += 1;
            eprintln!(
                "context {c}: the store holds {got:?}, acknowledged {:?} (unanswered after it: {:?})",
                cell.acked, cell.unanswered
            );
        }
    }
    assert_eq!(lost, 0, "acknowledged edits lost; the served table at the end: {final_table}");
    assert!(e.acked > 20, "enough acknowledged edits to mean something: {}", e.acked);

    // Descriptors and memory bounded: the peak over the run against the start.
    assert!(peak.fds <= first.fds + 64.0, "descriptors grew from {} to {}", first.fds, peak.fds);
    assert!(peak.rss <= 2.0 * first.rss, "RSS grew from {:.0} MB to {:.0} MB", first.rss / 1e6, peak.rss / 1e6);

    let report = report(seconds, seed, ran, round, &outcomes, &e, logged, last.dropped, &first, &peak, &last, summary);
    eprintln!("{report}");
    if let Ok(path) = std::env::var("ATI_CHAOS_REPORT") {
        // Relative to the repository (the test runs in tests/).
        write_section(&repo().join(path), &report);
    }
}

#[allow(clippy::too_many_arguments)]
fn report(
    seconds: Option<f64>,
    seed: u64,
    ran: f64,
    rounds: usize,
    outcomes: &[Outcome],
    e: &Edits,
    logged: u64,
    dropped: f64,
    first: &Sample,
    peak: &Sample,
    last: &Sample,
    summary: &str,
) -> String {
    let sh = |c: &str, a: &[&str]| {
        Command::new(c).args(a).output().map(|o| text(&o).0.trim().to_string()).unwrap_or_default()
    };
    let commit = sh("git", &["-C", &repo().display().to_string(), "rev-parse", "--short", "HEAD"]);
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find_map(|l| l.strip_prefix("model name").map(|r| r.trim_start_matches([' ', '\t', ':']).to_string()))
        })
        .unwrap_or_default();
    let mut r = String::new();
    r += "## Chaos run (`tests/e2e/chaos.rs`)\n\n";
    let command = match seconds {
        Some(s) => format!("./dev chaos {s}"),
        None => "cargo nextest run -p ati-e2e --test chaos (one round, as in ./dev test)".into(),
    };
    r += &format!(
        "`{command}` · commit {commit} · {} · {} × {cpu} · seed {seed} · {ran:.0} s, {rounds} round(s) of every fault \
            kind in a seeded order, one fault at a time.\n\n",
        sh("date", &["-u", "+%Y-%m-%d %H:%M UTC"]),
        sh("nproc", &[])
    );
    r += "`atid serve` runs the camera on the emulated phone through Debian's adb server, the cochlea on a \
        file-backed ALSA microphone fed in real time, the IMU on the phone's sensors, and `ati-l4` as L4. \
          *Detected*: from the fault's start to `/readyz` naming the faulted part (limits stated in the test before \
              the run: link 2 s, stale readings 3 s, store 8 s). \
          *Recovered*: from the fault's end to `/readyz` ready and, after a phone fault, the link back with a new \
              session (limit 20 s). Every fault must recover; modalities a fault does not touch must enforce frames \
                  through it.\n\n";
    r +=
        "| fault | injected | detected | detection p50 / max | recovery p50 / p99 / max |\n|---|---:|---:|---:|---:|\n";
    let mut kinds: Vec<Kind> = outcomes.iter().map(|o| o.kind).collect();
    kinds.sort();
    kinds.dedup();
    for k in kinds {
        let of: Vec<&Outcome> = outcomes.iter().filter(|o| o.kind == k).collect();
        let det: Vec<f64> = of.iter().filter_map(|o| o.detected).collect();
        let rec: Vec<f64> = of.iter().map(|o| o.recovered).collect();
        let d = if det.is_empty() {
            "—".to_string()
        } else {
            format!("{:.2} / {:.2} s", quantile(&det, 0.5), quantile(&det, 1.0))
        };
        let detected = if k.expect().is_some() { format!("{}", det.len()) } else { "not expected".into() };
        r += &format!(
            "| {} | {} | {detected} | {d} | {:.2} / {:.2} / {:.2} s |\n",
            k.name(),
            of.len(),
            quantile(&rec, 0.5),
            quantile(&rec, 0.99),
            quantile(&rec, 1.0)
        );
    }
    let refused: Vec<String> = e.refused.iter().map(|(s, n)| format!("{n} × {s}")).collect();
    r += &format!(
        "\n- Decisions: {logged} logged, all in the store; {dropped:.0} dropped (`atid_decisions_dropped_total`).\n\
         - Table edits (a client PUTting the IMU's cells every 200 ms): {} acknowledged, **0 lost**; {} refused ({}), \
             {} unanswered.\n\
         - Descriptors: {:.0} at the first fault, {:.0} at most, {:.0} at the end. RSS: {:.0} MB, {:.0} MB at most, \
             {:.0} MB at the end.\n\
         - Settings outside the phone's reported ranges: none (the emulated phone logs any).\n\
         - Summary line: `{summary}`\n",
        e.acked,
        e.refused.values().sum::<u64>(),
        if refused.is_empty() { "none".into() } else { refused.join(", ") },
        e.unanswered,
        first.fds,
        peak.fds,
        last.fds,
        first.rss / 1e6,
        peak.rss / 1e6,
        last.rss / 1e6,
    );
    r
}

const BEGIN: &str = "<!-- chaos:begin (written by ./dev chaos) -->";
const END: &str = "<!-- chaos:end -->";

/// Replaces the chaos section of `path` (appends one if it has none).
fn write_section(path: &Path, report: &str) {
    let old = std::fs::read_to_string(path).unwrap_or_default();
    let section = format!("{BEGIN}\n{report}{END}");
    let new = match (old.find(BEGIN), old.find(END)) {
        (Some(a), Some(b)) if b > a => format!("{}{section}{}", &old[..a], &old[b + END.len()..]),
        _ => format!("{}\n{section}\n", old.trim_end()),
    };
    std::fs::write(path, new).unwrap();
}
