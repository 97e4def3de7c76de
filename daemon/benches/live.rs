//! What the dashboard's live view costs the loop thread per tick (`hub::Modality::record_live`):
//! a tick the thinned ring does not keep, one it keeps, and one that also keeps a 320×240 frame
//! (the copy the loop makes only while a page watches). Telemetry, history and the rest of the
//! step are not in it; `atid load --pollers 1 --poll-hz 1` measures the whole step with a page
//! open.

use std::hint::black_box;
use std::sync::Arc;

use ati_core::calibration::{Consolidation, Mode, Strategy};
use ati_core::envelope::{KnobView, SettingView};
use ati_core::{Reflex, Timestamp, devices};
use ati_runtime::scripted::Scripted;
use ati_runtime::{EpisodeLoop, LoopConfig, ModalitySpec};
use atid::event::{Event, RgbImage};
use atid::hub::Modality;
use criterion::{Criterion, criterion_group, criterion_main};

fn modality() -> Modality {
    let (name, spec) = devices::ALL.iter().find(|(n, _)| *n == "sim-camera").expect("the embedded camera spec");
    let reflex = Reflex::from_toml_str_with(name, spec, atid::backends::RULES).expect("it loads");
    let lc = LoopConfig {
        strategy: Strategy::default(),
        seed: 1,
        mode: Mode::Learn,
        consolidation: Consolidation::default(),
    };
    let control = EpisodeLoop::new(name.to_string(), reflex.clone(), &lc).expect("it loads");
    let backend = Box::new(Scripted::new(reflex.envelope().clone(), 3.0, 30.0, 1));
    Modality::new(ati_runtime::Modality::new(
        &ModalitySpec { name: "camera".into(), ..ModalitySpec::default() },
        control,
        backend,
    ))
}

fn event(frame: u64) -> Event {
    Event {
        at: Timestamp(frame * 33_333_333),
        frame,
        readings: vec![100.0, 1.0, 1.0],
        view: SettingView::new(
            &[
                KnobView { index: 3, value: 0.01, asked_index: 3, asked_value: 0.01, clamped: 0 },
                KnobView { index: 5, value: 400.0, asked_index: 4, asked_value: 200.0, clamped: 0 },
            ],
            0,
        ),
        context: 7,
        arm: 4,
        qv: None,
        l3: None,
        detections: Vec::new(),
        route: None,
        l4: None,
        image: None,
        trace: None,
    }
}

fn live(c: &mut Criterion) {
    let m = modality();
    let mut g = c.benchmark_group("live_view");
    // 30 fps: every 3rd tick is kept.
    let (skipped, kept) = (event(1), event(3));
    g.bench_function("tick_not_kept", |b| b.iter(|| m.record_live(black_box(&skipped))));
    g.bench_function("tick_kept", |b| b.iter(|| m.record_live(black_box(&kept))));
    let rgb = vec![90u8; 320 * 240 * 3];
    // The frame's copy (made by the loop on the ticks a watcher wants it) and its keeping.
    let mut with_frame = event(3);
    g.bench_function("tick_kept_with_frame_320x240", |b| {
        b.iter(|| {
            with_frame.image = Some(Arc::new(RgbImage { width: 320, height: 240, rgb: rgb.clone() }));
            m.record_live(black_box(&with_frame))
        })
    });
    g.finish();
}

criterion_group!(benches, live);
criterion_main!(benches);
