//! One L1/L2 decision: context → L2 select → L1 baseline + offsets → L1 enforce.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::hint::black_box;

use ati_core::Proposal;
use ati_core::calibration::{Calibration, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use criterion::{Criterion, criterion_group, criterion_main};

fn decision(c: &mut Criterion) {
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).unwrap();
    let env = reflex.envelope();
    // A spread of readings so that every branch of the maps is exercised.
    let readings: Vec<_> = (0..64)
        .map(|i| {
            let f = f64::from(i) / 64.0;
            env.readings_named(&[("lux", 2.0 + 400.0 * f * f), ("acc", 6.0 * f), ("gyro", 2.5 * (1.0 - f))]).unwrap()
        })
        .collect();

    let mut g = c.benchmark_group("decision");
    let mut i = 0usize;
    g.bench_function("l1_enforce", |b| {
        let p = Proposal::new(&[3, 30]).unwrap();
        b.iter(|| {
            i = (i + 1) & 63;
            black_box(env.enforce(black_box(&p), &readings[i], None))
        })
    });
    g.bench_function("l1_baseline_and_enforce", |b| {
        b.iter(|| {
            i = (i + 1) & 63;
            black_box(reflex.decide(&[], &[], &readings[i], None))
        })
    });
    for (name, strategy, mode) in [
        ("l1_l2_epsilon_greedy_learn", Strategy::EPSILON_GREEDY, Mode::Learn),
        ("l1_l2_ucb1_learn", Strategy::Ucb1 { c: 0.5 }, Mode::Learn),
        ("l1_l2_lucb_learn", Strategy::Lucb { uniform: 0.05 }, Mode::Learn),
        ("l1_l2_infer", Strategy::EPSILON_GREEDY, Mode::Infer),
    ] {
        let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, strategy, 1).unwrap();
        for c in 0..25 {
            for a in 0..9 {
                l2.bandit.update(c, a, f64::from(a) / 9.0).unwrap();
            }
        }
        l2.bandit.set_mode(mode);
        g.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) & 63;
                black_box(l2.decide(&reflex, &readings[i], None))
            })
        });
    }
    // The goal's unit: L2 select (context + arm) and L1 enforce of baseline + offsets, with the
    // rule's baseline already computed for the frame (it is shared by every proposal of a frame).
    let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, Strategy::EPSILON_GREEDY, 1).unwrap();
    let baselines: Vec<_> = readings.iter().map(|r| reflex.baseline(r, None)).collect();
    g.bench_function("l2_select_plus_l1_enforce", |b| {
        b.iter(|| {
            i = (i + 1) & 63;
            let r = &readings[i];
            let ch = l2.bandit.select(l2.contexts.context(r));
            let p = baselines[i].offset(l2.arms.knobs(), l2.arms.offsets(ch.arm));
            black_box(env.enforce(&p, r, None))
        })
    });
    let mut l2 = Calibration::from_reflex(
        "sim-camera.toml",
        &reflex,
        Strategy::Thompson { prior_mean: 0.5, prior_sd: 0.5, propensity_draws: 64 },
        1,
    )
    .unwrap();
    g.bench_function("l1_l2_thompson_64_propensity_draws", |b| {
        b.iter(|| {
            i = (i + 1) & 63;
            black_box(l2.decide(&reflex, &readings[i], None))
        })
    });
    g.finish();
}

criterion_group!(benches, decision);
criterion_main!(benches);
