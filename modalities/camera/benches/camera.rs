//! Camera hot paths: the QV, one rendered frame, one L3 inference, and the frame loop's own work.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::hint::black_box;
use std::path::PathBuf;

use ati_camera::classifier::{self, Classifier, INPUT, View};
use ati_camera::device::SimCamera;
use ati_camera::photo::Frame;
use ati_camera::quality::quality;
use ati_camera::scene::{load_scenes, short_labels};
use ati_camera::sensor::{Capture, SensorModel};
use ati_camera::track::{Light, Track, TrackConfig};
use ati_core::SensorControl;
use ati_core::calibration::{Calibration, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use criterion::{Criterion, criterion_group, criterion_main};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn camera(c: &mut Criterion) {
    let model = SensorModel::PHONE;
    let m = root().join("models/efficientnet-lite0");
    let mut clf1 = Classifier::load(&m.join("efficientnet_lite0.onnx"), &m.join("imagenet_labels.txt"), 1).unwrap();
    let mut clf2 = Classifier::load(&m.join("efficientnet_lite0.onnx"), &m.join("imagenet_labels.txt"), 2).unwrap();
    let scenes = load_scenes(&root().join("data/scenes"), &short_labels(clf1.labels()), 480).unwrap();
    let track = Track::new(TrackConfig::default(), model, 1, 320, 240);
    let lap = track.lap(Light::Dark, 3);
    let f = lap.frames[45];
    let cap = Capture { exposure_s: 1.0 / 40.0, iso: 2500.0 };
    let (layers, _) = track.layers(&lap, &f, &scenes[0].photo, 320, 240, 1.0);
    let frame = model.render(layers.clone(), f.lux, cap, 1.0, 9);
    let mut g = c.benchmark_group("camera");

    // QV on a 224×224 frame (the goal's size) and on the 320×240 frames the loop uses.
    let small = Frame { width: 224, height: 224, rgb: frame.rgb[..224 * 224 * 3].to_vec() };
    let mut scratch = ati_camera::quality::QvScratch::default();
    g.bench_function("qv_224x224", |b| b.iter(|| black_box(quality(black_box(&small), cap, &model, &mut scratch))));
    g.bench_function("qv_224x224_portable", |b| {
        b.iter(|| black_box(ati_camera::quality::quality_portable(black_box(&small), cap, &model, &mut scratch)))
    });
    g.bench_function("qv_320x240", |b| b.iter(|| black_box(quality(black_box(&frame), cap, &model, &mut scratch))));
    g.bench_function("render_320x240", |b| b.iter(|| black_box(model.render(layers.clone(), f.lux, cap, 1.0, 9))));
    g.bench_function("scene_layers_320x240", |b| {
        b.iter(|| black_box(track.layers(&lap, &f, &scenes[0].photo, 320, 240, 1.0)))
    });
    let mut input = vec![0.0f32; 3 * INPUT * INPUT];
    g.bench_function("preprocess_320x240", |b| {
        b.iter(|| classifier::preprocess(black_box(&frame), View::centre(320, 240), &mut input))
    });
    classifier::preprocess(&frame, View::centre(320, 240), &mut input);
    g.sample_size(30);
    g.bench_function("l3_inference_1_thread", |b| b.iter(|| black_box(clf1.classify(&input, 1).unwrap())));
    g.bench_function("l3_inference_2_threads", |b| b.iter(|| black_box(clf2.classify(&input, 1).unwrap())));
    let batch: Vec<f32> = input.iter().copied().cycle().take(input.len() * 8).collect();
    g.bench_function("l3_inference_batch8_1_thread_per_image", |b| {
        b.iter(|| black_box(clf1.classify(&batch, 8).unwrap()))
    });
    g.sample_size(100);

    // The frame loop's own work beside L3: readings → L1/L2 → sensor → QV → L3 input tensor.
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).unwrap();
    let env = reflex.envelope();
    let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, Strategy::default(), 1).unwrap();
    l2.bandit.set_mode(Mode::Infer);
    let mut cam = SimCamera::new(&[env]).unwrap();
    g.bench_function("frame_loop_overhead", |b| {
        b.iter(|| {
            let r = env.readings_named(&[("lux", f.lux_reading), ("acc", f.acc), ("gyro", f.gyro)]).unwrap();
            let d = l2.decide(&reflex, &r, None);
            cam.apply(d.enforcement.enforced).unwrap();
            let qv = quality(&frame, cam.capture(), &model, &mut scratch);
            classifier::preprocess(&frame, View::centre(320, 240), &mut input);
            black_box(qv)
        })
    });
    g.finish();
}

criterion_group!(benches, camera);
criterion_main!(benches);
