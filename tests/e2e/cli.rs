//! The real `atid` binary: its subcommands, the main job on the embedded default, clear errors for
//! bad config and bad readings, table export/import, and a clean stop on SIGTERM.

use std::time::Duration;

use ati_e2e::{SmallDisk, atid, http_get, metric, text};

/// 30 s of simulated time, on ports the OS picks (tests run in parallel).
const SERVE_30S: &[&str] =
    &["serve", "--sim-time", "--duration", "30", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"];

#[test]
fn help_lists_the_subcommands() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).arg("--help").output().unwrap();
    let (out, _) = text(&o);
    assert!(o.status.success());
    for cmd in ["serve", "check", "config", "enforce", "table", "ope"] {
        assert!(out.contains(cmd), "`{cmd}` missing from --help:\n{out}");
    }
}

#[test]
fn serve_runs_on_the_embedded_default_and_logs_to_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).args(SERVE_30S).output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    // 30 s: the simulated camera and the IMU riding it at 30 fps (900 ticks each), L3 on every 3rd
    // camera frame; the cochlea at 100 Hz (3000 ticks). One camera decision per 3 s lap, one IMU
    // decision per second, one cochlea decision per 1.5 s utterance: 10 + 30 + 20.
    assert!(out.contains("4800 frames") && out.contains("60 decisions logged"), "{out}");
    assert!(out.contains("camera 900/300, imu 900/0, cochlea 3000/"), "{out}");
    assert!(dir.path().join("atid.db").exists(), "the embedded default stores to ./atid.db");
    // The decisions are in the store with L3's lap rewards; the last lap ends unrewarded at stop.
    let o = atid(dir.path()).arg("ope").output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!((v["n"].as_u64(), v["skipped"].as_u64()), (Some(9), Some(1)), "{v}");
    // A second run with the same store goes on from the stored statistics.
    let o2 = atid(dir.path()).args(SERVE_30S).output().unwrap();
    assert!(text(&o2).0.contains("4800 frames"));
    // The IMU's decisions carry its hindcast reward.
    let o = atid(dir.path()).args(["ope", "--modality", "imu"]).output().unwrap();
    let v: serde_json::Value = serde_json::from_str(&text(&o).0).unwrap();
    assert!(v["n"].as_u64().unwrap() >= 29, "{v}");
    // The cochlea's utterance decisions are in the store with their propensities and rewards.
    let o = atid(dir.path()).args(["ope", "--modality", "cochlea"]).output().unwrap();
    let v: serde_json::Value = serde_json::from_str(&text(&o).0).unwrap();
    assert!(v["n"].as_u64().unwrap() >= 19, "{v}");
}

/// `--log-format json`: every log line is one JSON object a log pipeline can read, with its
/// level, message and fields; text stays the default.
#[test]
fn json_logs_are_one_object_per_line() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path())
        .env("RUST_LOG", "info")
        .args(["--log-format", "json", "serve", "--sim-time", "--duration", "2", "--grpc", "", "--http", ""])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    let lines: Vec<serde_json::Value> =
        err.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect();
    let ready = lines
        .iter()
        .find(|v| v["fields"]["message"] == "modality ready" && v["fields"]["modality"] == "camera")
        .expect("the camera's ready line");
    assert_eq!(ready["level"], "INFO");
    assert_eq!(ready["fields"]["backend"], "sim_camera");
    let o = atid(dir.path())
        .env("RUST_LOG", "info")
        .args(["serve", "--sim-time", "--duration", "1", "--grpc", "", "--http", ""])
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(err.lines().any(|l| l.contains("modality ready") && !l.starts_with('{')), "text by default: {err}");
}

#[test]
fn a_bad_config_names_file_and_key_and_exits_nonzero() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).arg("config").output().unwrap();
    let good = text(&o).0;
    let bad = good.replace("tau_conf = 0.5", "tau_conf = 7");
    std::fs::write(dir.path().join("bad.toml"), bad).unwrap();
    let o = atid(dir.path()).args(["--config", "bad.toml", "check"]).output().unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("bad.toml") && err.contains("router.tau_conf"), "{err}");
    // A device spec that breaks monotonicity, named by file and key.
    let spec = good.replace("embedded:sim-camera", "cam.toml");
    std::fs::write(dir.path().join("c.toml"), spec).unwrap();
    std::fs::write(
        dir.path().join("cam.toml"),
        "[device]\nname = \"x\"\nmodality = \"camera\"\n[knobs.iso]\nunit = \"iso\"\ngrid = { values = [100.0, 50.0] \
            }\n",
    )
    .unwrap();
    let o = atid(dir.path()).args(["--config", "c.toml", "check"]).output().unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("cam.toml") && err.contains("knobs.iso.grid") && err.contains("strictly increasing"), "{err}");
}

#[test]
fn enforce_reports_clamps_and_rejects_nan() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path())
        .args(["enforce", "--reading", "lux=5", "--reading", "acc=0", "--reading", "gyro=0", "--propose", "0,99"])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["safe"], true);
    assert_eq!(v["knobs"][0]["clamped"][0], "min");
    assert_eq!(v["knobs"][1]["clamped"][0], "hardware");
    let o = atid(dir.path())
        .args(["enforce", "--reading", "lux=NaN", "--reading", "acc=0", "--reading", "gyro=0"])
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("signal `lux` is not finite"), "{err}");
}

#[test]
fn table_export_import_round_trip_and_shape_check() {
    let dir = tempfile::tempdir().unwrap();
    let mut entries = vec![serde_json::Value::Null; 25];
    entries[7] = serde_json::json!({"arm": 2, "value": 0.9, "visits": 30, "consolidated_at": 5});
    let t = serde_json::json!({"contexts": 25, "arms": 9, "entries": entries});
    std::fs::write(dir.path().join("t.json"), t.to_string()).unwrap();
    let o = atid(dir.path()).args(["table", "import", "--file", "t.json"]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o).1);
    let o = atid(dir.path()).args(["table", "show"]).output().unwrap();
    assert!(text(&o).0.contains("context   7 [1, 2]: arm 2 [-1, 1], value 0.900"), "{}", text(&o).0);
    let o = atid(dir.path()).args(["table", "export", "--out", "back.json"]).output().unwrap();
    assert!(o.status.success());
    let back: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("back.json")).unwrap()).unwrap();
    assert_eq!(back, t);
    // Wrong shape: refused with the reason, store unchanged.
    std::fs::write(dir.path().join("bad.json"), t.to_string().replace("\"arm\":2", "\"arm\":12")).unwrap();
    let o = atid(dir.path()).args(["table", "import", "--file", "bad.json"]).output().unwrap();
    assert!(!o.status.success());
    assert!(text(&o).1.contains("arm 12 is out of range"), "{}", text(&o).1);
    let o = atid(dir.path()).args(["table", "show"]).output().unwrap();
    assert!(text(&o).0.contains("1 of 25 contexts consolidated"));
}

#[test]
fn sigterm_stops_serve_cleanly_and_flushes() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = atid(dir.path())
        .args(["serve", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the "atid listening" line (the loop starts right after), bounded by the pipe closing.
    let mut lines = std::io::BufRead::lines(std::io::BufReader::new(child.stdout.take().unwrap()));
    assert!(lines.any(|l| l.is_ok_and(|l| l.starts_with("atid listening"))), "no listening line");
    std::thread::sleep(Duration::from_millis(400));
    let pid = child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert!(status.success(), "exit status {status:?}");
    let o = atid(dir.path()).arg("ope").output().unwrap();
    let v: serde_json::Value = serde_json::from_str(&text(&o).0).unwrap();
    assert!(v["skipped"].as_u64().unwrap() >= 1, "the open episode was flushed on stop: {v}");
}

#[test]
fn bench_laps_quick_writes_the_tables_and_records_every_lap() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).args(["bench", "laps", "--quick", "--out", "out", "--ablation", "tau"]).output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let d = dir.path().join("out");
    let csv = std::fs::read_to_string(d.join("table.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "sensing,inference,orange,apple,total,l4_call_rate");
    assert_eq!(lines.len(), 13, "12 configurations:\n{csv}");
    for (i, row) in lines[1..].iter().enumerate() {
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells.len(), 6, "{row}");
        for v in &cells[2..] {
            let v: f64 = v.parse().unwrap();
            assert!((0.0..=100.0).contains(&v), "{row}");
        }
        // L4-only calls L4 on every lap; L3-only never.
        match cells[1] {
            "L4" => assert_eq!(cells[5], "100.0", "{row}"),
            "L3" => assert_eq!(cells[5], "0.0", "{row}"),
            _ => {}
        }
        let _ = i;
    }
    let md = std::fs::read_to_string(d.join("table.md")).unwrap();
    assert!(md.contains("| ATI | L1/L2-L3-L4 |") && md.contains("Escalation utility"), "{md}");
    // L1/L2 against each strategy, paired lap by lap, and when the trained context consolidated.
    assert!(
        md.contains("Paired differences") && md.contains("| L3 | ") && md.contains("consolidated after lap"),
        "{md}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["configs"].as_array().unwrap().len(), 12);
    assert_eq!(json["training"].as_array().unwrap().len(), 12);
    for png in ["learning_curve.png", "ablation_tau.png"] {
        let bytes = std::fs::read(d.join(png)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png} is a PNG");
    }
    assert!(std::fs::read_to_string(d.join("ablation_tau.csv")).unwrap().lines().count() == 15);
    // Every lap is in the store: 12 training + 4 strategies × 2 scenes × 4 laps.
    let o = atid(dir.path()).arg("runs").output().unwrap();
    let run: serde_json::Value = serde_json::from_str(text(&o).0.lines().next().unwrap()).unwrap();
    assert_eq!(run["kind"], "bench-laps");
    assert_eq!(run["laps"], 12 + 4 * 2 * 4);
    assert_eq!(run["status"], "finished");
    // L2's lap decisions (training + L1/L2 evaluation) are logged with propensities for OPE.
    assert_eq!(run["decisions"], 12 + 2 * 4);
}

#[test]
fn atid_bench_without_the_bench_binary_says_what_to_build() {
    let dir = tempfile::tempdir().unwrap();
    // An `atid` alone in its folder, with nothing on PATH: no ati-bench beside it or anywhere.
    let lone = dir.path().join("atid");
    std::fs::copy(ati_e2e::atid_bin(), &lone).unwrap();
    let o = std::process::Command::new(&lone)
        .current_dir(dir.path())
        .env("PATH", "")
        .args(["bench", "imu", "--passes", "1"])
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("ati-bench") && err.contains("cargo build --release -p ati-bench"), "{err}");
    // Beside it, the same command runs the bench, with `--help` reaching ati-bench's parser.
    let o = atid(dir.path()).args(["bench", "--help"]).output().unwrap();
    let (out, _) = text(&o);
    assert!(o.status.success() && out.contains("laps") && out.contains("cochlea") && out.contains("peers"), "{out}");
}

#[test]
fn bench_imu_replays_the_recordings_and_writes_the_tables() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).args(["bench", "imu", "--out", "out", "--passes", "2"]).output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let csv = std::fs::read_to_string(dir.path().join("out/table.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "recording,filter,axes,gain,tilt_rms_deg,tilt_p95_deg,heading_rms_deg,heading_p95_deg,innovation_deg,\
            hindcast_deg"
    );
    // x-IMU and NGIMU at 6 and 9 axes, EuRoC at 6: (3 + 4 + 3 + 2) + 2 × (4 + 3 + 2) per magnetometer recording.
    assert_eq!(lines.len() - 1, 54, "{csv}");
    for row in lines.iter().filter(|l| l.starts_with("xio") || l.starts_with("ngimu")) {
        let tilt: f64 = row.split(',').nth(4).unwrap().parse().unwrap();
        assert!(tilt.is_finite() && tilt < 30.0, "{row}");
    }
    let md = std::fs::read_to_string(dir.path().join("out/table.md")).unwrap();
    assert!(md.contains("What L2 chose per motion context") && md.contains("ρ(reward, tilt RMS)"), "{md}");
    // ρ is reported for every recording with a reference (x-IMU and NGIMU, 6 and 9 axes), and
    // against heading where the reference has heading (x-IMU 9-axis).
    assert_eq!(
        md.lines()
            .filter(|l| (l.starts_with("| xio") || l.starts_with("| ngimu"))
                && l.matches("| β ").count() >= 2
                && l.matches('|').count() == 13)
            .count(),
        4,
        "{md}"
    );
    assert_eq!(
        md.lines().filter(|l| l.starts_with("| xio/00033 | 9 |") && l.matches("| β ").count() == 3).count(),
        1,
        "{md}"
    );
    // The regret of L2's training, per recording and axes, as a number and a chart.
    assert!(md.contains("cumulative pseudo-regret"), "{md}");
    let png = std::fs::read(dir.path().join("out/regret.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn bench_cochlea_quick_synthesises_mixes_and_writes_the_tables() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).args(["bench", "cochlea", "--quick", "--out", "out"]).output().unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let csv = std::fs::read_to_string(dir.path().join("out/table.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].starts_with("model,strategy,episodes,accuracy,acc_level_-55"), "{}", lines[0]);
    assert!(lines[0].contains(",acc_snr_20,acc_snr_clean,"), "the clean condition has its column: {}", lines[0]);
    // Two models × three strategies, 10 test sessions of 4 utterances each.
    assert_eq!(lines.len() - 1, 6, "{csv}");
    for row in &lines[1..] {
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f[2], "40", "{row}");
        let acc: f64 = f[3].parse().unwrap();
        assert!((0.0..=100.0).contains(&acc), "{row}");
    }
    let md = std::fs::read_to_string(dir.path().join("out/table.md")).unwrap();
    assert!(
        md.contains("## tflite_micro_speech")
            && md.contains("## keyword_spotting_mobilenetv2")
            && md.contains("L2's table")
    );
    assert_eq!(md.matches("| L1 | ").count(), 4, "L1's row and its paired row per model:\n{md}");
    assert!(md.contains("Paired differences") && md.contains("consolidated after"), "{md}");
    assert_eq!(md.matches("L2's cumulative pseudo-regret over training:").count(), 2, "{md}");
    for f in ["accuracy.png", "regret.png"] {
        let png = std::fs::read(dir.path().join("out").join(f)).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{f}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("out/results.json")).unwrap()).unwrap();
    assert_eq!(json["runs"].as_array().unwrap().len(), 2);
}

#[test]
fn bench_laps_over_a_network_that_loses_everything_falls_back_to_l3() {
    let dir = tempfile::tempdir().unwrap();
    let o = atid(dir.path()).args(["bench", "laps", "--quick", "--out", "out", "--net", "rtt=nine"]).output().unwrap();
    assert!(!o.status.success());
    assert!(text(&o).1.contains("network profile `rtt=nine`: `nine` is not a number"), "{}", text(&o).1);
    let o = atid(dir.path())
        .args(["bench", "laps", "--quick", "--out", "out", "--net", "rtt=150,jitter=50,loss=1"])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let csv = std::fs::read_to_string(dir.path().join("out/table.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 12);
    for r in &rows {
        let sensing = r[0];
        let l3 = rows.iter().find(|x| x[0] == sensing && x[1] == "L3").unwrap();
        match r[1] {
            // Every answer lost: L4 alone decides nothing, L3-L4 is L3's own answer.
            "L4" => assert_eq!(&r[2..5], &["0.0", "0.0", "0.0"], "{r:?}"),
            "L3-L4" => assert_eq!(&r[2..5], &l3[2..5], "{r:?}"),
            _ => {}
        }
    }
    let md = std::fs::read_to_string(dir.path().join("out/table.md")).unwrap();
    assert!(md.contains("L4 over a simulated network (rtt=150,jitter=50,loss=1,bw=0"), "{md}");
    assert!(md.contains("| AE-L4 | 6.00 | 0.0 | 100.0 |"), "{md}");
}

/// The cochlea inside `atid serve`: live capture through cpal from a real ALSA capture device —
/// a `file` PCM that plays a recording into the capture path (no sound card here) — on the wall
/// clock, on its own loop thread beside the camera's; it spots the one "yes" it hears.
#[test]
fn serve_captures_through_alsa_and_spots_the_keyword() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(ati_e2e::repo().join("data/audio/tflm_yes_1000ms.wav")).unwrap();
    // After its canonical 44-byte header: 16 kHz mono 16-bit samples, peaking near full scale.
    let yes: Vec<i16> = bytes[44..].chunks_exact(2).map(|b| i16::from_le_bytes([b[0], b[1]])).collect();
    // A quiet room (white noise at about -60 dBFS) with the word, 10 dB down, at 2 s.
    let mut rng = 1u64;
    let mut noise = || {
        rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((rng >> 33) as i64 % 61 - 30) as i16
    };
    let mut raw = std::fs::File::create(dir.path().join("input.raw")).unwrap();
    for i in 0..16_000 * 8 {
        let j = i - 32_000;
        let v =
            noise() as i32 + if (0..yes.len() as i64).contains(&j) { i32::from(yes[j as usize]) * 3 / 10 } else { 0 };
        raw.write_all(&(v.clamp(-32768, 32767) as i16).to_le_bytes()).unwrap();
    }
    drop(raw);
    let rc = format!(
        "pcm.filecap {{ type file slave.pcm \"null\" file \"/dev/null\" infile \"{}\" format \"raw\" }}\n\
         pcm.testmic {{ type plug slave {{ pcm \"filecap\" format S16_LE rate 16000 channels 1 }} hint {{ show on \
             description \"file-backed test microphone\" }} }}\n\
         pcm.!default {{ type hw card 99 }}\n",
        dir.path().join("input.raw").display()
    );
    std::fs::write(dir.path().join(".asoundrc"), rc).unwrap();
    // The file device is not paced by a clock (it delivers as fast as it is read), so the capture
    // makes it wait for the loop; a real microphone keeps the default (drop what is 0.5 s late).
    let cfg = text(&atid(dir.path()).arg("config").output().unwrap()).0;
    let line = cfg
        .lines()
        .find(|l| l.starts_with("source = { kind = \"scenario\""))
        .expect("the cochlea's source line")
        .to_string();
    let live = r#"source = { kind = "cpal", device = "file-backed test microphone", block_when_behind = true }"#;
    std::fs::write(dir.path().join("mic.toml"), cfg.replace(&line, live)).unwrap();
    let o = atid(dir.path())
        .args(["--config", "mic.toml", "serve", "--duration", "6", "--grpc", "", "--http", ""])
        .env("HOME", dir.path())
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(err.contains("backend=\"cpal\""), "the cochlea captures live: {err}");
    assert!(err.contains("modalities=cochlea"), "the cochlea has a loop thread of its own: {err}");
    let detected: Vec<&str> = err.lines().filter(|l| l.contains("detected") && l.contains("cochlea")).collect();
    assert!(detected.len() == 1 && detected[0].contains("label=yes"), "one `yes` heard: {detected:?}\n{err}");
    // `--mic DEVICE` switches the cochlea to live capture; a microphone that is not there is a
    // clear error at start, naming the modality.
    let o = atid(dir.path())
        .args(["serve", "--duration", "1", "--grpc", "", "--http", "", "--mic", "no-such-microphone"])
        .env("HOME", dir.path())
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("modality `cochlea`") && err.contains("no usable audio input device named `no-such-microphone`"),
        "{err}"
    );
    assert_eq!(err.matches("no usable audio input device").count(), 1, "the cause is said once: {err}");
}

/// On the simulated clock the whole run replays: two runs of the embedded default (camera, IMU
/// and cochlea, each at its own rate on one scheduler) log the same decisions — times, contexts,
/// arms, propensities, rewards and settings — in fresh stores.
#[test]
fn sim_time_runs_replay_decision_for_decision() {
    let dump = |dir: &std::path::Path| -> String {
        let o =
            atid(dir).args(["serve", "--sim-time", "--duration", "12", "--grpc", "", "--http", ""]).output().unwrap();
        assert!(o.status.success(), "{}", text(&o).1);
        let script = "import sqlite3,sys\nc=sqlite3.connect(sys.argv[1])\nfor r in c.execute('select \
            modality,t_ns,context,arm,propensity,reward,setting,clamped from decisions order by modality,t_ns'): \
            print(r)";
        let o = std::process::Command::new(ati_e2e::python())
            .args(["-c", script])
            .arg(dir.join("atid.db"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o).1);
        text(&o).0
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (da, db) = (dump(a.path()), dump(b.path()));
    for m in ["'camera'", "'imu'", "'cochlea'"] {
        assert!(da.lines().filter(|l| l.contains(m)).count() >= 4, "{m} decisions in:\n{da}");
    }
    assert!(da.lines().any(|l| !l.contains("None")), "rewarded decisions are compared too");
    assert_eq!(da, db, "two simulated runs differ");
}

/// A loop thread that panics (a scripted fault) stops `atid serve` with a non-zero exit, the panic
/// in the log, and the run recorded as failed; the decisions logged before it are kept.
#[test]
fn a_panicking_loop_exits_nonzero_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = text(&atid(dir.path()).arg("config").output().unwrap()).0;
    let line = cfg
        .lines()
        .find(|l| l.starts_with("source = { kind = \"scenario\""))
        .expect("the cochlea's source line")
        .to_string();
    std::fs::write(
        dir.path().join("fault.toml"),
        cfg.replace(&line, r#"source = { kind = "scripted", rate_hz = 100.0, panic_at_tick = 700 }"#),
    )
    .unwrap();
    let o = atid(dir.path())
        .args(["--config", "fault.toml", "serve", "--sim-time", "--duration", "20", "--grpc", "", "--http", ""])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(!o.status.success(), "{out}\n{err}");
    assert!(err.contains("a loop thread panicked") && err.contains("scripted fault: panic_at_tick = 700"), "{err}");
    assert!(err.contains("loop thread `atid-loop-0` panicked"), "the error names the thread: {err}");
    let runs = text(&atid(dir.path()).arg("runs").output().unwrap()).0;
    assert!(runs.contains("\"failed\""), "{runs}");
    // 7 s of simulated time ran before the fault: the camera's two finished laps were logged.
    let o = atid(dir.path()).arg("ope").output().unwrap();
    let v: serde_json::Value = serde_json::from_str(&text(&o).0).unwrap();
    assert!(v["n"].as_u64().unwrap() >= 2, "{v}");
}

#[test]
fn a_corrupt_store_is_one_clear_error_said_once() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("corrupt.db");
    std::fs::write(&db, "not a database ".repeat(40)).unwrap();
    let o = atid(dir.path()).arg("--db").arg(&db).args(["serve", "--duration", "1"]).output().unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains(&format!("cannot open store {}", db.display())), "{err}");
    assert_eq!(err.matches("file is not a database").count(), 1, "the cause once: {err}");
    assert_eq!(std::fs::read(&db).unwrap(), "not a database ".repeat(40).into_bytes(), "the file is left as it was");
}

#[test]
fn a_configured_token_never_reaches_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let secret = "configured-secret-4c1d";
    let o = atid(dir.path())
        .env("RUST_LOG", "debug")
        .env("ATI_TOKEN", secret)
        .args(["serve", "--duration", "2", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"])
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("dashboard: http://") && !out.contains(secret) && !err.contains(secret), "{err}");
}

#[test]
fn a_store_from_a_newer_atid_is_refused_by_name_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("atid.db");
    let o = serve_once(dir.path());
    assert!(o.status.success(), "{:?}", text(&o));
    let script = "import sqlite3,sys; c=sqlite3.connect(sys.argv[1]); c.execute(\"insert into _sqlx_migrations \
        (version, description, installed_on, success, checksum, execution_time) values (9999, 'future', '2030-01-01', \
        1, x'00', 1)\"); c.commit()";
    assert!(std::process::Command::new(ati_e2e::python()).args(["-c", script]).arg(&db).status().unwrap().success());
    let before = std::fs::read(&db).unwrap();
    let o = serve_once(dir.path());
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("has schema version 9999, written by a newer atid (this one knows up to 2)"), "{err}");
    assert_eq!(std::fs::read(&db).unwrap(), before, "the newer store is not touched");
}

/// Another connection holding the store's write lock: `atid` waits out the 5 s busy timeout and
/// then names the file and the likely cause; the store is intact and opens once the lock is gone.
#[test]
fn a_store_locked_by_another_connection_is_named_and_left_intact() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("atid.db");
    let o = serve_once(dir.path());
    assert!(o.status.success(), "{:?}", text(&o));
    let mut holder = hold_write_lock(&db);
    let o = serve_once(dir.path());
    let (_, err) = text(&o);
    assert!(!o.status.success());
    // The default store is `atid.db` in the working directory.
    assert!(err.contains("store atid.db is locked by another connection") && err.contains("another atid"), "{err}");
    drop(holder.stdin.take());
    assert!(holder.wait().unwrap().success());
    let o = serve_once(dir.path());
    assert!(o.status.success(), "the store opens once the lock is released: {:?}", text(&o));
}

/// `atid serve` in `dir` for no time and without listeners: it opens the store, starts and stops.
fn serve_once(dir: &std::path::Path) -> std::process::Output {
    atid(dir).args(["serve", "--duration", "0", "--grpc", "", "--http", ""]).output().expect("run atid serve")
}

/// A Python process holding SQLite's write lock on `db` (BEGIN EXCLUSIVE) until its stdin closes;
/// returned once the lock is held.
fn hold_write_lock(db: &std::path::Path) -> std::process::Child {
    let script = "import sqlite3,sys; c=sqlite3.connect(sys.argv[1], isolation_level=None); c.execute('BEGIN \
        EXCLUSIVE'); print('locked', flush=True); sys.stdin.read(); c.execute('COMMIT')";
    let mut holder = std::process::Command::new(ati_e2e::python())
        .args(["-c", script])
        .arg(db)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn the lock holder");
    let mut line = String::new();
    let out = holder.stdout.take().expect("its stdout");
    std::io::BufRead::read_line(&mut std::io::BufReader::new(out), &mut line).expect("read its line");
    assert_eq!(line.trim(), "locked", "the lock holder did not take the lock");
    holder
}

/// `atid serve` (simulated time) in `dir` through one store outage: `fault` makes the store
/// unwritable, `heal` undoes it. The loops go on, `/healthz` and `/metrics` say degraded, the
/// decisions are held and written once it heals (none dropped), and every decision the metrics
/// counted as written is in the store after a clean stop.
fn through_a_store_outage(dir: &std::path::Path, fault: impl FnOnce(), heal: impl FnOnce()) {
    let wait = |what: &str, done: &dyn Fn(&str) -> bool, d: &ati_e2e::Daemon| {
        let until = std::time::Instant::now() + std::time::Duration::from_secs(30);
        loop {
            let h = http_get(&d.http, "/healthz", "tok");
            if done(&h) {
                return h;
            }
            assert!(std::time::Instant::now() < until, "{what} within 30 s; /healthz: {h}");
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
    };
    let mut d = ati_e2e::Daemon::start(dir, "tok", &["--sim-time"]);
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert_eq!(http_get(&d.http, "/healthz", "tok"), "ok\n");
    fault();
    let degraded = wait("degraded", &|h| h.starts_with("degraded:"), &d);
    assert!(degraded.starts_with("degraded: the store cannot be written;"), "{degraded}");
    let m = http_get(&d.http, "/metrics", "tok");
    assert!(m.contains("atid_store_writable 0") && !m.contains("atid_store_write_errors_total 0"), "{m}");
    let frames_during = metric(&m, "atid_frames_total{modality=\"camera\"}").expect("camera frames");
    std::thread::sleep(std::time::Duration::from_millis(500));
    let frames_later =
        metric(&http_get(&d.http, "/metrics", "tok"), "atid_frames_total{modality=\"camera\"}").expect("camera frames");
    assert!(frames_later > frames_during, "the camera loop goes on while the store cannot be written");
    heal();
    wait("writable again", &|h| h == "ok\n", &d);
    let m = http_get(&d.http, "/metrics", "tok");
    assert!(m.contains("atid_store_writable 1") && m.contains("atid_decisions_dropped_total 0"), "{m}");
    let logged = metric(&m, "atid_decisions_logged_total").expect("decisions logged") as u64;
    assert!(d.stop(), "SIGTERM exits 0");
    // Every decision the metrics counted as written is in the store, and the final flush added the rest.
    let count = "import sqlite3,sys; print(sqlite3.connect(sys.argv[1]).execute('select count(*) from \
        decisions').fetchone()[0])";
    let o = std::process::Command::new(ati_e2e::python())
        .args(["-c", count])
        .arg(dir.join("atid.db"))
        .output()
        .expect("run python");
    let stored: u64 = text(&o).0.trim().parse().unwrap_or_else(|_| panic!("{}", text(&o).1));
    assert!(stored >= logged, "{stored} decisions stored, {logged} counted as written");
}

/// The store locked by another connection while `atid serve` runs (#17's degraded mode). A batch
/// waits out the 5 s busy timeout, then the writer reports the outage.
#[test]
fn decisions_are_held_while_the_store_is_locked_and_written_after() {
    let dir = tempfile::tempdir().unwrap();
    let holder = std::cell::RefCell::new(None);
    through_a_store_outage(
        dir.path(),
        || *holder.borrow_mut() = Some(hold_write_lock(&dir.path().join("atid.db"))),
        || {
            let mut h = holder.borrow_mut().take().unwrap();
            drop(h.stdin.take());
            assert!(h.wait().unwrap().success());
        },
    );
}

/// The store's disk full while `atid serve` runs (#17's store faults): the store on an 8 MiB tmpfs,
/// a filler file taking the rest until ENOSPC, then removed.
#[test]
fn decisions_are_held_while_the_disk_is_full_and_written_after() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let Some(disk) = SmallDisk::mount(&dir.path().join("small"), "8m") else { return };
    let filler = disk.0.join("filler");
    through_a_store_outage(
        &disk.0,
        || {
            let mut f = std::fs::File::create(&filler).unwrap();
            let chunk = vec![0u8; 64 << 10];
            let e = loop {
                if let Err(e) = f.write_all(&chunk).and_then(|_| f.sync_data()) {
                    break e;
                }
            };
            assert_eq!(e.raw_os_error(), Some(28), "the filler stops at ENOSPC: {e}");
        },
        || std::fs::remove_file(&filler).unwrap(),
    );
}

/// A store on a read-only filesystem (a tmpfs remounted read-only: read-only even for root, which
/// a file's mode is not): `atid serve` is refused at start with the store's name and SQLite's
/// reason, and the file is left as it was.
#[test]
fn a_store_on_a_read_only_filesystem_is_refused_by_name_and_left_intact() {
    let dir = tempfile::tempdir().unwrap();
    let Some(disk) = SmallDisk::mount(&dir.path().join("ro"), "8m") else { return };
    let o = serve_once(&disk.0);
    assert!(o.status.success(), "{}", text(&o).1);
    let db = disk.0.join("atid.db");
    let before = std::fs::read(&db).unwrap();
    let r = std::process::Command::new("mount").args(["-o", "remount,ro"]).arg(&disk.0).output().unwrap();
    assert!(r.status.success(), "remount read-only: {}", text(&r).1);
    let o = serve_once(&disk.0);
    let err = text(&o).1;
    assert!(!o.status.success(), "serving on a read-only store must fail: {err}");
    assert!(
        err.contains(&format!(
            "store atid.db cannot be written: its folder {} is read-only (Read-only file system",
            disk.0.display()
        )),
        "{err}"
    );
    assert_eq!(std::fs::read(&db).unwrap(), before, "the store is untouched");
}
