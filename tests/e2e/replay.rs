//! Record → replay through the real binary: a run recorded with `serve --record` replays to the
//! same decisions; two replays of the committed recording (`tests/data/recording`) give
//! byte-identical traces and decision logs; another L2 table shows in the comparison; a truncated
//! or corrupt recording is refused by file and offset with nothing stored.

use std::path::{Path, PathBuf};

use ati_e2e::{SmallDisk, atid, python, repo, text};
use serde_json::Value;

/// A copy of the committed recording in `dir` (a replay writes beside it).
fn committed_copy(dir: &Path) -> PathBuf {
    let to = dir.join("recording");
    std::fs::create_dir_all(to.join("devices")).expect("test setup");
    let from = repo().join("tests/data/recording");
    for e in walk(&from) {
        let rel = e.strip_prefix(&from).expect("test setup");
        if rel.starts_with("replay") {
            continue;
        }
        std::fs::copy(&e, to.join(rel)).expect("test setup");
    }
    to
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(d).expect("test setup") {
        let p = e.expect("test setup").path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}

/// `atid [pre…] replay DIR --out OUT`; panics unless it succeeds; the comparison's modalities.
fn replay(cwd: &Path, pre: &[&str], rec: &Path, out: &Path) -> Vec<Value> {
    let o = atid(cwd).args(pre).arg("replay").arg(rec).arg("--out").arg(out).output().expect("test setup");
    let (so, se) = text(&o);
    assert!(o.status.success(), "{so}\n{se}");
    assert!(so.contains("| modality |"), "{so}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(out.join("comparison.json")).expect("test setup"))
        .expect("test setup");
    v["modalities"].as_array().expect("test setup").clone()
}

fn by_name<'a>(ms: &'a [Value], name: &str) -> &'a Value {
    ms.iter().find(|m| m["modality"] == name).unwrap_or_else(|| panic!("{name} not in {ms:?}"))
}

/// Every decision row of a store, without its ids (one line each).
fn decisions(db: &Path) -> String {
    let o = std::process::Command::new(python())
        .args([
            "-c",
            "import sqlite3,sys; c=sqlite3.connect(sys.argv[1]); [print(r) for r in c.execute('SELECT t_ns, \
            modality, context, arm, propensity, reward, setting, clamped FROM decisions ORDER BY modality, t_ns, id')]",
        ])
        .arg(db)
        .output()
        .expect("test setup");
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    out
}

fn runs(db: &Path) -> String {
    let o = std::process::Command::new(python())
        .args([
            "-c",
            "import sqlite3,sys; c=sqlite3.connect(sys.argv[1]); [print(r) for r in c.execute('SELECT id, \
            kind FROM runs ORDER BY id')]",
        ])
        .arg(db)
        .output()
        .expect("test setup");
    text(&o).0
}

#[test]
fn a_recorded_run_replays_to_the_decisions_it_made() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let rrd = dir.path().join("replay.rrd");
    // The embedded default: simulated camera, IMU and cochlea, 2 s of simulated time.
    // The embedded default, with a configured token (which the recording must not keep).
    let default = text(&atid(dir.path()).arg("config").output().unwrap()).0;
    let with_token = default.replacen("token = \"\"", "token = \"the-operators-secret\"", 1);
    assert_ne!(default, with_token);
    std::fs::write(dir.path().join("atid.toml"), with_token).unwrap();
    let o = atid(dir.path())
        .args(["--config", "atid.toml", "serve", "--sim-time", "--duration", "2", "--grpc", "", "--http", ""])
        .arg("--record")
        .arg(&rec)
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    for f in [
        "manifest.json",
        "config.toml",
        "start.db",
        "camera.atirec",
        "imu.atirec",
        "cochlea.atirec",
        "devices/camera.toml",
    ] {
        assert!(rec.join(f).exists(), "{f} missing from the recording");
    }
    let config = std::fs::read_to_string(rec.join("config.toml")).unwrap();
    assert!(!config.contains("the-operators-secret"), "the token was written into the recording:\n{config}");
    let out_dir = dir.path().join("replayed");
    let ms = replay(dir.path(), &[], &rec, &out_dir);
    assert_eq!(ms.len(), 3);
    for m in &ms {
        // 2 s: 60 camera and IMU ticks, 200 cochlea ticks, every one decided the same way.
        let want = if m["modality"] == "cochlea" { 200 } else { 60 };
        assert_eq!((m["ticks_recorded"].as_u64(), m["ticks_replayed"].as_u64()), (Some(want), Some(want)), "{m}");
        assert_eq!(m["setting_differs"], 0, "{m}");
        assert_eq!(m["identical"], true, "{m}");
    }
    assert!(by_name(&ms, "camera")["l3_compared"].as_u64().unwrap() >= 19, "L3 ran on every third frame");
    assert!(by_name(&ms, "cochlea")["episodes_replayed"].as_u64().unwrap() >= 1);
    // On the simulated clock both traces are the same bytes.
    for m in ["camera", "imu", "cochlea"] {
        let f = format!("{m}.trace.jsonl");
        assert_eq!(std::fs::read(rec.join(&f)).unwrap(), std::fs::read(out_dir.join(&f)).unwrap(), "{f}");
    }
    // The replay went into a copy of the recorded store, not into the live one.
    assert!(runs(&out_dir.join("replay.db")).contains("'replay'"));
    assert!(!runs(&dir.path().join("atid.db")).contains("'replay'"));
    // A replay can be watched in Rerun like a live run.
    let o = atid(dir.path())
        .arg("replay")
        .arg(&rec)
        .arg("--out")
        .arg(dir.path().join("again"))
        .arg("--save")
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    let rerun = python().with_file_name("rerun");
    let cli = |args: &[&str]| {
        let o = std::process::Command::new(&rerun)
            .args(args)
            .arg(&rrd)
            .env("RERUN_ANALYTICS", "0")
            .output()
            .expect("rerun CLI (./dev setup installs rerun-sdk)");
        assert!(o.status.success(), "rerun {args:?}: {:?}", text(&o));
        let (out, err) = text(&o);
        out + &err
    };
    cli(&["rrd", "verify"]);
    // The same entities as a live run: the frames, the IMU's orientation, the scalars.
    let stats = cli(&["rrd", "stats"]);
    for c in ["EncodedImage:blob", "Transform3D:quaternion", "Scalars:scalars"] {
        assert!(stats.contains(c), "{c} missing from the replay's rrd stats:\n{stats}");
    }
}

#[test]
fn the_committed_recording_replays_identically_twice() {
    let dir = tempfile::tempdir().unwrap();
    let rec = committed_copy(dir.path());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let ma = replay(dir.path(), &[], &rec, &a);
    let mb = replay(dir.path(), &[], &rec, &b);
    for m in ["camera", "imu", "cochlea"] {
        let f = format!("{m}.trace.jsonl");
        let (x, y) = (std::fs::read(a.join(&f)).unwrap(), std::fs::read(b.join(&f)).unwrap());
        assert!(!x.is_empty(), "{f} is empty");
        assert_eq!(x, y, "{f} differs between two replays");
        // This version still decides what the recorded version decided.
        assert_eq!(by_name(&ma, m)["identical"], true, "{m}: {}", by_name(&ma, m));
    }
    assert_eq!(ma, mb);
    let (da, db) = (decisions(&a.join("replay.db")), decisions(&b.join("replay.db")));
    assert!(da.lines().count() >= 3, "{da}");
    assert_eq!(da, db, "the decision logs of two replays differ");
}

#[test]
fn another_l2_table_shows_in_the_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let rec = committed_copy(dir.path());
    // The camera in infer mode on a table that consolidates arm 8 in every context.
    let cfg =
        std::fs::read_to_string(rec.join("config.toml")).unwrap().replacen("mode = \"learn\"", "mode = \"infer\"", 1);
    std::fs::write(rec.join("infer.toml"), cfg).unwrap();
    let entry = serde_json::json!({ "arm": 8, "value": 1.0, "visits": 10, "consolidated_at": 0 });
    let table = serde_json::json!({ "contexts": 25, "arms": 9, "entries": vec![entry; 25] });
    std::fs::write(dir.path().join("table.json"), table.to_string()).unwrap();
    let db = dir.path().join("other.db");
    std::fs::copy(rec.join("start.db"), &db).unwrap();
    let o = atid(dir.path())
        .arg("--db")
        .arg(&db)
        .args(["table", "import", "--modality", "camera", "--file", "table.json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{:?}", text(&o));
    let out = dir.path().join("other");
    let ms = replay(
        dir.path(),
        &["--db", db.to_str().unwrap(), "--config", rec.join("infer.toml").to_str().unwrap()],
        &rec,
        &out,
    );
    let cam = by_name(&ms, "camera");
    assert_eq!(cam["identical"], false, "{cam}");
    assert!(cam["setting_differs"].as_u64().unwrap() > 0, "{cam}");
    assert!(!cam["first_differences"].as_array().unwrap().is_empty());
    // The frames are the recorded ones: L3 sees the same images whatever the camera would have set.
    assert_eq!(cam["l3_label_differs"], 0, "{cam}");
    // The other modalities kept the recorded config and store: unchanged.
    for m in ["imu", "cochlea"] {
        assert_eq!(by_name(&ms, m)["identical"], true, "{m}");
    }
    let md = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    assert!(md.contains("First differing ticks of `camera`"), "{md}");
}

#[test]
fn a_truncated_or_corrupt_recording_is_refused_by_file_and_offset_and_nothing_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let rec = committed_copy(dir.path());
    let cam = rec.join("camera.atirec");
    let full = std::fs::read(&cam).unwrap();
    let db = dir.path().join("untouched.db");
    let refused = |what: &str| -> String {
        let o = atid(dir.path()).arg("--db").arg(&db).arg("replay").arg(&rec).output().unwrap();
        let (out, err) = text(&o);
        assert!(!o.status.success(), "{what}: accepted\n{out}");
        assert!(err.contains(&cam.display().to_string()) && err.contains("at byte "), "{what}: {err}");
        assert!(!db.exists(), "{what}: the store was created");
        assert!(!rec.join("replay").exists(), "{what}: a replay was written");
        err
    };
    std::fs::write(&cam, &full[..full.len() - 1000]).unwrap();
    assert!(refused("truncated").contains("truncated"));
    let mut flipped = full.clone();
    let n = flipped.len();
    flipped[n / 2] ^= 0x10;
    std::fs::write(&cam, &flipped).unwrap();
    assert!(refused("flipped").contains("checksum mismatch"));
    // Not a recording at all.
    std::fs::write(&cam, b"hello").unwrap();
    assert!(refused("garbage").contains("not an ATI recording"));
    std::fs::write(&cam, &full).unwrap();
    std::fs::remove_file(rec.join("manifest.json")).unwrap();
    let o = atid(dir.path()).arg("--db").arg(&db).arg("replay").arg(&rec).output().unwrap();
    let (_, err) = text(&o);
    assert!(!o.status.success() && err.contains("manifest.json") && err.contains("is") && !db.exists(), "{err}");
}

#[test]
fn a_recording_that_fills_its_disk_fails_the_run_and_loses_no_decision() {
    let dir = tempfile::tempdir().unwrap();
    // 4 MiB: the camera's frames (230 kB each, ten a second) fill it within two seconds.
    let Some(disk) = SmallDisk::mount(&dir.path().join("small"), "4m") else { return };
    let o = atid(dir.path())
        .args(["serve", "--sim-time", "--duration", "10", "--grpc", "", "--http", ""])
        .arg("--record")
        .arg(disk.0.join("rec"))
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(!o.status.success(), "a recording that could not be written ended well:\n{out}\n{err}");
    assert!(err.contains("the recording failed") && err.contains("os error 28"), "{err}");
    // The loop went on unrecorded: ten seconds of decisions are in the store, and the run says failed.
    let q = "import sqlite3,sys; c=sqlite3.connect(sys.argv[1]); print(c.execute('SELECT status FROM \
        runs').fetchall(), c.execute('SELECT modality, COUNT(*) FROM decisions GROUP BY modality ORDER BY \
        modality').fetchall())";
    let o = std::process::Command::new(python()).args(["-c", q]).arg(dir.path().join("atid.db")).output().unwrap();
    let (got, _) = text(&o);
    assert_eq!(got.trim(), "[('failed',)] [('camera', 4), ('cochlea', 7), ('imu', 10)]", "{got}");
}
