//! The phone camera end to end: Debian's real `adb` server on a private port, the emulated phone
//! (`ati-phone-sim device`, which speaks adb's transport protocol), and `atid serve` with the
//! `adb` backend — the agent pushed and started through adb, the loop on the phone's frames and
//! sensors, the phone killed and restarted mid-run.

// Helpers outside #[test] functions: a failed step is a failed test.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ati_e2e::{http_get, metric, python, repo, text, workspace_bin};

use ati_e2e::phone::{
    AdbServer, Killed, atid_with, build_agent, camera_config, free_port, health_until, phone, phone_with, wait_for,
};

fn config(dir: &Path, adb_port: u16, phone_port: u16, jar: &Path) -> PathBuf {
    let cfg = camera_config(dir, adb_port, phone_port, jar)
        + r#"
[[modality]]
name = "imu"
device = "embedded:imu"
seed = 2
source = { kind = "sim_imu", of = "camera" }

[escalation]
l4 = ""
"#;
    let p = dir.join("phone.toml");
    std::fs::write(&p, cfg).unwrap();
    p
}

#[test]
fn serve_runs_the_loop_on_an_emulated_phone_through_real_adb() {
    let dir = tempfile::tempdir().unwrap();
    let server = AdbServer::start();
    let port = free_port();
    let sandbox = dir.path().join("data-local-tmp");
    let phone_log = dir.path().join("phone.log");
    let mut sim = phone(port, &sandbox, &phone_log);
    let jar = build_agent(&dir.path().join("agent"));
    let cfg = config(dir.path(), server.0, port, &jar);

    let log = dir.path().join("atid.log");
    let mut atid = atid_with(dir.path(), &cfg)
        .args(["serve", "--duration", "24", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(atid.stdout.take().unwrap()).lines();
    let listening = lines.find_map(|l| l.ok().filter(|l| l.starts_with("atid listening"))).expect("atid listens");
    let http = listening.split_whitespace().find_map(|w| w.strip_prefix("http=")).unwrap().to_string();
    let grpc = listening.split_whitespace().find_map(|w| w.strip_prefix("grpc=")).unwrap().to_string();

    // The agent was pushed into the phone's /data/local/tmp and started through adb's shell.
    let s = wait_for(&log, "pipeline depth 3", Duration::from_secs(30));
    assert!(s.contains("pushed") && s.contains("app_process / org.ati.agent.Agent"), "{s}");
    assert!(s.contains("exposure 0.100–20.0 ms, ISO 100–800"), "the hello's ranges: {s}");
    assert_eq!(
        std::fs::read(sandbox.join("ati-agent.jar")).unwrap(),
        std::fs::read(&jar).unwrap(),
        "the pushed jar arrived whole"
    );
    std::thread::sleep(Duration::from_secs(5));
    // The dashboard's QV series holds the phone's frames.
    let qv = http_get(&http, "/api/v1/modalities/camera/qv", "");
    assert!(qv.starts_with("{\"modality\"") && qv.contains("sharpness"), "{qv}");
    // The link's own gauges in /metrics.
    let metrics = http_get(&http, "/metrics", "");
    assert!(metrics.contains("atid_backend_phone_connected{modality=\"camera\"} 1"), "{metrics}");
    let frames = metric(&metrics, "atid_backend_phone_frames_total{modality=\"camera\"}");
    assert!(frames.is_some_and(|f| f > 30.0), "{metrics}");
    assert!(metrics.contains("# TYPE atid_backend_phone_settings_round_trip_seconds histogram"), "{metrics}");
    // What the last measured frame applied, inside the ranges the phone reported.
    let exposure = metric(&metrics, "atid_backend_applied_exposure_seconds{modality=\"camera\"}");
    let iso = metric(&metrics, "atid_backend_applied_iso{modality=\"camera\"}");
    assert!(
        exposure.is_some_and(|e| (100e-6..=20e-3).contains(&e)) && iso.is_some_and(|i| (100.0..=800.0).contains(&i)),
        "{metrics}"
    );

    // Health per modality: the camera serves while its link is up.
    assert_eq!(http_get(&http, "/readyz", ""), "ready\n");
    assert!(health_until(&grpc, "ati.camera", "SERVING", 5.0).is_ok());

    // Unplug the phone, then bring it back: the loop goes on, the link comes back by itself, and
    // gRPC health's `ati.camera` follows (the watcher judges every 200 ms; the link notices a
    // closed socket at once).
    let gone = Instant::now();
    let _ = sim.0.kill();
    let _ = sim.0.wait();
    health_until(&grpc, "ati.camera", "NOT_SERVING", 3.0)
        .unwrap_or_else(|last| panic!("ati.camera still {last} 3 s after the phone went"));
    let down = gone.elapsed().as_secs_f64();
    let why = http_get(&http, "/readyz", "");
    assert!(why.contains("camera: the device's link is down"), "{why}");
    assert!(health_until(&grpc, "ati.imu", "SERVING", 1.0).is_ok(), "the IMU rides the camera's track, not the phone");
    std::thread::sleep(Duration::from_secs(2));
    sim = phone(port, &sandbox, &phone_log);
    wait_for(&log, "link back (session 2)", Duration::from_secs(30));
    let back = Instant::now();
    health_until(&grpc, "ati.camera", "SERVING", 5.0)
        .unwrap_or_else(|last| panic!("ati.camera still {last} 5 s after the link came back"));
    // Upper bounds: each includes the Python client's start (a few hundred ms).
    eprintln!(
        "ati.camera: NOT_SERVING ≤ {down:.2} s after the phone went; SERVING ≤ {:.2} s after the link came back",
        back.elapsed().as_secs_f64()
    );

    let summary = lines.find_map(|l| l.ok().filter(|l| l.starts_with("run "))).expect("a summary line");
    drop(sim);
    assert!(atid.wait().unwrap().success());
    let s = std::fs::read_to_string(&log).unwrap();
    assert_eq!(s.matches("lost:").count(), 1, "one line for the loss: {s}");
    assert!(!s.contains("out of the reported ranges"), "atid sent a setting outside the phone's ranges: {s}");
    assert!(!s.contains("panicked"), "{s}");

    // The camera ran at 30 fps on its own clock; L3 ran on the phone's frames; every decision
    // the loop logged is in the store, with L3's rewards on the episodes that had frames.
    let field = |name: &str| {
        summary.split(&format!("{name} ")).nth(1).and_then(|r| r.split([',', ' ']).next()).unwrap_or("").to_string()
    };
    let per = field("camera");
    let (frames, l3) =
        per.split_once('/').map(|(a, b)| (a.parse::<u64>().unwrap(), b.parse::<u64>().unwrap())).expect(&summary);
    assert!(frames > 400 && l3 > 30, "{summary}");
    let decisions: u64 = summary
        .split(" decisions logged")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .expect(&summary);
    let q = "import sqlite3,sys; c=sqlite3.connect(sys.argv[1]); print(*c.execute(\"select count(*), sum(reward is \
        not null), (select count(*) from bandit_stats where modality='camera' and pulls > 0) from \
        decisions\").fetchone())";
    let o = Command::new(python()).args(["-c", q]).arg(dir.path().join("atid.db")).output().unwrap();
    let (out, err) = text(&o);
    let v: Vec<u64> = out.split_whitespace().map(|x| x.parse().unwrap()).collect();
    assert_eq!(v.first().copied(), Some(decisions), "{out} {err}");
    assert!(v[1] > 10 && v[2] > 0, "rewarded decisions and camera statistics: {out}");
}

#[test]
fn bench_laps_runs_the_lap_protocol_on_the_phone_through_real_adb() {
    let dir = tempfile::tempdir().unwrap();
    let server = AdbServer::start();
    let port = free_port();
    // The phone pointed at one object: every lap shows the orange.
    let _sim = phone_with(port, &dir.path().join("sandbox"), &dir.path().join("phone.log"), &["--scene", "orange"]);
    let jar = build_agent(&dir.path().join("agent"));
    let cfg = config(dir.path(), server.0, port, &jar);
    let out = dir.path().join("out");
    let o = atid_with(dir.path(), &cfg)
        .args(["bench", "laps", "--camera", "adb", "--quick", "--label", "orange", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    println!("{stdout}");
    assert!(stdout.contains("| AE | 2 |") && stdout.contains("| L1/L2 − L1 |"), "{stdout}");
    // The phone's AE was asked for once per block (its warm-up and scored episode run back to
    // back) and taken back by the next condition's first setting: the agent says so in its log,
    // which the link relays. Block 0 runs AE, L1, L1/L2; block 1 L1, L1/L2, AE, the run's end.
    assert_eq!((stderr.matches(": AE on").count(), stderr.matches(": AE off").count()), (2, 1), "{stderr}");
    assert!(!stderr.contains("out of the reported ranges"), "a setting outside the phone's ranges: {stderr}");

    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("device.json")).unwrap()).unwrap();
    let run = &v["run"];
    assert_eq!(run["training"].as_array().unwrap().len(), 6, "{v}");
    let eval = run["evaluation"].as_array().unwrap();
    assert_eq!(eval.len(), 6, "{v}");
    for c in ["Ae", "L1", "L1L2"] {
        assert_eq!(eval.iter().filter(|s| s["condition"] == c).count(), 2, "{c}: {v}");
    }
    // Every scored episode saw the phone's frames, classified some and was rewarded.
    for s in eval {
        assert!(
            s["tally"]["frames_classified"].as_u64().unwrap() > 0
                && s["reward"].is_number()
                && s["best_correct"].is_boolean(),
            "{s}"
        );
    }
    // The frames' capture results: the phone's AE exposes far longer than L1 (1/30 s against
    // ≈ 1/680 s on the moving track), and L1's frames carry the exposure L1 sent (its ISO is
    // narrowed to the phone's range).
    let summary =
        |name: &str| v["summary"].as_array().unwrap().iter().find(|x| x[0] == name).map(|x| x[1].clone()).unwrap();
    let (ae, l1) = (summary("AE"), summary("L1"));
    let (ae_ms, l1_ms) = (ae["applied_exposure_ms"].as_f64().unwrap(), l1["applied_exposure_ms"].as_f64().unwrap());
    assert!(ae_ms > 5.0 * l1_ms, "applied exposure AE {ae_ms} ms, L1 {l1_ms} ms: {v}");
    let l1_sent = l1["l1_exposure_ms"].as_f64().unwrap();
    assert!((l1_ms - l1_sent).abs() < 0.2 * l1_sent, "L1 sent {l1_sent} ms, the frames applied {l1_ms} ms: {v}");
    // With two blocks every comparison has its two pairs.
    let cmp = v["comparisons"].as_array().unwrap();
    assert_eq!(cmp.len(), 9, "{v}");
    assert!(cmp.iter().all(|c| c["paired"]["n"] == 2), "{v}");
    // The run's decisions (training, warm-ups, scored episodes) are in its SQLite file.
    let q = "import sqlite3,sys; c=sqlite3.connect(sys.argv[1]); print(*c.execute(\"select count(*), sum(reward is \
        not null), sum(setting != '[]') from decisions where modality='camera'\").fetchone())";
    let o = Command::new(python()).args(["-c", q]).arg(out.join("device.sqlite")).output().unwrap();
    let (rows, err) = text(&o);
    assert_eq!(rows.trim(), "18 18 18", "every decision with its reward and the setting L1 enforced: {err}");
}

#[test]
fn no_phone_is_one_clear_line_and_the_daemon_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let server = AdbServer::start();
    let jar = build_agent(&dir.path().join("agent"));
    // A phone address where nothing listens: adb cannot connect.
    let cfg = config(dir.path(), server.0, free_port(), &jar);
    let o = Command::new(ati_e2e::atid_bin())
        .current_dir(dir.path())
        .env("RUST_LOG", "info")
        .arg("--config")
        .arg(&cfg)
        .args(["serve", "--duration", "4", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert_eq!(err.matches("failed to connect to").count(), 1, "one line per cause, not per retry: {err}");
    // With no reading ever, L1 has nothing to hold and the camera does not tick; the daemon
    // served (it listened, ran its loop to the deadline and stopped cleanly).
    assert!(out.contains("atid listening") && out.contains("camera 0/0"), "{out}");
}

/// The agent's hand-written protobuf (Java, `phone/agent/src/org/ati/agent/Wire.java`) against
/// prost's: what the agent encodes, atid decodes field for field, and the reverse.
#[test]
fn the_agents_wire_format_agrees_with_the_bridge_proto() {
    use ati_phone::bridge::{self, Body, Control, Decoder};
    let dir = tempfile::tempdir().unwrap();
    build_agent(dir.path());
    let cp = format!("{}:{}", dir.path().join("classes").display(), dir.path().join("wire-check").display());
    let o = Command::new("java").args(["-cp", &cp, "org.ati.agent.WireCheck", "encode"]).output().unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    let mut d = Decoder::new(bridge::MAX_MESSAGE);
    d.extend(&o.stdout);
    let mut got = Vec::new();
    while let Some(b) = d.decode().unwrap() {
        got.push(b);
    }
    d.finish().unwrap();
    let hello = bridge::expect_hello(Some(got.remove(0))).unwrap();
    assert_eq!(
        (hello.model.as_str(), hello.android.as_str(), hello.camera_id.as_str(), hello.clock_ns),
        ("SM-S931B", "15", "0", 123_456_789)
    );
    let c = &hello.cameras[0];
    assert_eq!(
        (c.manual_sensor, c.exposure_min_ns, c.exposure_max_ns, c.iso_min, c.iso_max, c.pipeline_depth, c.width),
        (true, 13_000, 100_000_000, 50, 3200, 8, 320)
    );
    let Body::Sensor(s) = &got[0] else { panic!("{:?}", got[0]) };
    assert_eq!(
        (s.kind, s.timestamp_ns, s.values.as_slice()),
        (bridge::SensorKind::Gyroscope as i32, 42, &[0.5f32, -1.25, 3.0][..])
    );
    let Body::Frame(f) = &got[1] else { panic!("{:?}", got[1]) };
    let a = f.applied.unwrap();
    assert_eq!(
        (f.frame_number, f.sensor_timestamp_ns, f.format, f.data.as_slice()),
        (99, 1_000_000_000_000, bridge::Format::I420 as i32, &[1u8, 2, 3, 4, 5, 6][..])
    );
    assert_eq!((a.exposure_ns, a.iso, a.frame_duration_ns, a.ae, a.control_id), (8_000_000, 400, 33_333_333, false, 7));
    let Body::Ack(k) = &got[2] else { panic!("{:?}", got[2]) };
    assert_eq!((k.control_id, k.ok, k.exposure_ns, k.iso), (7, true, 8_000_000, -1), "a negative int32 survives");

    let mut controls = Vec::new();
    bridge::encode(
        Body::Control(Control {
            id: 3,
            exposure_ns: Some(4_000_000),
            iso: Some(800),
            ae: Some(false),
            roi: Some(0.5),
            ..Control::default()
        }),
        &mut controls,
    );
    bridge::encode(Body::Control(Control { id: 4, ae: Some(true), ..Control::default() }), &mut controls);
    let mut java = Command::new("java")
        .args(["-cp", &cp, "org.ati.agent.WireCheck", "decode"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    java.stdin.take().unwrap().write_all(&controls).unwrap();
    let o = java.wait_with_output().unwrap();
    let lines = String::from_utf8_lossy(&o.stdout).into_owned();
    // Field 7 (ae = false) is sent because it is `optional`: presence is explicit.
    assert_eq!(lines, "body 4 1=3 2=4000000 3=800 5=0.5 7=0\nbody 4 1=4 7=1\n", "{:?}", text(&o));
}

#[test]
fn phone_probe_reports_the_camera_and_the_frame_that_applied_a_setting() {
    let dir = tempfile::tempdir().unwrap();
    let server = AdbServer::start();
    let port = free_port();
    let _sim = phone(port, &dir.path().join("sandbox"), &dir.path().join("phone.log"));
    let jar = build_agent(&dir.path().join("agent"));
    // `atid phone probe` through the adb server, pushing and starting the agent on `socket`.
    let probe = |socket: &str, args: &[&str]| -> serde_json::Value {
        let o = Command::new(ati_e2e::atid_bin())
            .args([
                "phone",
                "probe",
                "--server",
                &format!("127.0.0.1:{}", server.0),
                "--connect",
                &format!("127.0.0.1:{port}"),
                "--socket",
                socket,
            ])
            .args(args)
            .arg("--agent")
            .arg(&jar)
            .output()
            .unwrap();
        let (out, err) = text(&o);
        assert!(o.status.success(), "{out}\n{err}");
        serde_json::from_str(&out).unwrap()
    };
    let v = probe(&format!("ati-probe-{port}"), &["--exposure-ms", "30", "--iso", "1600"]);
    assert_eq!(v["camera"]["iso"], serde_json::json!([100, 800]), "{v}");
    // Asked 30 ms at ISO 1600 of a camera that reports at most 20 ms and ISO 800: the phone clamps,
    // and the frame says what was applied.
    let a = &v["applied_frame"];
    assert_eq!(
        (a["exposure_ms"].as_f64(), a["iso"].as_i64(), a["control"].as_u64()),
        (Some(20.0), Some(800), Some(1)),
        "{v}"
    );
    // Not before the pipeline depth (3 frames) after the frame during which it was sent.
    assert!(a["frame"].as_u64().unwrap() >= v["first_frame"]["frame"].as_u64().unwrap() + 3, "{v}");
    assert!(v["settings_to_frame_ms"].as_f64().unwrap() > 0.0 && v["sensor_samples"].as_u64().unwrap() > 0, "{v}");

    // The phone's own AE through the same path (a new agent on a socket of its own: the first one
    // ends with the first probe's shell): AE on the frame that applied the request and on the frame
    // 30 later, and AE has moved the exposure.
    let v = probe(&format!("ati-probe-ae-{port}"), &["--ae", "--ae-frames", "30"]);
    let (a, s) = (&v["applied_frame"], &v["settled_frame"]);
    assert_eq!((a["ae"].as_bool(), a["control"].as_u64(), s["ae"].as_bool()), (Some(true), Some(1), Some(true)), "{v}");
    assert!(s["frame"].as_u64().unwrap() >= a["frame"].as_u64().unwrap() + 30, "{v}");
    let total = |f: &serde_json::Value| f["exposure_ms"].as_f64().unwrap() * f["iso"].as_f64().unwrap();
    assert!((total(s) - total(&v["first_frame"])).abs() > 1e-6, "AE left the exposure where it was: {v}");
}

#[test]
fn an_agent_that_already_runs_is_used_as_it_is_no_push_no_shell() {
    let dir = tempfile::tempdir().unwrap();
    let server = AdbServer::start();
    let port = free_port();
    let sandbox = dir.path().join("sandbox");
    let _sim = phone(port, &sandbox, &dir.path().join("phone.log"));
    // The simulated agent alone on its abstract socket; the emulated phone relays localabstract to it.
    let socket = format!("ati-running-{port}");
    let _agent = Killed(
        Command::new(workspace_bin("ati-phone-sim"))
            .args(["agent", "--listen", &format!("@{socket}"), "--scenes"])
            .arg(repo().join("data/scenes"))
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t = Instant::now();
    let o = loop {
        let o = Command::new(ati_e2e::atid_bin())
            .args([
                "phone",
                "probe",
                "--server",
                &format!("127.0.0.1:{}", server.0),
                "--connect",
                &format!("127.0.0.1:{port}"),
                "--socket",
                &socket,
            ])
            .output()
            .unwrap();
        // The agent may still be loading its scenes.
        if o.status.success() || t.elapsed() > Duration::from_secs(30) {
            break o;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(!err.contains("pushed"), "{err}");
    assert!(std::fs::read_dir(&sandbox).unwrap().next().is_none(), "nothing was pushed");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["applied_frame"]["control"].as_u64(), Some(1), "{v}");
}
