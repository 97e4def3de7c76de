//! `atid bench peers` end to end, in a smoke configuration (one round, tiny samples): every stage
//! gets a figure from ATI and from its installed peer, the peers compute what ATI computes, and
//! Decide is served by both the daemon and the grpcio server, L4 by ati-l4's service and MLServer. Figures from a debug
//! build mean
//! nothing; the report says so.

use ati_e2e::{atid, python, repo, text};
use serde_json::Value;

#[test]
fn the_peer_table_has_every_stage_measured_on_both_sides() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bench");
    let root = repo();
    let o = atid(dir.path())
        .args([
            "bench",
            "peers",
            "--rounds",
            "1",
            "--samples",
            "2",
            "--seconds",
            "0.3",
            "--rss-seconds",
            "2",
            "--rate",
            "300",
            "--no-curves",
        ])
        .arg("--root")
        .arg(&root)
        // Relative, as the default is: MLServer starts in a folder under it.
        .arg("--out")
        .arg("bench")
        .arg("--python")
        .arg(python())
        .output()
        .expect("atid runs");
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "atid bench peers failed:\n{stdout}\n{stderr}");
    let md = std::fs::read_to_string(out.join("peers.md")).expect("peers.md");
    assert!(md.contains("debug — figures are not representative"), "{md}");
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("peers.json")).expect("peers.json")).expect("json");
    let rows = json["rows"].as_array().expect("rows");
    let find = |stage: &str| {
        rows.iter()
            .find(|r| r["stage"].as_str().is_some_and(|s| s.starts_with(stage)))
            .unwrap_or_else(|| panic!("no row {stage:?} in {md}"))
    };
    for stage in [
        "L1 + L2 decision (ε-greedy",
        "QV 224×224",
        "QV 320×240",
        "L3 input",
        "L3: input",
        "frame loop",
        "one 10 ms frame",
        "one Madgwick update, 6-axis",
        "one Madgwick update, 9-axis",
        "Decide throughput",
        "Decide p99",
        "ModelInfer round trip",
        "ModelInfer throughput",
    ] {
        let r = find(stage);
        let (a, p) = (r["ati"].as_f64().unwrap_or(f64::NAN), r["peer"].as_f64().unwrap_or(f64::NAN));
        assert!(a > 0.0 && p > 0.0, "{stage}: ATI {a}, peer {p}: {r}");
    }
    // The ports compute what ATI computes.
    let outputs = |stage: &str| find(stage)["outputs"].as_str().unwrap_or("").to_string();
    assert!(outputs("L1 + L2 decision (ε-greedy").contains("equal on 64/64"), "{}", outputs("L1 + L2"));
    let top1 = outputs("L3: input");
    let classes: Vec<&str> = top1.split(|c: char| !c.is_ascii_digit()).filter(|s| !s.is_empty()).collect();
    assert!(classes.len() >= 3 && classes[1] == classes[2], "top-1 differs: {top1}");
    // TensorFlow is not installed by ./dev setup: the row says so instead of failing the run.
    let tf = find("TFLM front end");
    assert!(tf["ati"].as_f64().unwrap_or(0.0) > 0.0);
    assert!(tf["peer"].is_number() || tf["peer_name"].as_str().unwrap_or("").contains("unavailable"), "{tf}");
    // MLServer's model is the same TTA classifier: the same answer on the same photo.
    assert!(
        outputs("ModelInfer round trip").contains("the same label everywhere"),
        "{}",
        outputs("ModelInfer round trip")
    );
    let mem = find("atid serve RSS");
    assert!(mem["ati"].as_f64().unwrap_or(0.0) > 10.0, "{mem}");
    let csv = std::fs::read_to_string(out.join("peers.csv")).expect("peers.csv");
    assert_eq!(csv.lines().count(), rows.len() + 1);
}
