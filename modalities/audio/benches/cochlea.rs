//! The cochlea's costs: one 10 ms frame through levels + L1 + gain + noise suppression (without
//! and with two shadow tracks), the TFLM front end on 1 s of audio, one keyword inference per
//! model, a whole frame with the streaming spotter, and L1/L2's frame with and without the
//! reference chain of the relative reward.

use std::hint::black_box;
use std::path::Path;

use ati_audio::cochlea::{Cochlea, Strategy};
use ati_audio::dsp::FRAME;
use ati_audio::frontend::{Frontend, FrontendConfig};
use ati_audio::kws::{Recogniser, Spotter};
use ati_core::Reflex;
use ati_core::devices::MIC;
use criterion::{Criterion, criterion_group, criterion_main};

fn wav(name: &str) -> Vec<i16> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/audio").join(name);
    hound::WavReader::open(p).expect("wav").samples::<i16>().map(|s| s.expect("sample")).collect()
}

fn bench(c: &mut Criterion) {
    let yes = wav("tflm_yes_1000ms.wav");
    let frames: Vec<Vec<f32>> = yes
        .chunks(FRAME)
        .filter(|f| f.len() == FRAME)
        .map(|f| f.iter().map(|&s| f32::from(s) / 32768.0).collect())
        .collect();
    let reflex = Reflex::from_toml_str("mic.toml", MIC).expect("mic spec");
    let l2 = ati_runtime::LoopConfig {
        strategy: ati_core::calibration::Strategy::Ucb1 { c: 0.2 },
        seed: 1,
        mode: ati_core::calibration::Mode::Learn,
        consolidation: Default::default(),
    };
    // The DSP alone (the peers bench's audio stage): gain and the Wiener suppressor at level 3.
    let mut ns = ati_audio::dsp::NoiseSuppressor::new(3);
    let (mut k, mut buf) = (0, vec![0.0f32; FRAME]);
    c.bench_function("frame_gain_suppressor_level3", |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            buf.copy_from_slice(&frames[k]);
            ati_audio::dsp::apply_gain(&mut buf, 6.0);
            ns.process(black_box(&mut buf), &mut []);
        })
    });
    for strategy in [Strategy::L1, Strategy::L1L2] {
        let mut co = Cochlea::new("mic.toml", reflex.clone(), strategy, &l2).expect("cochlea");
        let mut k = 0;
        let name = format!("frame_levels_{}_gain_ns", if strategy == Strategy::L1 { "l1" } else { "l1l2" });
        c.bench_function(&name, |b| {
            b.iter(|| {
                k = (k + 1) % frames.len();
                let mut f = frames[k].clone();
                black_box(co.frame(black_box(&mut f), &mut []).expect("frame").gain_db)
            })
        });
    }
    let mut co = Cochlea::new("mic.toml", reflex.clone(), Strategy::L1, &l2).expect("cochlea");
    let mut k = 0;
    c.bench_function("frame_l1_gain_ns_two_shadows", |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            let (mut f, mut s, mut n) = (frames[k].clone(), frames[k].clone(), frames[k].clone());
            black_box(co.frame(&mut f, &mut [&mut s, &mut n]).expect("frame").gain_db)
        })
    });
    let mut fe = Frontend::new(&FrontendConfig::micro_speech()).expect("front end");
    let mut out = Vec::with_capacity(49 * 40);
    c.bench_function("frontend_1s_micro_speech", |b| {
        b.iter(|| {
            out.clear();
            black_box(fe.features(black_box(&yes), &mut out))
        })
    });
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/kws");
    for stem in ["tflite_micro_speech", "keyword_spotting_mobilenetv2"] {
        let mut r = Recogniser::load_named(&models, stem).expect("model");
        let n = r.frames() * r.summary.frontend.filterbank_n_channels;
        let feats: Vec<i8> = (0..n).map(|i| ((i * 37) % 256) as i8).collect();
        c.bench_function(&format!("kws_inference_{stem}"), |b| {
            b.iter(|| black_box(r.classify(black_box(&feats)).expect("inference")))
        });
    }
    let spotter = || {
        Spotter::new(Recogniser::load_named(&models, "keyword_spotting_mobilenetv2").expect("model"), 2)
            .expect("spotter")
    };
    let mut co = Cochlea::new("mic.toml", reflex.clone(), Strategy::L1, &l2).expect("cochlea").with_spotter(spotter());
    let mut k = 0;
    c.bench_function("frame_with_spotter_mobilenetv2_stride2", |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            let mut f = frames[k].clone();
            black_box(co.frame(&mut f, &mut []).expect("frame").detections.len())
        })
    });
    // What the relative reward costs: L1/L2 with its reference chain (a second chain and spotter),
    // with the two shadow tracks a scenario's reward needs, against the same without the reference.
    for reference in [false, true] {
        let co =
            Cochlea::new("mic.toml", reflex.clone(), Strategy::L1L2, &l2).expect("cochlea").with_spotter(spotter());
        let mut co = if reference { co.with_reference(spotter()).expect("reference") } else { co };
        let mut k = 0;
        let name = format!("frame_l1l2_spotter_two_shadows_{}", if reference { "with_reference" } else { "alone" });
        c.bench_function(&name, |b| {
            b.iter(|| {
                k = (k + 1) % frames.len();
                let (mut f, mut s, mut n) = (frames[k].clone(), frames[k].clone(), frames[k].clone());
                black_box(co.frame(&mut f, &mut [&mut s, &mut n]).expect("frame").detections.len())
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
