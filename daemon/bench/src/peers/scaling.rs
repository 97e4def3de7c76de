//! How ATI's cost grows with the work: per decision against the table's size (contexts × arms),
//! the table's memory, and a simulated camera loop's tick against the number of loops run at once.
//! Each curve is a [`Curve`]; [`write_curves`] writes them to `curves.csv` and one PNG each.

use std::fmt::Write as _;
use std::hint::black_box;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use ati_camera::photo::LinearImage;
use ati_camera::quality::{QvScratch, quality};
use ati_camera::sensor::{Capture, SensorModel};
use ati_camera::track::{Light, Track, TrackConfig};
use ati_core::calibration::{Bandit, Calibration, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;
use plotters::prelude::*;
use serde::Serialize;

use super::PeersError;
use super::timing::{Spread, calibrate, sample};

/// One chart: named series of (x, y) points.
#[derive(Debug, Clone, Serialize)]
pub struct Curve {
    /// File stem of the PNG (`curve_<name>.png`).
    pub name: String,
    pub title: String,
    pub x: String,
    pub y: String,
    pub log_x: bool,
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

/// A 64-bit LCG: the contexts a decision visits, spread over the table as real readings are.
fn next(s: &mut u64) -> u64 {
    *s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    *s >> 33
}

/// Bytes the allocator has handed out and not taken back (glibc's `mallinfo2`: heap in use plus
/// mmapped blocks); unlike the resident set it does not hide a new table in pages freed earlier.
fn heap_in_use() -> Option<f64> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallinfo2 only reads the allocator's statistics; no preconditions.
        let m = unsafe { libc::mallinfo2() };
        return Some((m.uordblks + m.hblkhd) as f64);
    }
    #[allow(unreachable_code)]
    None
}

/// Bandit tables from 25 × 9 to 10 000 × 25, each cell primed with 10 rewards: ns per frame (select
/// in a random context; LUCB caches its pick until the context's statistics change), ns per
/// episode end (update, then the next select in that context), for the default strategy and
/// ε-greedy; and the heap a table takes.
pub fn decision_vs_table(samples: usize) -> Result<(Curve, Curve), PeersError> {
    let sizes: [u16; 7] = [25, 100, 400, 1000, 2500, 5000, 10_000];
    let mut cost = Vec::new();
    let mut mem = Vec::new();
    for arms in [9u16, 25] {
        for (label, strategy) in [("LUCB (default)", Strategy::default()), ("ε-greedy", Strategy::EPSILON_GREEDY)] {
            let (mut per_frame, mut per_episode, mut bytes) = (Vec::new(), Vec::new(), Vec::new());
            for &contexts in &sizes {
                let before = heap_in_use();
                let mut b = Bandit::new(contexts, arms, arms / 2, strategy, 1);
                let after = heap_in_use();
                for c in 0..contexts {
                    for a in 0..arms {
                        for k in 0..10u16 {
                            b.update(c, a, f64::from((a + k) % 7) / 7.0).map_err(|e| PeersError::Ati(e.to_string()))?;
                        }
                    }
                }
                let cells = f64::from(contexts) * f64::from(arms);
                // Every context once: LUCB computes its pick on the first select after a change
                // (what the episode-end series measures) and answers from that until the next.
                for c in 0..contexts {
                    black_box(b.select(c));
                }
                let mut s = 1u64;
                let mut select = || {
                    let c = (next(&mut s) % u64::from(contexts)) as u16;
                    black_box(b.select(c));
                };
                let n = calibrate(&mut select);
                per_frame.push((cells, Spread::of(&sample(&mut select, n, samples)).median));
                let mut episode = || {
                    let c = (next(&mut s) % u64::from(contexts)) as u16;
                    let ch = b.select(c);
                    let _ = b.update(c, ch.arm, black_box(0.5));
                    black_box(b.select(c));
                };
                let n = calibrate(&mut episode);
                per_episode.push((cells, Spread::of(&sample(&mut episode, n, samples)).median));
                if let (Some(a), Some(b0)) = (after, before) {
                    bytes.push((cells, (a - b0).max(0.0) / (1024.0 * 1024.0)));
                }
            }
            cost.push((format!("{label}, {arms} arms: per frame"), per_frame));
            cost.push((format!("{label}, {arms} arms: per episode end"), per_episode));
            if label.starts_with("LUCB") && !bytes.is_empty() {
                mem.push((format!("{arms} arms"), bytes));
            }
        }
    }
    Ok((
        Curve {
            name: "decision_vs_table".into(),
            title: "L2 cost vs table size (10 rewards per cell)".into(),
            x: "cells (contexts × arms)".into(),
            y: "ns".into(),
            log_x: true,
            series: cost,
        },
        Curve {
            name: "memory_vs_table".into(),
            title: "heap a bandit table takes".into(),
            x: "cells (contexts × arms)".into(),
            y: "MiB (allocator, in use)".into(),
            log_x: true,
            series: mem,
        },
    ))
}

/// `n` simulated camera loops at once, each on its own thread (render a scene frame through the
/// sensor model, QV, L1/L2): wall time per tick and the aggregate ticks per second.
pub fn loops_vs_modalities(photo: &LinearImage, ticks: usize) -> Result<Curve, PeersError> {
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).map_err(|e| PeersError::Ati(e.to_string()))?;
    let model = SensorModel::PHONE;
    let track = Track::new(TrackConfig::default(), model, 1, 320, 240);
    let lap = track.lap(Light::Dark, 3);
    let mut per_tick = Vec::new();
    let mut rate = Vec::new();
    for n in 1..=8usize {
        let times = Mutex::new(Vec::new());
        let t0 = Instant::now();
        let result: Result<(), PeersError> = std::thread::scope(|sc| {
            let handles: Vec<_> = (0..n)
                .map(|k| {
                    let (reflex, lap, track, times) = (&reflex, &lap, &track, &times);
                    sc.spawn(move || -> Result<(), PeersError> {
                        let env = reflex.envelope();
                        let mut l2 =
                            Calibration::from_reflex("sim-camera.toml", reflex, Strategy::default(), k as u64 + 1)
                                .map_err(|e| PeersError::Ati(e.to_string()))?;
                        l2.bandit.set_mode(Mode::Learn);
                        let mut scratch = QvScratch::default();
                        let mut local = Vec::with_capacity(ticks);
                        for i in 0..ticks {
                            let t = Instant::now();
                            let f = lap.frames[(i + 7 * k) % lap.frames.len()];
                            let r = env
                                .readings_named(&[("lux", f.lux_reading), ("acc", f.acc), ("gyro", f.gyro)])
                                .map_err(|e| PeersError::Ati(e.to_string()))?;
                            let d = l2.decide(reflex, &r, None);
                            let cap = Capture { exposure_s: 1.0 / 60.0, iso: 800.0 };
                            let (layers, _) = track.layers(lap, &f, photo, 320, 240, 1.0);
                            let frame = model.render(layers, f.lux, cap, 1.0, i as u64);
                            black_box((quality(&frame, cap, &model, &mut scratch), d.choice.arm));
                            local.push(t.elapsed().as_nanos() as f64 / 1e6);
                        }
                        if let Ok(mut t) = times.lock() {
                            t.extend(local);
                        }
                        Ok(())
                    })
                })
                .collect();
            for h in handles {
                h.join().map_err(|_| PeersError::Ati("a loop thread panicked".into()))??;
            }
            Ok(())
        });
        result?;
        let wall = t0.elapsed().as_secs_f64();
        let t = times.into_inner().unwrap_or_default();
        per_tick.push((n as f64, Spread::of(&t).median));
        rate.push((n as f64, (n * ticks) as f64 / wall / 100.0));
    }
    Ok(Curve {
        name: "loops_vs_modalities".into(),
        title: "simulated camera loops run at once (render + QV + L1/L2; 2 cores)".into(),
        x: "concurrent loops".into(),
        y: "ms per tick (median) · ticks/s ÷ 100".into(),
        log_x: false,
        series: vec![("ms per tick".into(), per_tick), ("aggregate ticks/s ÷ 100".into(), rate)],
    })
}

/// `curves.csv` (curve, series, x, y) and `curve_<name>.png` per curve.
pub fn write_curves(out: &Path, curves: &[Curve]) -> Result<(), PeersError> {
    let mut csv = String::from("curve,series,x,y\n");
    for c in curves {
        for (s, pts) in &c.series {
            for (x, y) in pts {
                let _ = writeln!(csv, "{},\"{}\",{x},{y}", c.name, s.replace('"', "\"\""));
            }
        }
        plot(&out.join(format!("curve_{}.png", c.name)), c)
            .map_err(|e| PeersError::Io(format!("plotting {}: {e}", c.name)))?;
    }
    let p = out.join("curves.csv");
    std::fs::write(&p, csv).map_err(|e| PeersError::Io(format!("writing {}: {e}", p.display())))
}

fn plot(path: &Path, c: &Curve) -> Result<(), String> {
    crate::chart::fonts().map_err(|e| e.to_string())?;
    let pts = c.series.iter().flat_map(|(_, p)| p.iter().copied());
    let (mut x0, mut x1, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for (x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    if !(x0.is_finite() && x1.is_finite()) {
        return Ok(());
    }
    let y1 = if y1 > 0.0 { y1 * 1.15 } else { 1.0 };
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(c.x.as_str())
                .y_desc(c.y.as_str())
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(|e| e.to_string())?;
            for (i, (name, p)) in c.series.iter().enumerate() {
                let col = colours[i % colours.len()];
                chart
                    .draw_series(LineSeries::new(p.iter().copied(), col.stroke_width(2)).point_size(3))
                    .map_err(|e| e.to_string())?
                    .label(name.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .draw()
                .map_err(|e| e.to_string())?;
        }};
    }
    let builder = |root| {
        let mut b = ChartBuilder::on(root);
        b.margin(12).x_label_area_size(36).y_label_area_size(64).caption(c.title.as_str(), ("sans-serif", 18));
        b
    };
    if c.log_x {
        draw!(builder(&root).build_cartesian_2d((x0..x1).log_scale(), 0f64..y1).map_err(|e| e.to_string())?);
    } else {
        draw!(builder(&root).build_cartesian_2d(x0..x1, 0f64..y1).map_err(|e| e.to_string())?);
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_are_written_as_csv_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let c = Curve {
            name: "t".into(),
            title: "test".into(),
            x: "x".into(),
            y: "y".into(),
            log_x: true,
            series: vec![("a".into(), vec![(10.0, 1.0), (100.0, 2.0)]), ("b \"q\"".into(), vec![(10.0, 3.0)])],
        };
        write_curves(dir.path(), &[c]).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("curves.csv")).unwrap();
        assert_eq!(csv.lines().count(), 4, "{csv}");
        assert!(csv.contains("t,\"b \"\"q\"\"\",10,3"), "{csv}");
        assert!(std::fs::metadata(dir.path().join("curve_t.png")).unwrap().len() > 1000);
    }
}
