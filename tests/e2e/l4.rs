//! L4 over the Open Inference Protocol with stock tools on both sides: tritonclient (PyPI) calls
//! `ati-l4`; the daemon's L4 client (`atid l4 probe`) calls `ati-l4` and MLServer (PyPI) serving
//! small custom models.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ati_e2e::{atid, python, repo, run_python, text, workspace_bin};

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status();
        let _ = self.0.wait();
    }
}

fn start_ati_l4() -> (Kill, String) {
    let mut c = Command::new(workspace_bin("ati-l4")).args(["--grpc", "127.0.0.1:0"]).env("RUST_LOG", "warn").stdout(Stdio::piped()).spawn().unwrap();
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
    let (_l4, addr) = start_ati_l4();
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
        format!(r#"{{"grpc_port": {grpc}, "http_port": {http}, "host": "127.0.0.1", "parallel_workers": 0, "metrics_endpoint": null}}"#),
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
    let (_server, addr) = start_ati_l4();
    let dir = tempfile::tempdir().unwrap();
    let url = format!("grpc://{addr}");
    let o = atid(dir.path()).args(["bench", "laps", "--quick", "--out", "out", "--l4", &url, "--net", "rtt=300,jitter=100"]).output().unwrap();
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
