//! The in-process comparisons: each stage's ATI code and its Python peer, interleaved.

use std::hint::black_box;
use std::path::{Path, PathBuf};

use ati_audio::dsp::{FRAME, NoiseSuppressor, apply_gain};
use ati_audio::frontend::{Frontend, FrontendConfig};
use ati_camera::classifier::{self, Classifier, INPUT, View};
use ati_camera::device::SimCamera;
use ati_camera::photo::Frame;
use ati_camera::quality::{QvScratch, quality};
use ati_camera::scene::{load_scenes, short_labels};
use ati_camera::sensor::{Capture, SensorModel};
use ati_camera::track::{Light, Track, TrackConfig};
use ati_core::calibration::{Calibration, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use ati_core::{Metric, SensorControl};
use ati_imu::{Filter, FilterKind, G, Sample};
#[cfg(test)]
use nalgebra::UnitQuaternion;
use nalgebra::Vector3;
use serde_json::{Value, json};

use super::limits::{Machine, copy_ns};
use super::timing::{Spread, calibrate, sample};
use super::worker::Worker;
use super::{PeersError, PeersOptions, Row};

/// EfficientNet-Lite0's multiply-adds per 224×224 image: 407 M (the TensorFlow TPU repository's
/// EfficientNet-lite table), i.e. 0.814 GFLOP.
pub const EFFICIENTNET_LITE0_FLOP: f64 = 2.0 * 407e6;

/// Runs one comparison: ATI's samples and the peer's in alternating rounds.
struct Bench<'a> {
    opts: &'a PeersOptions,
    worker: &'a mut Worker,
}

/// ATI's spread and the peer's median (or why there is none).
struct Timed {
    ati: Spread,
    peer: Result<f64, String>,
    check: Option<Value>,
}

impl Bench<'_> {
    fn run<F: FnMut()>(&mut self, stage: &str, args: Value, mut ati: F) -> Result<Timed, PeersError> {
        let setup = self.worker.setup(stage, args)?;
        let n = calibrate(&mut ati);
        let (mut a, mut p) = (Vec::new(), Vec::new());
        for _ in 0..self.opts.rounds {
            a.extend(sample(&mut ati, n, self.opts.samples));
            if setup.is_ok() {
                p.extend(self.worker.run(self.opts.samples)?);
            }
        }
        Ok(match setup {
            Ok(check) => Timed { ati: Spread::of(&a), peer: Ok(Spread::of(&p).median), check: Some(check) },
            Err(e) => Timed { ati: Spread::of(&a), peer: Err(e), check: None },
        })
    }

    fn ati_only<F: FnMut()>(&mut self, mut ati: F) -> Spread {
        let n = calibrate(&mut ati);
        let mut a = Vec::new();
        for _ in 0..self.opts.rounds {
            a.extend(sample(&mut ati, n, self.opts.samples));
        }
        Spread::of(&a)
    }
}

fn row(group: &str, stage: &str, t: &Timed, peer: &str) -> Row {
    let r = ati_row(group, stage, t.ati);
    match &t.peer {
        Ok(v) => r.peer(peer, Some(*v)),
        Err(e) => r.peer(&format!("{peer} — unavailable: {e}"), None),
    }
}

fn ati_row(group: &str, stage: &str, s: Spread) -> Row {
    let mut r = Row::new(group, stage, "ns");
    (r.ati, r.ati_p10, r.ati_p90) = (s.median, s.p10, s.p90);
    r
}

fn io(p: &Path, e: std::io::Error) -> PeersError {
    PeersError::Io(format!("{}: {e}", p.display()))
}

/// The shared inputs, written where the worker can read them.
struct Inputs {
    device: PathBuf,
    frame: Frame,
    frame_path: PathBuf,
    small: Frame,
    small_path: PathBuf,
    capture: Capture,
    reading: (f64, f64, f64),
    pcm: Vec<i16>,
    pcm_path: PathBuf,
}

fn inputs(opts: &PeersOptions, labels: &[String]) -> Result<Inputs, PeersError> {
    let dir = opts.out.join("peers-inputs");
    std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
    let device = dir.join("sim-camera.toml");
    std::fs::write(&device, SIM_CAMERA).map_err(|e| io(&device, e))?;
    // A dark frame of a real photo through the sensor model, as the camera bench renders it.
    let model = SensorModel::PHONE;
    let scenes = load_scenes(&opts.root.join("data/scenes"), &short_labels(labels), 480)
        .map_err(|e| PeersError::Ati(e.to_string()))?;
    let scene = scenes.first().ok_or_else(|| PeersError::Ati("data/scenes has no scene".into()))?;
    let track = Track::new(TrackConfig::default(), model, 1, 320, 240);
    let lap = track.lap(Light::Dark, 3);
    let f = lap.frames[45];
    let capture = Capture { exposure_s: 1.0 / 40.0, iso: 2500.0 };
    let (layers, _) = track.layers(&lap, &f, &scene.photo, 320, 240, 1.0);
    let frame = model.render(layers, f.lux, capture, 1.0, 9);
    let mut small = Frame { width: 224, height: 224, rgb: Vec::with_capacity(224 * 224 * 3) };
    for y in 0..224 {
        small.rgb.extend_from_slice(&frame.rgb[y * 320 * 3..][..224 * 3]);
    }
    let (frame_path, small_path) = (dir.join("frame_320x240.rgb"), dir.join("frame_224x224.rgb"));
    std::fs::write(&frame_path, &frame.rgb).map_err(|e| io(&frame_path, e))?;
    std::fs::write(&small_path, &small.rgb).map_err(|e| io(&small_path, e))?;
    let wav = opts.root.join("data/audio/tflm_yes_1000ms.wav");
    let pcm: Vec<i16> = hound::WavReader::open(&wav)
        .map_err(|e| PeersError::Ati(format!("{}: {e}", wav.display())))?
        .samples::<i16>()
        .collect::<Result<_, _>>()
        .map_err(|e| PeersError::Ati(format!("{}: {e}", wav.display())))?;
    let pcm_path = dir.join("yes_1000ms.s16le");
    let bytes: Vec<u8> = pcm.iter().flat_map(|s| s.to_le_bytes()).collect();
    std::fs::write(&pcm_path, bytes).map_err(|e| io(&pcm_path, e))?;
    Ok(Inputs {
        device,
        frame,
        frame_path,
        small,
        small_path,
        capture,
        reading: (f.lux_reading, f.acc, f.gyro),
        pcm,
        pcm_path,
    })
}

fn frame_args(path: &Path, f: &Frame) -> Value {
    json!({"frame": path, "width": f.width, "height": f.height})
}

fn ati_err(e: impl std::fmt::Display) -> PeersError {
    PeersError::Ati(e.to_string())
}

/// Every in-process comparison, in the report's order.
pub fn compare_all(opts: &PeersOptions, worker: &mut Worker, machine: &Machine) -> Result<Vec<Row>, PeersError> {
    let mut b = Bench { opts, worker };
    let mut rows = Vec::new();
    let m = opts.root.join("models/efficientnet-lite0");
    let (model_path, labels_path) = (m.join("efficientnet_lite0.onnx"), m.join("imagenet_labels.txt"));
    let mut clf = Classifier::load(&model_path, &labels_path, 1).map_err(ati_err)?;
    let inp = inputs(opts, clf.labels())?;

    // ---- camera: L1 + L2
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).map_err(ati_err)?;
    let env = reflex.envelope();
    let raw: Vec<[f64; 3]> = (0..64)
        .map(|i| {
            let f = f64::from(i) / 64.0;
            [2.0 + 400.0 * f * f, 6.0 * f, 2.5 * (1.0 - f)]
        })
        .collect();
    let readings: Vec<_> = raw
        .iter()
        .map(|r| env.readings_named(&[("lux", r[0]), ("acc", r[1]), ("gyro", r[2])]))
        .collect::<Result<_, _>>()
        .map_err(ati_err)?;
    let primed = |strategy: Strategy| -> Result<Calibration, PeersError> {
        let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, strategy, 1).map_err(ati_err)?;
        for c in 0..l2.bandit.contexts() {
            for a in 0..l2.bandit.arms() {
                l2.bandit.update(c, a, f64::from(a) / f64::from(l2.bandit.arms())).map_err(ati_err)?;
            }
        }
        Ok(l2)
    };
    let mut l2 = primed(Strategy::EPSILON_GREEDY)?;
    l2.bandit.set_mode(Mode::Infer);
    let ati_settings: Vec<Vec<u16>> = readings
        .iter()
        .map(|r| l2.decide(&reflex, r, None).enforcement.enforced.setting().indices().to_vec())
        .collect();
    l2.bandit.set_mode(Mode::Learn);
    let mut i = 0usize;
    let t = b.run("l1_l2_decision", json!({"device": inp.device, "readings": raw}), || {
        i = (i + 1) & 63;
        black_box(l2.decide(&reflex, &readings[i], None));
    })?;
    let agree = t.check.as_ref().and_then(Value::as_array).map(|v| {
        let peer: Vec<Vec<u16>> = v
            .iter()
            .map(|s| {
                s.as_array()
                    .map(|s| s.iter().filter_map(|x| x.as_u64().map(|x| x as u16)).collect())
                    .unwrap_or_default()
            })
            .collect();
        (ati_settings.iter().zip(&peer).filter(|(a, p)| a == p).count(), peer.len())
    });
    let mut r = row(
        "camera",
        "L1 + L2 decision (ε-greedy, learn; 25 contexts × 9 arms)",
        &t,
        "the same rule in Python (floats, bisect)",
    );
    // The goal is relative to this machine: 1.5× one ln + exp pair, measured in the same run.
    let limit = 1.5 * machine.ln_exp_ns;
    let met = r.ati <= limit;
    r = r
        .goal(&format!("≤ 1.5× ln + exp ({limit:.0} ns)"), met)
        .outputs(agree.map_or("—".into(), |(same, n)| format!("L1 setting equal on {same}/{n} readings")));
    rows.push(r.note(
        "The Python port reads the same sim-camera.toml and implements the same maps, grid snapping, \
        envelope and ε-greedy choice; ATI also checks each reading against the envelope's declared ranges when the \
        readings are built, outside the timed call here (the port makes no such check).",
    ));
    let mut l2 = primed(Strategy::default())?;
    let s = b.ati_only(|| {
        i = (i + 1) & 63;
        black_box(l2.decide(&reflex, &readings[i], None));
    });
    rows.push(ati_row("camera", "L1 + L2 decision (LUCB, the default strategy)", s));
    // Where the decision's time goes: L1's rule (its log-log maps: an ln and an exp each, inside
    // their ranges) and L2's choice with L1's enforcement.
    let s = b.ati_only(|| {
        i = (i + 1) & 63;
        black_box(reflex.decide(&[], &[], &readings[i], None));
    });
    rows.push(ati_row("camera", "… of which L1 alone: baseline (T_safe, ISO maps) + enforce", s).note(format!(
        "One ln + exp pair costs {:.1} ns on this machine (dependent, measured in this run); the rule evaluates up to \
            five log-log maps per reading (T_acc, T_gyro, T_lux in the rule and again in the envelope, ISO_def), \
            fewer where a reading is outside a map's range.",
        machine.ln_exp_ns
    )));
    let baselines: Vec<_> = readings.iter().map(|r| reflex.baseline(r, None)).collect();
    let mut l2 = primed(Strategy::EPSILON_GREEDY)?;
    let s = b.ati_only(|| {
        i = (i + 1) & 63;
        let r = &readings[i];
        let ch = l2.bandit.select(l2.contexts.context(r));
        let p = baselines[i].offset(l2.arms.knobs(), l2.arms.offsets(ch.arm));
        black_box(env.enforce(&p, r, None));
    });
    rows.push(ati_row("camera", "… L2 select + L1 enforce, the baseline computed once per frame", s));

    // ---- camera: QV
    let model = SensorModel::PHONE;
    let mut scratch = QvScratch::default();
    for (name, f, path) in [("QV 224×224", &inp.small, &inp.small_path), ("QV 320×240", &inp.frame, &inp.frame_path)]
    {
        let t = b.run("qv", frame_args(path, f), || {
            black_box(quality(black_box(f), inp.capture, &model, &mut scratch));
        })?;
        let q = quality(f, inp.capture, &model, &mut scratch);
        let mut r =
            row("camera", name, &t, "OpenCV (cvtColor, Laplacian CV_64F, meanStdDev, inRange + countNonZero, mean)");
        let met = r.advantage.is_some_and(|a| a >= 10.0);
        let peer = t
            .check
            .as_ref()
            .and_then(Value::as_array)
            .map(|v| v.iter().filter_map(Value::as_f64).collect::<Vec<_>>())
            .unwrap_or_default();
        let outputs = format!(
            "ATI Laplacian var {:.1} (2×2-binned luma), linear mean {:.3} (0–1); OpenCV {:.1} (full-res gray), gray \
                mean {:.1} (0–255)",
            q.get(Metric::LaplacianVar).unwrap_or(f64::NAN),
            q.get(Metric::MeanLuminance).unwrap_or(f64::NAN),
            peer.first().copied().unwrap_or(f64::NAN),
            peer.get(2).copied().unwrap_or(f64::NAN)
        );
        r = r
            .bound(copy_ns(f.rgb.len(), opts.samples), "memcpy of the frame once")
            .goal("≥ 10× OpenCV", met)
            .outputs(outputs);
        if name.contains("224") {
            r = r.note(
                "ATI's QV is one pass that gives more than the peer computes: 2×2-binned luma, the Laplacian's \
                variance, saturation, the linear mean, Immerkær's noise σ, sharpness net of noise, SNR and lux (AVX2 \
                where the CPU has it). OpenCV makes five passes over the frame, each in optimised C++.",
            );
        }
        rows.push(r);
    }

    // ---- camera: L3
    let view = View::centre(inp.frame.width, inp.frame.height);
    let view_args = |threads: usize| {
        let mut a = frame_args(&inp.frame_path, &inp.frame);
        a["model"] = json!(model_path);
        a["threads"] = json!(threads);
        a["view"] = json!([view.x, view.y, view.side]);
        a["device"] = json!(inp.device);
        a["reading"] = json!([inp.reading.0, inp.reading.1, inp.reading.2]);
        a
    };
    let mut input = vec![0.0f32; 3 * INPUT * INPUT];
    let t = b.run("l3_preprocess", view_args(1), || classifier::preprocess(black_box(&inp.frame), view, &mut input))?;
    classifier::preprocess(&inp.frame, view, &mut input);
    let mean = input.iter().map(|v| f64::from(*v)).sum::<f64>() / input.len() as f64;
    let peer_mean = t.check.as_ref().and_then(Value::as_f64);
    let r = row(
        "camera",
        "L3 input: centre crop, antialiased resize to 224², normalise (CHW)",
        &t,
        "Pillow resize(BILINEAR, box) + numpy",
    )
    .bound(copy_ns(inp.frame.rgb.len(), opts.samples), "memcpy of the frame once")
    .outputs(format!("tensor mean ATI {mean:.5}, peer {}", peer_mean.map_or("—".into(), |m| format!("{m:.5}"))));
    let met = r.advantage.is_some_and(|a| a >= 20.0);
    let r = r.goal("≥ 20× Pillow", met);
    rows.push(r);
    let mut label = None;
    let t = b.run("l3", view_args(1), || {
        classifier::preprocess(&inp.frame, view, &mut input);
        label = clf.classify(&input, 1).ok().and_then(|p| p.first().map(|p| p.class));
    })?;
    let l3_ns = t.ati.median;
    let peer_label = t.check.as_ref().and_then(Value::as_u64);
    let r = row(
        "camera",
        "L3: input + EfficientNet-Lite0 (ONNX Runtime, 1 thread)",
        &t,
        "onnxruntime's Python API, 1 \
        thread, same model",
    )
    .bound(EFFICIENTNET_LITE0_FLOP / machine.sgemm_gflops, "407 M MACs at the sgemm rate")
    .outputs(format!(
        "top-1 class ATI {}, peer {}",
        label.map_or("—".into(), |l| l.to_string()),
        peer_label.map_or("—".into(), |l| l.to_string())
    ))
    .note(
        "Both sides run the same ONNX Runtime build (ATI loads the wheel's libonnxruntime.so through `ort`), so \
            this compares what wraps the session: tensor set-up, the call, reading the output.",
    );
    rows.push(r);

    // ---- camera: the frame loop
    let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, Strategy::default(), 1).map_err(ati_err)?;
    l2.bandit.set_mode(Mode::Infer);
    let mut cam = SimCamera::new(&[env]).map_err(ati_err)?;
    let (lux, acc, gyro) = inp.reading;
    let t = b.run("frame_loop", view_args(1), || {
        let Ok(r) = env.readings_named(&[("lux", lux), ("acc", acc), ("gyro", gyro)]) else { return };
        let d = l2.decide(&reflex, &r, None);
        let _ = cam.apply(d.enforcement.enforced);
        black_box(quality(&inp.frame, cam.capture(), &model, &mut scratch));
        classifier::preprocess(&inp.frame, view, &mut input);
        black_box(clf.classify(&input, 1).ok());
    })?;
    let over = t.ati.median / l3_ns - 1.0;
    let r = row(
        "camera",
        "frame loop: readings → L1/L2 → sensor → QV → L3 input → L3",
        &t,
        "the same steps in Python (the rule above, OpenCV QV, Pillow, onnxruntime)",
    )
    .bound(l3_ns, "L3 alone (row above)")
    .goal("≤ 3 % over L3", over <= 0.03)
    .outputs(format!("ATI's loop is {:+.1} % over its L3", 100.0 * over));
    rows.push(r);

    // ---- audio
    let frames: Vec<Vec<f32>> = inp
        .pcm
        .chunks_exact(FRAME)
        .map(|f| {
            let mut x = Vec::with_capacity(FRAME);
            ati_audio::dsp::to_f32(f, &mut x);
            x
        })
        .collect();
    let (level, gain_db) = (3usize, 6.0f32);
    let check_samples = 40 * FRAME;
    let mut ati_sum = 0.0f64;
    {
        let mut ns = NoiseSuppressor::new(level);
        for f in frames.iter().take(check_samples / FRAME) {
            let mut x = f.clone();
            apply_gain(&mut x, gain_db);
            ns.process(&mut x, &mut []);
            ati_sum += x.iter().map(|v| f64::from(*v)).sum::<f64>();
        }
    }
    let mut ns = NoiseSuppressor::new(level);
    let mut k = 0usize;
    let mut buf = vec![0.0f32; FRAME];
    let t = b.run(
        "audio_gain_ns",
        json!({"pcm": inp.pcm_path, "level": level, "gain_db": gain_db, "check_samples": check_samples}),
        || {
            k = (k + 1) % frames.len();
            buf.copy_from_slice(&frames[k]);
            apply_gain(&mut buf, gain_db);
            ns.process(&mut buf, &mut []);
            black_box(&buf);
        },
    )?;
    let peer_sum = t.check.as_ref().and_then(Value::as_f64);
    let r = row(
        "audio",
        "one 10 ms frame: gain + Wiener suppression (320-point FFT, 161 bins)",
        &t,
        "the same suppressor in numpy (rfft/irfft, vectorised per-bin gains)",
    )
    .bound(2.0 * 2.5 * 320.0 * 320f64.log2() / machine.sgemm_gflops, "two 320-point real FFTs at the sgemm rate")
    .outputs(format!(
        "Σ of the first 0.4 s out: ATI {ati_sum:.5}, peer {}",
        peer_sum
            .map_or("—".into(), |p| format!("{p:.5} ({:.1e} apart)", (p - ati_sum).abs() / ati_sum.abs().max(1e-12)))
    ));
    let met = r.advantage.is_some_and(|a| a >= 25.0);
    rows.push(r.goal("≥ 25× numpy", met));
    let mut fe = Frontend::new(&FrontendConfig::micro_speech()).map_err(ati_err)?;
    let mut out = Vec::with_capacity(49 * 40);
    fe.features(&inp.pcm, &mut out);
    let ati_feats = out.clone();
    let t = b.run("tf_microfrontend", json!({"pcm": inp.pcm_path}), || {
        out.clear();
        black_box(fe.features(black_box(&inp.pcm), &mut out));
    })?;
    let same = t.check.as_ref().and_then(Value::as_array).map(|v| {
        let p: Vec<u16> = v.iter().filter_map(|x| x.as_u64().map(|x| x as u16)).collect();
        (ati_feats.iter().zip(&p).filter(|(a, b)| a == b).count(), p.len().max(ati_feats.len()))
    });
    let mut r = row(
        "audio",
        "TFLM front end on 1 s (49 × 40 features)",
        &t,
        "TensorFlow's compiled audio_microfrontend op (C)",
    );
    let met = r.advantage.is_some_and(|a| a >= 2.0);
    r = r
        .goal("≥ 2× the C reference", met)
        .outputs(same.map_or("—".into(), |(s, n)| format!("{s}/{n} features equal")));
    if r.peer.is_none() {
        r = r.note(
            "TensorFlow is a 600 MB wheel, so `./dev bench peers` does not install it; `ATI_PEERS_TF=1 ./dev \
            bench peers` does (into the same .venv) and fills this row.",
        );
    }
    rows.push(r);

    // ---- IMU: a resting sensor (tilted 2.1°, a small gyro bias), so that every filter converges
    // to the accelerometer's tilt, which the check compares (heading conventions differ).
    let s6 = Sample { t_s: 0.0, gyro: Vector3::new(0.001, -0.002, 0.003), acc: Vector3::new(0.3, -0.2, G), mag: None };
    let s9 = Sample { mag: Some(Vector3::new(20.0, 1.0, -40.0)), ..s6 };
    let acc_tilt = (s6.acc.z / s6.acc.norm()).acos().to_degrees();
    let (beta, dt, steps) = (0.1, 0.005, 2000usize);
    for (axes, s) in [("6-axis", s6), ("9-axis", s9)] {
        let mut f = Filter::new(FilterKind::Madgwick, beta);
        for _ in 0..steps {
            f.update(&s, dt);
        }
        let q = f.quaternion();
        let ati_tilt = tilt_deg(q.w, q.i, q.j, q.k);
        let args = json!({"beta": beta, "dt": dt, "gyro": [s.gyro.x, s.gyro.y, s.gyro.z], "acc": [s.acc.x, s.acc.y,
            s.acc.z], "mag": s.mag.map(|m| [m.x, m.y, m.z]), "check_steps": steps});
        for (stage, peer) in [
            ("imu_ahrs", "the `ahrs` package's Madgwick (numpy)"),
            ("imu_imufusion", "imufusion (x-io's C Fusion library, its revised Madgwick AHRS)"),
        ] {
            let mut f = Filter::new(FilterKind::Madgwick, beta);
            f.initialise(&s.acc, s.mag.as_ref());
            let t = b.run(stage, args.clone(), || {
                black_box(f.update(black_box(&s), dt));
            })?;
            let peer_tilt = t.check.as_ref().and_then(Value::as_array).and_then(|v| {
                let q: Vec<f64> = v.iter().filter_map(Value::as_f64).collect();
                (q.len() == 4).then(|| tilt_deg(q[0], q[1], q[2], q[3]))
            });
            let mut r = row("imu", &format!("one Madgwick update, {axes}"), &t, peer);
            if stage == "imu_ahrs" {
                let met = r.advantage.is_some_and(|a| a >= 10.0);
                r = r.goal("≥ 10× ahrs", met);
            } else if axes == "6-axis" {
                let met = r.advantage.is_some_and(|a| a >= 25.0);
                r = r.goal("≥ 25× imufusion", met).note(
                    "imufusion's update is C, but each call from Python converts its numpy arguments and \
                    returns through the interpreter: that, not the filter, is most of its figure. Its algorithm \
                    differs too (Fusion's revised AHRS with gain ramp-up and rejection), hence its slightly different \
                    tilt.",
                );
            }
            r = r.outputs(format!(
                "tilt after {steps} steps: ATI {ati_tilt:.2}°, peer {} (accelerometer {acc_tilt:.2}°)",
                peer_tilt.map_or("—".into(), |d| format!("{d:.2}°"))
            ));
            rows.push(r);
        }
    }
    Ok(rows)
}

/// The angle between the body's z axis and the vertical for the rotation (w, x, y, z): the same
/// for a rotation and its inverse, and for any heading, so libraries with different frame
/// conventions can be compared.
fn tilt_deg(w: f64, x: f64, y: f64, z: f64) -> f64 {
    let n = w * w + x * x + y * y + z * z;
    (1.0 - 2.0 * (x * x + y * y) / n).clamp(-1.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tilt_is_the_same_for_a_rotation_its_inverse_and_any_heading() {
        let q = UnitQuaternion::from_euler_angles(0.1, -0.05, 1.2);
        let t = tilt_deg(q.w, q.i, q.j, q.k);
        let inv = q.inverse();
        assert!((tilt_deg(inv.w, inv.i, inv.j, inv.k) - t).abs() < 1e-9);
        let yawed = UnitQuaternion::from_euler_angles(0.0, 0.0, -2.0) * q;
        assert!((tilt_deg(yawed.w, yawed.i, yawed.j, yawed.k) - t).abs() < 1e-9);
        let level = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7);
        assert!(tilt_deg(level.w, level.i, level.j, level.k).abs() < 1e-6);
        let rolled = UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0);
        assert!((tilt_deg(rolled.w, rolled.i, rolled.j, rolled.k) - 0.3f64.to_degrees()).abs() < 1e-9);
    }
}
