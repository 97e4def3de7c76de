//! The Python peers compute what ATI computes: `atid bench peers` times them side by side, so a
//! port that drifted from ATI would make its ratios meaningless. Runs `peers.py` in the project's
//! .venv (`./dev setup`).

use std::path::{Path, PathBuf};

use ati_audio::dsp::{FRAME, NoiseSuppressor, apply_gain};
use ati_bench::peers::worker::Worker;
use ati_core::calibration::{Calibration, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use serde_json::{Value, json};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn worker(dir: &Path) -> Worker {
    let python = root().join(".venv/bin/python");
    assert!(python.exists(), "{} is missing: run ./dev setup", python.display());
    Worker::start(&python, &root().join("daemon/bench/peers/peers.py"), &dir.join("py.log"))
        .expect("the Python worker starts")
}

#[test]
fn the_python_rule_sets_what_l1_sets_over_the_whole_signal_range() {
    let dir = tempfile::tempdir().unwrap();
    let device = dir.path().join("sim-camera.toml");
    std::fs::write(&device, SIM_CAMERA).unwrap();
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).unwrap();
    let env = reflex.envelope();
    // Every decade of light, still to violent motion, and the declared ranges' ends.
    let mut raw = Vec::new();
    for lux in [0.0, 0.05, 0.3, 1.0, 3.0, 12.0, 40.0, 95.0, 150.0, 800.0, 5000.0, 200000.0] {
        for (acc, gyro) in [(0.0, 0.0), (0.2, 0.05), (1.4, 0.4), (5.0, 1.5), (9.0, 3.0), (40.0, 12.0), (160.0, 35.0)] {
            raw.push([lux, acc, gyro]);
        }
    }
    let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, Strategy::EPSILON_GREEDY, 1).unwrap();
    l2.bandit.set_mode(Mode::Infer);
    let ati: Vec<Vec<u64>> = raw
        .iter()
        .map(|r| {
            let rd = env.readings_named(&[("lux", r[0]), ("acc", r[1]), ("gyro", r[2])]).unwrap();
            l2.decide(&reflex, &rd, None)
                .enforcement
                .enforced
                .setting()
                .indices()
                .iter()
                .map(|&i| u64::from(i))
                .collect()
        })
        .collect();
    let mut w = worker(dir.path());
    let peer = w.setup("l1_l2_decision", json!({"device": device, "readings": raw})).unwrap().unwrap();
    let peer: Vec<Vec<u64>> = peer
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect())
        .collect();
    for ((r, a), p) in raw.iter().zip(&ati).zip(&peer) {
        assert_eq!(a, p, "readings {r:?}: ATI sets {a:?}, the Python port {p:?}");
    }
    assert_eq!(peer.len(), raw.len());
    let t = w.run(2).unwrap();
    assert!(t.len() == 2 && t.iter().all(|v| *v > 0.0), "{t:?}");
}

#[test]
fn the_numpy_suppressor_filters_like_atis() {
    let dir = tempfile::tempdir().unwrap();
    let wav = root().join("data/audio/tflm_yes_1000ms.wav");
    let pcm: Vec<i16> = hound::WavReader::open(&wav).unwrap().samples::<i16>().map(Result::unwrap).collect();
    let path = dir.path().join("yes.s16le");
    std::fs::write(&path, pcm.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    for level in [0usize, 3] {
        let check_samples = 40 * FRAME;
        let mut ns = NoiseSuppressor::new(level);
        let mut sum = 0.0f64;
        for f in pcm.chunks_exact(FRAME).take(40) {
            let mut x: Vec<f32> = f.iter().map(|&s| f32::from(s) / 32768.0).collect();
            apply_gain(&mut x, 6.0);
            ns.process(&mut x, &mut []);
            sum += x.iter().map(|v| f64::from(*v)).sum::<f64>();
        }
        let mut w = worker(dir.path());
        let peer = w
            .setup(
                "audio_gain_ns",
                json!({"pcm": path, "level": level, "gain_db": 6.0, "check_samples": check_samples}),
            )
            .unwrap()
            .unwrap();
        let peer = peer.as_f64().unwrap();
        let scale: f64 = pcm.iter().take(check_samples).map(|s| f64::from(*s).abs() / 32768.0).sum();
        assert!((peer - sum).abs() <= 1e-4 * scale, "level {level}: ATI Σ {sum}, numpy Σ {peer} (Σ|x| {scale})");
    }
}

#[test]
fn a_peer_that_cannot_run_is_an_answer_not_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = worker(dir.path());
    let e = w.setup("no_such_stage", Value::Null).unwrap().unwrap_err();
    assert!(e.contains("no_such_stage"), "{e}");
    // The worker goes on serving.
    assert!(w.versions().unwrap()["python"].is_string());
}
