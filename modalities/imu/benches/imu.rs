//! One filter update per kind (6- and 9-axis), one closed-loop sample (L1 check + bias + L2
//! episode logic + filter), and replay throughput of the x-IMU recording.

use std::hint::black_box;
use std::path::PathBuf;

use ati_core::Reflex;
use ati_core::calibration::Strategy;
use ati_core::devices::IMU;
use ati_imu::modality::ImuLoop;
use ati_imu::{Filter, FilterKind, G, Sample, recording};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Vector3;

fn bench(c: &mut Criterion) {
    let s6 = Sample { t_s: 0.0, gyro: Vector3::new(0.01, -0.02, 0.3), acc: Vector3::new(0.3, -0.2, G), mag: None };
    let s9 = Sample { mag: Some(Vector3::new(20.0, 1.0, -40.0)), ..s6 };
    for kind in [FilterKind::Complementary, FilterKind::Madgwick, FilterKind::Mahony { ki: 0.05 }] {
        for (axes, s) in [("6axis", s6), ("9axis", s9)] {
            if kind == FilterKind::Complementary && axes == "9axis" {
                continue;
            }
            let mut f = Filter::new(kind, 0.1);
            f.initialise(&s.acc, s.mag.as_ref());
            c.bench_function(&format!("update_{}_{axes}", kind.name()), |b| {
                b.iter(|| f.update(black_box(&s), black_box(0.005)))
            });
        }
    }
    let reflex = Reflex::from_toml_str("imu.toml", IMU).expect("embedded spec");
    let mut l = ImuLoop::new(
        "imu.toml",
        reflex.clone(),
        FilterKind::Madgwick,
        &ati_runtime::LoopConfig {
            strategy: Strategy::default(),
            seed: 1,
            mode: ati_core::calibration::Mode::Learn,
            consolidation: Default::default(),
        },
    )
    .expect("loop");
    let mut t = 0.0;
    c.bench_function("loop_sample_madgwick_6axis", |b| {
        b.iter(|| {
            t += 0.005;
            l.push(black_box(&Sample { t_s: t, ..s6 }))
        })
    });
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/imu/xio");
    let rec = recording::xio(&data, "00033", 256.0).expect("x-IMU recording");
    let mut g = c.benchmark_group("replay");
    g.throughput(Throughput::Elements(rec.samples.len() as u64));
    g.sample_size(20);
    g.bench_function("xio_loop_madgwick_9axis", |b| {
        b.iter(|| {
            let mut l = ImuLoop::new(
                "imu.toml",
                reflex.clone(),
                FilterKind::Madgwick,
                &ati_runtime::LoopConfig {
                    strategy: Strategy::default(),
                    seed: 1,
                    mode: ati_core::calibration::Mode::Learn,
                    consolidation: Default::default(),
                },
            )
            .expect("loop");
            for s in &rec.samples {
                black_box(l.push(s));
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
