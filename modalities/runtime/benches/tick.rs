//! The runtime's own cost per tick, without any sensing: `Modality::tick` over the scripted
//! backend (readings from a formula, no sensor), for each embedded device spec — readings
//! validation, L1 baseline + L2's offsets + L1 enforcement, realised-arm bookkeeping, the bus, the
//! tick report; and `EpisodeLoop::tick` alone (the decision without the modality around it).
//! Episodes end every 90 ticks, as the camera's laps do, so L2 select/update/consolidate is in it.

use std::hint::black_box;
use std::sync::Arc;

use ati_core::calibration::{Consolidation, Mode, Strategy};
use ati_core::{Reflex, Timestamp, devices};
use ati_runtime::scripted::Scripted;
use ati_runtime::{Bus, EpisodeLoop, LoopConfig, Modality, ModalitySpec, RouterConfig};
use criterion::{Criterion, criterion_group, criterion_main};

fn tick(c: &mut Criterion) {
    let lc = LoopConfig {
        strategy: Strategy::default(),
        seed: 1,
        mode: Mode::Learn,
        consolidation: Consolidation::default(),
    };
    let router = RouterConfig {
        tau_conf: 0.5,
        gate: Default::default(),
        rtt_ms: 2000.0,
        l4_inference_ms: 220.0,
        deadline_ms: 3000.0,
        cost: 0.1,
    };
    let mut g = c.benchmark_group("runtime");
    // The camera specs name ati-camera's rule, which this crate does not know: their ticks are
    // measured by ati-camera's `decision` bench and the daemon's `live` bench.
    for (name, spec) in devices::ALL.iter().filter(|(n, _)| !n.contains("camera")) {
        let reflex = Reflex::from_toml_str(name, spec).expect("the embedded specs load");
        let control = EpisodeLoop::new(name.to_string(), reflex.clone(), &lc).expect("the embedded specs load");
        let backend = Box::new(Scripted::new(reflex.envelope().clone(), 3.0, 30.0, 1));
        let m = Modality::new(&ModalitySpec { name: name.to_string(), ..ModalitySpec::default() }, control, backend);
        let bus = Arc::new(Bus::default());
        let mut n = 0u64;
        g.bench_function(format!("modality_tick/{name}"), |b| {
            b.iter(|| {
                n += 1;
                black_box(m.tick(n, Timestamp(n * 33_333_333), &bus, &router))
            })
        });
        let mut l = EpisodeLoop::new(name.to_string(), reflex.clone(), &lc).expect("the embedded specs load");
        let mut s = Scripted::new(reflex.envelope().clone(), 3.0, 30.0, 1);
        let mut values = vec![0.0; reflex.envelope().signals().len()];
        let mut k = 0u64;
        g.bench_function(format!("episode_loop_tick/{name}"), |b| {
            b.iter(|| {
                k += 1;
                s.readings_at(k as f64 / 30.0, &mut values);
                if k.is_multiple_of(90) {
                    black_box(l.end_episode(Timestamp(k), Some(0.5)));
                }
                black_box(l.tick(Timestamp(k), &values).map(|st| st.choice.arm))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, tick);
criterion_main!(benches);
