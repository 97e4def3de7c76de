//! L4 over the Open Inference Protocol with stock tools on both sides: tritonclient (PyPI) calls
//! `ati-l4`; the daemon's L4 client (`atid l4 probe`) calls `ati-l4` and MLServer (PyPI) serving
//! small custom models.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ati_e2e::{Daemon, atid, http_get, metric, python, repo, run_python, text, workspace_bin};

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status();
        let _ = self.0.wait();
    }
}

fn start_ati_l4(extra: &[&str]) -> (Kill, String) {
    let mut c = Command::new(workspace_bin("ati-l4"))
        .args(["--grpc", "127.0.0.1:0"])
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(c.stdout.take().unwrap()).lines();
    let line = lines.find_map(|l| l.ok().filter(|l| l.starts_with("ati-l4 listening"))).expect("ati-l4 did not start");
    std::thread::spawn(move || for _ in lines {});
    let addr = line.split_whitespace().find_map(|w| w.strip_prefix("grpc=")).unwrap().to_string();
    (Kill(c), addr)
}

fn probe(dir: &std::path::Path, url: &str, model: &str, image: &str) -> (bool, serde_json::Value, String) {
    let o = atid(dir).args(["l4", "probe", "--url", url, "--model", model, "--image", image]).output().unwrap();
    let (out, err) = text(&o);
    (o.status.success(), serde_json::from_str(out.trim()).unwrap_or(serde_json::Value::Null), err)
}

#[test]
fn tritonclient_and_the_daemons_client_get_the_right_top1_from_ati_l4() {
    let (_l4, addr) = start_ati_l4(&[]);
    let orange = repo().join("data/scenes/orange.jpg").display().to_string();
    let out = run_python("triton_client.py", &["--url", &addr, "--image", &orange, "--expect", "orange"]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["label"], "orange");
    assert_eq!(v["inputs"][0]["datatype"], "UINT8");
    let dir = tempfile::tempdir().unwrap();
    let squirrel = repo().join("data/scenes/squirrel_cls.jpg").display().to_string();
    let (ok, v, err) = probe(dir.path(), &format!("grpc://{addr}"), "imagenet-l4", &squirrel);
    assert!(ok, "{err}");
    assert_eq!((v["live"].as_bool(), v["ready"].as_bool()), (Some(true), Some(true)));
    assert!(v["label"].as_str().unwrap().starts_with("fox squirrel"), "{v}");
}

#[test]
fn the_daemons_client_works_against_mlserver() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    for m in ["brightness", "garbage"] {
        std::fs::create_dir_all(models.join(m)).unwrap();
        for f in ["model.py", "model-settings.json"] {
            std::fs::copy(repo().join("tests/python/mlserver_models").join(m).join(f), models.join(m).join(f)).unwrap();
        }
    }
    let free = || std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (grpc, http) = (free(), free());
    std::fs::write(
        models.join("settings.json"),
        format!(
            r#"{{"grpc_port": {grpc}, "http_port": {http}, "host": "127.0.0.1",
                "parallel_workers": 0, "metrics_endpoint": null}}"#
        ),
    )
    .unwrap();
    let mlserver = python().with_file_name("mlserver");
    let _srv = Kill(
        Command::new(&mlserver)
            .arg("start")
            .arg(&models)
            .current_dir(&models)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("mlserver (./dev setup installs it)"),
    );
    let url = format!("grpc://127.0.0.1:{grpc}");
    let orange = repo().join("data/scenes/orange.jpg");
    // MLServer takes a few seconds to load: probe until it answers (bounded).
    let start = Instant::now();
    let (ok, v, err) = loop {
        let r = probe(dir.path(), &url, "brightness", &orange.display().to_string());
        if r.0 || start.elapsed() > Duration::from_secs(90) {
            break r;
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    assert!(ok, "{err}");
    // The model's rule, computed here on the same pixels: mean / 255 > 0.35 → bright.
    let img = ati_camera::photo::Frame::load(&orange).unwrap();
    let mean = img.rgb.iter().map(|&b| f64::from(b)).sum::<f64>() / img.rgb.len() as f64 / 255.0;
    assert_eq!(v["label"], if mean > 0.35 { "bright" } else { "dark" }, "{v}");
    assert!((v["confidence"].as_f64().unwrap() - mean).abs() < 1e-4, "{v} vs {mean}");
    // A model that answers garbage is a clear error, not a crash.
    let (ok, _, err) = probe(dir.path(), &url, "garbage", &orange.display().to_string());
    assert!(!ok && err.contains("L4 answer malformed") && err.contains("7.5 is not in [0, 1]"), "{err}");
}

#[test]
fn bench_laps_escalates_to_a_remote_l4_server() {
    let (_server, addr) = start_ati_l4(&[]);
    let dir = tempfile::tempdir().unwrap();
    let url = format!("grpc://{addr}");
    let o = atid(dir.path())
        .args(["bench", "laps", "--quick", "--out", "out", "--l4", &url, "--net", "rtt=300,jitter=100"])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let md = std::fs::read_to_string(dir.path().join("out/table.md")).unwrap();
    let line = md.lines().find(|l| l.starts_with("L4 answers came from")).unwrap_or_else(|| panic!("{md}"));
    assert!(line.contains(&format!("`{url}` (model `imagenet-l4`")) && line.contains(" 0 without an answer"), "{line}");
    let answered: usize = line.split("): ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    // L4-only asks about every evaluated lap: 4 sensing strategies × 2 scenes × 4 laps.
    assert!(answered >= 32, "{line}");
    // The remote model is the in-process one: its answers earn L4 accuracy.
    let csv = std::fs::read_to_string(dir.path().join("out/table.csv")).unwrap();
    assert!(csv.lines().any(|l| l.contains(",L4,") && !l.contains(",L4,0.0,0.0,0.0,")), "{csv}");
}

/// The camera loop of `atid serve` (wall clock) with `[escalation] l4 = url`, TTL and deadline
/// long enough for a 5 s answer to count as in time.
fn serve_with_l4(dir: &std::path::Path, url: &str) -> Daemon {
    let cfg = text(&atid(dir).arg("config").output().unwrap()).0;
    let cfg = cfg
        .replace("l4 = \"local\"", &format!("l4 = \"{url}\""))
        .replace("ttl_ms = 3000.0", "ttl_ms = 10000.0")
        .replace("deadline_ms = 3000.0", "deadline_ms = 10000.0");
    assert!(
        cfg.contains(&format!("l4 = \"{url}\"")) && cfg.contains("ttl_ms = 10000.0"),
        "the default config changed:\n{cfg}"
    );
    let path = dir.join("l4.toml");
    std::fs::write(&path, cfg).unwrap();
    Daemon::start(dir, "tok", &["--config", path.to_str().unwrap()])
}

/// The camera's counters from /metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Camera {
    frames: f64,
    outstanding_frames: f64,
    sent: f64,
    resolved: f64,
    merged: f64,
    dropped: f64,
    failed: f64,
    misses: f64,
    step_p99_ms: f64,
    cpu_p99_ms: f64,
}

fn camera(m: &str) -> Camera {
    let v = |s: &str| metric(m, s).unwrap_or_else(|| panic!("no {s} in /metrics:\n{m}"));
    let l4 = |o: &str| v(&format!("atid_l4_escalations_total{{modality=\"camera\",outcome=\"{o}\"}}"));
    let (merged, dropped, failed) = (l4("merged"), l4("dropped_late_or_stale"), l4("failed"));
    Camera {
        frames: v("atid_frames_total{modality=\"camera\"}"),
        outstanding_frames: v("atid_frames_l4_outstanding_total{modality=\"camera\"}"),
        sent: l4("sent"),
        resolved: merged + dropped + failed + l4("infeasible"),
        merged,
        dropped,
        failed,
        misses: v("atid_deadline_misses_total{modality=\"camera\"}"),
        step_p99_ms: 1e3 * p99_bound(m, "atid_frame_step_seconds"),
        cpu_p99_ms: 1e3 * p99_bound(m, "atid_frame_step_cpu_seconds"),
    }
}

/// The camera's p99 as a histogram gives it: the upper bound of the bucket it falls in (NaN
/// before the first step; +Inf past the last bound).
fn p99_bound(m: &str, family: &str) -> f64 {
    let prefix = format!("{family}_bucket{{modality=\"camera\",le=\"");
    let buckets: Vec<(f64, f64)> = m
        .lines()
        .filter_map(|l| {
            let (le, n) = l.strip_prefix(&prefix)?.split_once("\"} ")?;
            Some((if le == "+Inf" { f64::INFINITY } else { le.parse().ok()? }, n.trim().parse().ok()?))
        })
        .collect();
    let total = buckets.last().map_or(0.0, |b| b.1);
    buckets.iter().find(|(_, n)| total > 0.0 && *n >= 0.99 * total).map_or(f64::NAN, |b| b.0)
}

/// Reads the camera's counters every 250 ms until `done` says so (panics after 30 s).
fn poll(d: &Daemon, what: &str, done: impl Fn(&Camera) -> bool) -> Camera {
    let t = Instant::now();
    loop {
        let c = camera(&http_get(&d.http, "/metrics", "tok"));
        if done(&c) {
            return c;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "not within 30 s: {what}; last {c:?}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// The loop goes on while L4 is slow (answering after 5 s) or down, measured in the daemon's own
/// loop: while one escalation is outstanding the camera keeps finishing frames (a loop that
/// waited for L4 would finish none until the answer came), and after L4 fails it goes on. The
/// deadline misses and step times of the three runs are printed for the notes; on a shared
/// machine they are the host's, so nothing is asserted on them.
#[test]
fn the_daemons_loop_goes_on_while_l4_is_slow_or_down() {
    let (_l4, addr) = start_ati_l4(&["--latency-ms", "5000"]);
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let mut runs = Vec::new();
    for (case, url) in
        [("no L4", String::new()), ("L4 after 5 s", format!("grpc://{addr}")), ("L4 down", format!("grpc://{dead}"))]
    {
        let dir = tempfile::tempdir().unwrap();
        let mut d = serve_with_l4(dir.path(), &url);
        let started = Instant::now();
        let last = match case {
            "no L4" => {
                std::thread::sleep(Duration::from_secs(8));
                let c = poll(&d, "metrics", |_| true);
                assert_eq!(c.sent, 0.0, "{case}: {c:?}");
                c
            }
            "L4 after 5 s" => {
                // Two reads a second apart inside one outstanding escalation.
                let first = poll(&d, "an escalation outstanding", |c| c.sent > c.resolved);
                std::thread::sleep(Duration::from_secs(1));
                let later = poll(&d, "metrics", |_| true);
                assert!(
                    (later.sent, later.resolved) == (first.sent, first.resolved),
                    "{case}: a 5 s escalation resolved within a second: {first:?} then {later:?}"
                );
                assert!(
                    later.frames > first.frames && later.outstanding_frames > first.outstanding_frames,
                    "{case}: no frame while an escalation was outstanding: {first:?} then {later:?}"
                );
                // The answer arrives and is judged: the camera's scene (a 3 s lap) has changed by
                // then, so it is dropped as stale, never merged into a later scene.
                let c = poll(&d, "an answer", |c| c.resolved >= first.sent);
                assert!(
                    c.failed == 0.0 && c.dropped >= 1.0,
                    "{case}: the 5 s answers came and were dropped as stale: {c:?}"
                );
                c
            }
            _ => {
                let first = poll(&d, "a failed escalation", |c| c.failed >= 1.0);
                std::thread::sleep(Duration::from_secs(1));
                let later = poll(&d, "metrics", |_| true);
                assert!(
                    later.frames > first.frames && later.merged == 0.0,
                    "{case}: the loop after L4 failed: {first:?} then {later:?}"
                );
                later
            }
        };
        assert!(d.stop(), "{case}: SIGTERM exits 0");
        runs.push((case, started.elapsed(), last));
    }
    for (case, t, c) in &runs {
        println!(
            "{case}: {:.1} s, {} frames ({} with an escalation outstanding), escalations sent {} merged {} dropped {} \
                failed {}, deadline misses {}, step p99 {:.2} ms wall / {:.2} ms CPU",
            t.as_secs_f64(),
            c.frames,
            c.outstanding_frames,
            c.sent,
            c.merged,
            c.dropped,
            c.failed,
            c.misses,
            c.step_p99_ms,
            c.cpu_p99_ms
        );
    }
}
