//! `atid bench laps --sweep`: L3's accuracy over exposure × ISO at each light level of the track —
//! every full stop from 1/8000 s to 1/30 s and from ISO 50 to 3200, each setting held for whole
//! laps of every scene — plus L1's own setting and its eight L2 arms, so one can see where the
//! sweet spot is and whether L1's baseline and L2's arms reach it: the experiment that says
//! whether L2 has anything to learn. Each cell runs the same laps (common random numbers); the
//! setting is snapped to the hardware grid like any other.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use ati_camera::experiment::{LapOptions, Rig, RigConfig, Sensing, SensingState};
use ati_camera::scene::{Scene, load_scenes, short_labels};
use ati_camera::sensor::Capture;
use ati_camera::track::Light;
use ati_core::Metric;
use ati_core::devices::SIM_CAMERA;
use plotters::prelude::*;
use serde::Serialize;

use crate::laps::{BenchError, Worker, on_workers, progress};

/// The full-stop grid the sweep covers.
pub const EXPOSURES_S: [f64; 9] = [
    1.0 / 8000.0,
    1.0 / 4000.0,
    1.0 / 2000.0,
    1.0 / 1000.0,
    1.0 / 500.0,
    1.0 / 250.0,
    1.0 / 125.0,
    1.0 / 60.0,
    1.0 / 30.0,
];
pub const ISOS: [f64; 7] = [50.0, 100.0, 200.0, 400.0, 800.0, 1600.0, 3200.0];

#[derive(Debug, Clone)]
pub struct SweepOptions {
    pub out: PathBuf,
    pub scenes: PathBuf,
    pub models: PathBuf,
    /// Laps per scene, light and setting.
    pub laps: u64,
    pub seed: u64,
    pub workers: usize,
    pub max_scenes: Option<usize>,
    pub progress: bool,
}

/// Where a cell came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CellKind {
    /// A point of the full-stop grid.
    Grid,
    /// L1's baseline on this light (the setting it applied most often) plus an L2 arm's offsets
    /// (ISO, exposure), as L1 enforces them.
    Arm { iso: i8, exposure: i8 },
}

/// One setting held on every lap of every scene at one light level.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub light: Light,
    pub kind: CellKind,
    pub exposure_s: f64,
    pub iso: f64,
    pub laps: usize,
    /// L3 right on the lap (its most confident frame), % of laps.
    pub accuracy: f64,
    /// L3 right on a frame, % of the L3 frames with at least half of the object in view: a finer
    /// measure of how recognisable the frames are than the lap's one answer.
    pub frame_accuracy: f64,
    pub frames_in_view: usize,
    pub mean_confidence: f64,
    /// Mean linear luminance of the frames L3 saw.
    pub mean_luminance: f64,
}

pub struct SweepRun {
    pub cells: Vec<Cell>,
    /// Per light: the settings AE, EIS and L1 applied (mean over a lap's frames).
    pub strategies: Vec<(Light, &'static str, f64, f64)>,
    pub scenes: usize,
    pub wall_s: f64,
}

struct Job {
    light: Light,
    kind: CellKind,
    capture: Capture,
}

/// The laps a cell runs: every scene, `laps` each, from lap 20 000 (apart from the matrix's).
fn cell(
    rig: &Rig,
    scenes: &[Scene],
    job: &Job,
    laps: u64,
    w: &mut Worker,
    pb: &indicatif::ProgressBar,
) -> Result<Cell, BenchError> {
    let opts = LapOptions { l4_if_conf_at_most: -1.0, tau_valid: f64::INFINITY, l4_only: false, infer: true };
    let (mut right, mut n, mut conf, mut luma, mut frames) = (0usize, 0usize, 0.0, 0.0, 0usize);
    let (mut seen, mut seen_right) = (0usize, 0usize);
    let (mut exposure_s, mut iso) = (job.capture.exposure_s, job.capture.iso);
    for scene in 0..scenes.len() {
        let mut state = SensingState::fixed(job.capture);
        for k in 0..laps {
            let rec = rig.run_lap(
                scenes,
                scene,
                20_000 + k,
                job.light,
                Sensing::Fixed,
                &mut state,
                &mut w.clf,
                &mut w.scratch,
                opts,
            )?;
            (exposure_s, iso) = rec.mean_setting();
            n += 1;
            if let Some((_, p, _)) = rec.best {
                right += usize::from(scenes[scene].accepts(p.class));
                conf += f64::from(p.confidence);
            }
            for f in &rec.frames {
                if let Some(q) = f.qv {
                    luma += q.get(Metric::MeanLuminance).unwrap_or(0.0);
                    frames += 1;
                }
                if let Some((class, _)) = f.l3.filter(|_| f.visible >= 0.5) {
                    seen += 1;
                    seen_right += usize::from(scenes[scene].accepts(class));
                }
            }
            pb.inc(1);
        }
    }
    Ok(Cell {
        light: job.light,
        kind: job.kind,
        exposure_s,
        iso,
        laps: n,
        accuracy: 100.0 * right as f64 / n.max(1) as f64,
        frame_accuracy: 100.0 * seen_right as f64 / seen.max(1) as f64,
        frames_in_view: seen,
        mean_confidence: conf / n.max(1) as f64,
        mean_luminance: luma / frames.max(1) as f64,
    })
}

pub fn run(opts: &SweepOptions) -> Result<SweepRun, BenchError> {
    let started = Instant::now();
    if opts.laps == 0 {
        return Err(BenchError::Invalid("--laps must be at least 1".into()));
    }
    let workers = opts.workers.clamp(1, 8);
    let mut pool = Worker::pool(&opts.models, workers, if workers == 1 { 2 } else { 1 })?;
    let mut scenes = load_scenes(&opts.scenes, &short_labels(pool[0].clf.labels()), 480)?;
    if let Some(n) = opts.max_scenes {
        scenes.truncate(n.max(1));
    }
    let reflex = ati_camera::rule::reflex("<embedded sim-camera.toml>", SIM_CAMERA)?;
    let rig = Rig::new(RigConfig { seed: opts.seed, ..RigConfig::default() }, reflex);
    let env = rig.reflex.envelope();
    let knob = |name: &str| {
        env.knob_index(name).ok_or_else(|| BenchError::Invalid(format!("the camera spec has no `{name}` knob")))
    };
    let (exp_knob, iso_knob) = (knob("exposure")?, knob("iso")?);

    // What AE, EIS and L1 apply on each light (one warm-up lap, then the mean of one lap).
    let mut strategies = Vec::new();
    let mut jobs = Vec::new();
    for light in [Light::Bright, Light::Dark] {
        for sensing in [Sensing::Ae, Sensing::Eis, Sensing::L1] {
            let w = &mut pool[0];
            let mut st = SensingState::new(sensing, &rig)?;
            let warm = LapOptions { l4_if_conf_at_most: -1.0, tau_valid: f64::INFINITY, l4_only: false, infer: false };
            rig.run_lap(&scenes, 0, 19_999, light, sensing, &mut st, &mut w.clf, &mut w.scratch, warm)?;
            let rec = rig.run_lap(&scenes, 0, 20_000, light, sensing, &mut st, &mut w.clf, &mut w.scratch, warm)?;
            let (e, i) = rec.mean_setting();
            strategies.push((light, sensing.name(), e, i));
            if sensing == Sensing::L1 {
                // L1's most frequent setting on the lap, and its arms as L1 enforces them.
                let mut counts: std::collections::BTreeMap<(u16, u16), usize> = Default::default();
                for f in &rec.frames {
                    let idx =
                        (env.knobs()[exp_knob].grid.nearest(f.exposure_s), env.knobs()[iso_knob].grid.nearest(f.iso));
                    *counts.entry(idx).or_default() += 1;
                }
                let ((ei, ii), _) = counts
                    .into_iter()
                    .max_by_key(|(_, c)| *c)
                    .ok_or_else(|| BenchError::Invalid("an L1 lap without frames".into()))?;
                let (ne, ni) = (env.knobs()[exp_knob].grid.len() as i32, env.knobs()[iso_knob].grid.len() as i32);
                for di in [-1i8, 0, 1] {
                    for de in [-1i8, 0, 1] {
                        // Hardware-clamped here; on the lap L1's floor and cap apply as well
                        // (the matrix's realised arms say which of these L1 would let through).
                        let e = (i32::from(ei) + i32::from(de)).clamp(0, ne - 1) as u16;
                        let i = (i32::from(ii) + i32::from(di)).clamp(0, ni - 1) as u16;
                        let capture = Capture {
                            exposure_s: env.knobs()[exp_knob].grid.value(e),
                            iso: env.knobs()[iso_knob].grid.value(i),
                        };
                        jobs.push(Job { light, kind: CellKind::Arm { iso: di, exposure: de }, capture });
                    }
                }
            }
        }
        for &exposure_s in &EXPOSURES_S {
            for &iso in &ISOS {
                jobs.push(Job { light, kind: CellKind::Grid, capture: Capture { exposure_s, iso } });
            }
        }
    }
    let total = jobs.len() as u64 * opts.laps * scenes.len() as u64;
    let pb = progress(total, "sweep", opts.progress);
    let cells = on_workers(&mut pool, &jobs, |job, w| cell(&rig, &scenes, job, opts.laps, w, &pb))?;
    pb.finish_and_clear();
    Ok(SweepRun { cells, strategies, scenes: scenes.len(), wall_s: started.elapsed().as_secs_f64() })
}

fn io(e: impl std::fmt::Display) -> BenchError {
    BenchError::Io(e.to_string())
}

fn light_name(l: Light) -> &'static str {
    match l {
        Light::Bright => "bright",
        Light::Dark => "dark",
        Light::Alternating => "alternating",
    }
}

fn exposure_label(t: f64) -> String {
    if t >= 0.25 { format!("{t:.2} s") } else { format!("1/{:.0}", 1.0 / t) }
}

/// `sweep.csv`, `sweep.md` and `sweep.png` (one heat map per light); returns the Markdown.
pub fn write(out: &Path, run: &SweepRun, lux: (f64, f64)) -> Result<String, BenchError> {
    std::fs::create_dir_all(out).map_err(|e| BenchError::Io(format!("creating {}: {e}", out.display())))?;
    let mut csv = String::from(
        "light,kind,iso_offset,exposure_offset,exposure_s,iso,laps,accuracy,frames_in_view,frame_accuracy,\
            mean_confidence,mean_luminance\n",
    );
    for c in &run.cells {
        let (kind, di, de) = match c.kind {
            CellKind::Grid => ("grid", 0, 0),
            CellKind::Arm { iso, exposure } => ("arm", iso, exposure),
        };
        let _ = writeln!(
            csv,
            "{},{kind},{di},{de},{:.7},{:.0},{},{:.1},{},{:.1},{:.4},{:.5}",
            light_name(c.light),
            c.exposure_s,
            c.iso,
            c.laps,
            c.accuracy,
            c.frames_in_view,
            c.frame_accuracy,
            c.mean_confidence,
            c.mean_luminance
        );
    }
    let mut md = String::new();
    let laps_per_cell = run.cells.first().map_or(0, |c| c.laps);
    let _ = writeln!(
        md,
        "Exposure and ISO held for whole laps: {laps_per_cell} laps per cell ({} scenes), {:.0} s. Each cell: L3's \
            accuracy per frame on the frames with at least half of the object in view, % (the lap accuracy, one \
            answer per lap, is in sweep.csv).",
        run.scenes, run.wall_s
    );
    for light in [Light::Bright, Light::Dark] {
        let lx = if light == Light::Bright { lux.0 } else { lux.1 };
        let _ = writeln!(md, "\n**{} ({lx} lux)** — rows ISO, columns exposure:\n", light_name(light));
        let _ = write!(md, "| ISO |");
        for t in EXPOSURES_S {
            let _ = write!(md, " {} |", exposure_label(t));
        }
        let _ = write!(md, "\n|---:|");
        for _ in EXPOSURES_S {
            let _ = write!(md, "---:|");
        }
        md.push('\n');
        let grid: Vec<&Cell> = run.cells.iter().filter(|c| c.light == light && c.kind == CellKind::Grid).collect();
        for &iso in ISOS.iter().rev() {
            let _ = write!(md, "| {iso:.0} |");
            for &t in &EXPOSURES_S {
                match grid.iter().find(|c| (c.exposure_s / t - 1.0).abs() < 0.02 && (c.iso / iso - 1.0).abs() < 0.02) {
                    Some(c) => {
                        let _ = write!(md, " {:.0} |", c.frame_accuracy);
                    }
                    None => md.push_str(" – |"),
                }
            }
            md.push('\n');
        }
        if let Some(best) = grid.iter().max_by(|a, b| a.frame_accuracy.total_cmp(&b.frame_accuracy)) {
            let _ = writeln!(
                md,
                "\nBest grid cell: {} at ISO {:.0}: {:.1} % of frames, {:.1} % of laps (mean luminance {:.3}).",
                exposure_label(best.exposure_s),
                best.iso,
                best.frame_accuracy,
                best.accuracy,
                best.mean_luminance
            );
        }
        for (_, name, e, i) in run.strategies.iter().filter(|s| s.0 == light) {
            let _ = writeln!(md, "- {name} applies {:.2} ms at ISO {i:.0} on average.", e * 1e3);
        }
        let _ = writeln!(md, "\nL1's setting and its L2 arms (ISO offset, exposure offset), hardware-clamped:\n");
        let _ = writeln!(
            md,
            "| arm (ΔISO, Δexp) | exposure | ISO | frames right (%) | laps right (%) | mean confidence | mean \
                luminance |\n|---|---:|---:|---:|---:|---:|---:|"
        );
        for c in run.cells.iter().filter(|c| c.light == light) {
            if let CellKind::Arm { iso, exposure } = c.kind {
                let _ = writeln!(
                    md,
                    "| ({iso:+}, {exposure:+}) | {} | {:.0} | {:.1} | {:.1} | {:.3} | {:.4} |",
                    exposure_label(c.exposure_s),
                    c.iso,
                    c.frame_accuracy,
                    c.accuracy,
                    c.mean_confidence,
                    c.mean_luminance
                );
            }
        }
    }
    std::fs::write(out.join("sweep.csv"), &csv).map_err(io)?;
    crate::provenance::write_md(&out.join("sweep.md"), &md).map_err(io)?;
    heat_maps(&out.join("sweep.png"), run)?;
    Ok(md)
}

fn heat_maps(path: &Path, run: &SweepRun) -> Result<(), BenchError> {
    use plotters::coord::ranged1d::SegmentValue::{self, CenterOf, Exact};
    crate::chart::fonts().map_err(io)?;
    let root = BitMapBackend::new(path, (1200, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(io)?;
    let panels = root.split_evenly((1, 2));
    let label = |v: &SegmentValue<i32>, names: &dyn Fn(usize) -> Option<String>| match v {
        CenterOf(i) | Exact(i) => usize::try_from(*i).ok().and_then(names).unwrap_or_default(),
        SegmentValue::Last => String::new(),
    };
    for (panel, light) in panels.iter().zip([Light::Bright, Light::Dark]) {
        let (nx, ny) = (EXPOSURES_S.len() as i32, ISOS.len() as i32);
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .caption(format!("L3 frames right (%), object in view, {} laps", light_name(light)), ("sans-serif", 18))
            .build_cartesian_2d((0..nx - 1).into_segmented(), (0..ny - 1).into_segmented())
            .map_err(io)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(EXPOSURES_S.len())
            .y_labels(ISOS.len())
            .x_label_formatter(&|v| label(v, &|i| EXPOSURES_S.get(i).map(|t| exposure_label(*t))))
            .y_label_formatter(&|v| label(v, &|i| ISOS.get(i).map(|x| format!("{x:.0}"))))
            .x_desc("exposure (s)")
            .y_desc("ISO")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(io)?;
        let at = |c: &Cell| -> Option<(i32, i32)> {
            let x = EXPOSURES_S.iter().position(|t| (c.exposure_s / t - 1.0).abs() < 0.02)?;
            let y = ISOS.iter().position(|v| (c.iso / v - 1.0).abs() < 0.02)?;
            Some((x as i32, y as i32))
        };
        let grid: Vec<(i32, i32, f64)> = run
            .cells
            .iter()
            .filter(|c| c.light == light && c.kind == CellKind::Grid)
            .filter_map(|c| at(c).map(|(x, y)| (x, y, c.frame_accuracy)))
            .collect();
        chart
            .draw_series(grid.iter().map(|&(x, y, a)| {
                let v = (a / 100.0).clamp(0.0, 1.0);
                let color = RGBColor(
                    (255.0 * (1.0 - v)) as u8,
                    (90.0 + 140.0 * v) as u8,
                    (255.0 * (1.0 - v) * 0.6 + 60.0 * v) as u8,
                );
                Rectangle::new([(Exact(x), Exact(y)), (Exact(x + 1), Exact(y + 1))], color.filled())
            }))
            .map_err(io)?;
        chart
            .draw_series(grid.iter().map(|&(x, y, a)| {
                EmptyElement::at((CenterOf(x), CenterOf(y)))
                    + Text::new(format!("{a:.0}"), (-8, -6), ("sans-serif", 14).into_font().color(&BLACK))
            }))
            .map_err(io)?;
        // Each strategy's name in the full-stop cell nearest its mean setting.
        let cell_of = |e: f64, i: f64| {
            (
                (e / EXPOSURES_S[0]).log2().round().clamp(0.0, 8.0) as i32,
                (i / ISOS[0]).log2().round().clamp(0.0, 6.0) as i32,
            )
        };
        let marks: Vec<(&str, (i32, i32))> =
            run.strategies.iter().filter(|s| s.0 == light).map(|(_, n, e, i)| (*n, cell_of(*e, *i))).collect();
        chart
            .draw_series(marks.iter().enumerate().map(|(k, (name, (x, y)))| {
                let style = ("sans-serif", 13).into_font().color(&BLUE);
                EmptyElement::at((Exact(*x), Exact(*y + 1)))
                    + Text::new(format!("> {name}"), (3, 3 + 14 * k as i32), style)
            }))
            .map_err(io)?;
    }
    root.present().map_err(io)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_names_the_best_cell_and_lists_every_cell() {
        let mut cells = Vec::new();
        for light in [Light::Bright, Light::Dark] {
            for &exposure_s in &EXPOSURES_S {
                for &iso in &ISOS {
                    // A peak at 1/500 s, ISO 800 in the bright, 1/125 s, ISO 1600 in the dark.
                    let (pe, pi) = if light == Light::Bright { (1.0 / 500.0, 800.0) } else { (1.0 / 125.0, 1600.0) };
                    let d = (exposure_s / pe).log2().abs() + (iso / pi).log2().abs();
                    let frame_accuracy = 60.0 - 5.0 * d;
                    cells.push(Cell {
                        light,
                        kind: CellKind::Grid,
                        exposure_s,
                        iso,
                        laps: 16,
                        accuracy: frame_accuracy,
                        frame_accuracy,
                        frames_in_view: 80,
                        mean_confidence: 0.5,
                        mean_luminance: 0.01,
                    });
                }
            }
            cells.push(Cell {
                light,
                kind: CellKind::Arm { iso: 0, exposure: 1 },
                exposure_s: 0.002,
                iso: 3200.0,
                laps: 16,
                accuracy: 40.0,
                frame_accuracy: 41.0,
                frames_in_view: 80,
                mean_confidence: 0.5,
                mean_luminance: 0.01,
            });
        }
        let run = SweepRun {
            cells,
            strategies: vec![(Light::Bright, "L1", 0.00156, 3200.0), (Light::Dark, "AE", 1.0 / 30.0, 3200.0)],
            scenes: 8,
            wall_s: 1.0,
        };
        let dir = std::env::temp_dir().join(format!("ati-sweep-{}", std::process::id()));
        let md = write(&dir, &run, (150.0, 10.0)).unwrap();
        assert!(md.contains("Best grid cell: 1/500 at ISO 800: 60.0 % of frames"), "{md}");
        assert!(md.contains("Best grid cell: 1/125 at ISO 1600"), "{md}");
        assert!(md.contains("| (+0, +1) | 1/500 | 3200 | 41.0 | 40.0 |"), "{md}");
        assert!(md.contains("- L1 applies 1.56 ms at ISO 3200"), "{md}");
        let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + run.cells.len());
        assert!(std::fs::metadata(dir.join("sweep.png")).unwrap().len() > 1000);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
