//! Reports of a lap run: `table.md` (shaped like the paper's Table 4), `table.csv`,
//! `results.json`, `learning_curve.png` (Fig. 5), and the τ-ablation and alternating-light outputs.

use std::fmt::Write as _;
use std::path::Path;

use ati_camera::experiment::{Inference, Sensing};
use ati_camera::lap::LapRule;
use ati_core::Metric;
use plotters::prelude::*;
use serde::Serialize;

use crate::chart::fonts;
use crate::laps::{BenchError, ConfigResult, LapsRun, matrix};

fn io(e: impl std::fmt::Display) -> BenchError {
    BenchError::Io(e.to_string())
}

fn write(path: &Path, text: &str) -> Result<(), BenchError> {
    let text =
        if path.extension().is_some_and(|e| e == "md") { crate::provenance::headed(text) } else { text.to_string() };
    std::fs::write(path, text).map_err(|e| BenchError::Io(format!("writing {}: {e}", path.display())))
}

/// Net accuracy gained per L4 call: (laps right with L3-L4 − laps right with L3) / L4 calls.
fn escalation_utility(run: &LapsRun, rule: &LapRule, sensing: Sensing) -> Option<f64> {
    let rig = &run.rig;
    let (mut gained, mut calls) = (0i64, 0i64);
    for (ph, l) in &run.laps {
        if ph != "eval" || l.sensing != sensing {
            continue;
        }
        let scene = &run.scenes[l.scene];
        let a = rig.outcome(scene, l, Inference::L3, rule);
        let b = rig.outcome(scene, l, Inference::L3L4, rule);
        gained += i64::from(b.correct) - i64::from(a.correct);
        calls += i64::from(b.l4_called);
    }
    (calls > 0).then(|| gained as f64 / calls as f64)
}

#[derive(Serialize)]
struct Results<'a> {
    seed: u64,
    laps_per_scene: usize,
    train_scene: &'a str,
    training_laps: usize,
    consolidated_contexts: usize,
    wall_s: f64,
    scenes: Vec<&'a str>,
    configs: &'a [ConfigResult],
    escalation_utility: Vec<(&'static str, Option<f64>)>,
    training: &'a [crate::laps::TrainPoint],
    table: &'a ati_core::calibration::table::LookupTable,
}

/// Writes the main run's files into `out`; returns the Markdown table.
pub fn write_matrix(out: &Path, run: &LapsRun, rule: &LapRule) -> Result<String, BenchError> {
    std::fs::create_dir_all(out).map_err(io)?;
    let rig = &run.rig;
    let configs = matrix(run, rule);
    let names: Vec<&str> = run.scenes.iter().map(|s| s.name.as_str()).collect();
    let mut md = String::new();
    let per_scene_laps = configs.first().map_or(0, |c| c.laps / names.len().max(1));
    let _ = writeln!(
        md,
        "Accuracy (%) per scene, total (mean over scenes) and L4 call rate (% of laps); {} laps per scene, seed {}.\n",
        per_scene_laps, rig.cfg.seed
    );
    let _ = writeln!(md, "| Method | Config | {} | Total | L4 call rate |", names.join(" | "));
    let _ = writeln!(md, "|---|---|{}---:|---:|", "---:|".repeat(names.len()));
    for c in &configs {
        let method = if matches!(c.sensing, "AE" | "EIS") { "Baseline" } else { "ATI" };
        let cells: Vec<String> = c.per_scene.iter().map(|a| format!("{a:.1}")).collect();
        let rate = if c.inference == "L3" { "-".to_string() } else { format!("{:.1}", c.l4_call_rate) };
        let _ = writeln!(
            md,
            "| {method} | {}-{} | {} | {:.1} | {rate} |",
            c.sensing,
            c.inference,
            cells.join(" | "),
            c.total
        );
    }
    let l4 = match &rig.cfg.network {
        None => format!("L4 round trip {} ms", rig.cfg.l4_latency_s * 1e3),
        Some(n) => format!(
            "L4 over a simulated network ({n}: round trip log-normal, loss per request, the {}×{} capture's transfer \
                at the bandwidth) plus {} ms of L4 inference; lost or late answers dropped",
            rig.cfg.width * rig.cfg.l4_scale,
            rig.cfg.height * rig.cfg.l4_scale,
            rig.cfg.l4_inference_s * 1e3
        ),
    };
    let _ = writeln!(
        md,
        "\nBeyond accuracy (simulated time; L3 {} ms, {l4}; deadline = end of the next lap):\n",
        rig.cfg.l3_latency_s * 1e3
    );
    if let Some(r) = &run.remote_l4 {
        let _ = writeln!(
            md,
            "L4 answers came from `{}` (model `{}`, Open Inference Protocol v2): {} answered, {} without an answer; \
                wall-clock round trip mean {:.1} ms, p95 {:.1} ms (time above is still the simulated one).\n",
            r.url, r.model, r.answered, r.failed, r.mean_ms, r.p95_ms
        );
    }
    let _ =
        writeln!(md, "| Config | mean time to decision (s) | deadline misses (%) | L4 answers dropped (% of calls) |");
    let _ = writeln!(md, "|---|---:|---:|---:|");
    for c in &configs {
        let _ = writeln!(
            md,
            "| {}-{} | {:.2} | {:.1} | {:.1} |",
            c.sensing, c.inference, c.mean_decision_s, c.deadline_miss_rate, c.l4_drop_rate
        );
    }
    let utility: Vec<(&'static str, Option<f64>)> =
        Sensing::ALL.iter().map(|s| (s.name(), escalation_utility(run, rule, *s))).collect();
    let _ = writeln!(md, "\nEscalation utility (L3-L4 vs L3: net laps gained per L4 call):\n");
    for (s, u) in &utility {
        let _ = writeln!(md, "- {s}: {}", u.map_or("no L4 calls".to_string(), |u| format!("{u:+.3}")));
    }
    let _ = writeln!(
        md,
        "\nL2: trained {} laps on `{}` in the dark; {} of {} contexts consolidated.",
        run.training.len(),
        names[run.train_scene],
        run.consolidated,
        run.table.contexts
    );
    md.push_str(&training_summary(run));
    md.push_str(&paired_table(run, rule));
    md.push_str(&reward_terms(run, rule));
    write(&out.join("table.md"), &md)?;

    let mut csv = format!("sensing,inference,{},total,l4_call_rate\n", names.join(","));
    for c in &configs {
        let cells: Vec<String> = c.per_scene.iter().map(|a| format!("{a:.1}")).collect();
        let _ = writeln!(csv, "{},{},{},{:.1},{:.1}", c.sensing, c.inference, cells.join(","), c.total, c.l4_call_rate);
    }
    write(&out.join("table.csv"), &csv)?;

    let results = Results {
        seed: rig.cfg.seed,
        laps_per_scene: per_scene_laps,
        train_scene: names[run.train_scene],
        training_laps: run.training.len(),
        consolidated_contexts: run.consolidated,
        wall_s: run.wall_s,
        scenes: names.clone(),
        configs: &configs,
        escalation_utility: utility,
        training: &run.training,
        table: &run.table,
    };
    write(&out.join("results.json"), &serde_json::to_string_pretty(&results).map_err(io)?)?;
    write(&out.join("l2_table.json"), &serde_json::to_string_pretty(&run.table).map_err(io)?)?;
    learning_curve(&out.join("learning_curve.png"), run)?;
    Ok(md)
}

/// Per trained context: its laps, when the rule first held and what it chose.
fn training_summary(run: &LapsRun) -> String {
    let mut md = String::from(
        "\n| context | laps | consolidated after lap | table arm | its mean reward |\n|---:|---:|---:|---:|---:|\n",
    );
    let mut contexts: Vec<u16> = run.training.iter().map(|p| p.context).collect();
    contexts.sort_unstable();
    contexts.dedup();
    for c in contexts {
        let laps = run.training.iter().filter(|p| p.context == c).count();
        let first = run
            .training
            .iter()
            .position(|p| p.context == c && p.consolidated)
            .map_or("never".to_string(), |i| (i + 1).to_string());
        let (arm, value) = run
            .table
            .get(c)
            .map_or(("-".to_string(), "-".to_string()), |e| (e.arm.to_string(), format!("{:.3}", e.value)));
        let _ = writeln!(md, "| {c} | {laps} | {first} | {arm} | {value} |");
    }
    md
}

/// L1/L2 against L1 and the vendor baselines, lap by lap on the same (scene, light, lap): the
/// mean difference in accuracy (percentage points) with its 95 % interval.
fn paired_table(run: &LapsRun, rule: &LapRule) -> String {
    use crate::paired::Paired;
    let rig = &run.rig;
    let correct = |sensing: Sensing, inference: Inference| -> std::collections::BTreeMap<(usize, u64), f64> {
        run.laps
            .iter()
            .filter(|(ph, l)| ph == "eval" && l.sensing == sensing)
            .map(|(_, l)| {
                ((l.scene, l.lap), f64::from(u8::from(rig.outcome(&run.scenes[l.scene], l, inference, rule).correct)))
            })
            .collect()
    };
    let mut md = String::from(
        "\nPaired differences, L1/L2 minus each strategy on the same laps (percentage points of accuracy, 95 % \
            CI):\n\n| inference | vs L1 | vs AE | vs EIS | laps |\n|---|---:|---:|---:|---:|\n",
    );
    for inference in Inference::ALL {
        let ours = correct(Sensing::L1L2, inference);
        let mut cells = Vec::new();
        let mut n = 0;
        for other in [Sensing::L1, Sensing::Ae, Sensing::Eis] {
            let theirs = correct(other, inference);
            let (a, b): (Vec<f64>, Vec<f64>) = ours.iter().filter_map(|(k, v)| theirs.get(k).map(|w| (*v, *w))).unzip();
            n = n.max(a.len());
            cells.push(Paired::of(&a, &b).map_or("-".to_string(), |p| p.scaled(100.0).text(1)));
        }
        let _ = writeln!(md, "| {} | {} | {n} |", inference.name(), cells.join(" | "));
    }
    md
}

/// The lap bench's training laps as credited episodes.
pub fn cumulative_regret(pts: &[crate::laps::TrainPoint]) -> Vec<(f64, f64)> {
    let eps: Vec<crate::regret::Credited> = pts
        .iter()
        .map(|p| crate::regret::Credited { context: p.context, realised: p.realised, reward: p.reward })
        .collect();
    pts.iter().zip(crate::regret::cumulative(&eps)).map(|(p, r)| (p.lap as f64, r)).collect()
}

/// How the lap reward's terms, and the alternatives to its confidence term, track what the reward
/// stands for — the lap being right on the L3 path — over the held-out laps of every strategy, in
/// the dark and in the bright: the AUC of L3's peak confidence, of its margin over the runner-up,
/// and of the raw Laplacian variance of that frame; and, on the laps where L4 answered on that
/// frame, the peak confidence against L3's probability of L4's label.
fn reward_terms(run: &LapsRun, rule: &LapRule) -> String {
    use crate::paired::auc;
    use ati_camera::track::Light;
    let mut md = String::from(
        "\nThe reward's terms, and alternatives to its confidence term, against lap correctness (L3 path, held-out \
            laps of all strategies; AUC, 0.5 = no information):\n\n\
         | light | laps | peak L3 confidence | its margin | Laplacian variance of that frame | its mean | laps with \
             L4's answer | peak confidence there | L3's probability of L4's label |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let f = |a: Option<f64>| a.map_or("-".to_string(), |a| format!("{a:.3}"));
    for light in [Light::Dark, Light::Bright] {
        // (confidence, margin, variance, L3's probability of L4's label, right)
        let laps: Vec<(f64, f64, f64, Option<f64>, bool)> = run
            .laps
            .iter()
            .filter(|(ph, l)| ph == "eval" && l.light == light)
            .filter_map(|(_, l)| {
                l.best.map(|(_, p, var)| {
                    let right = run.rig.outcome(&run.scenes[l.scene], l, Inference::L3, rule).correct;
                    (
                        f64::from(p.confidence),
                        f64::from(p.margin.unwrap_or(0.0)),
                        var,
                        l.l3_prob_of_l4.map(f64::from),
                        right,
                    )
                })
            })
            .collect();
        let conf = auc(&laps.iter().map(|x| (x.0, x.4)).collect::<Vec<_>>());
        let margin = auc(&laps.iter().map(|x| (x.1, x.4)).collect::<Vec<_>>());
        let var = auc(&laps.iter().map(|x| (x.2, x.4)).collect::<Vec<_>>());
        let with_l4: Vec<&(f64, f64, f64, Option<f64>, bool)> = laps.iter().filter(|x| x.3.is_some()).collect();
        let conf_l4 = auc(&with_l4.iter().map(|x| (x.0, x.4)).collect::<Vec<_>>());
        let agree = auc(&with_l4.iter().map(|x| (x.3.unwrap_or(0.0), x.4)).collect::<Vec<_>>());
        let mean_var = laps.iter().map(|x| x.2).sum::<f64>() / laps.len().max(1) as f64;
        let _ = writeln!(
            md,
            "| {light:?} | {} | {} | {} | {} | {mean_var:.0} | {} | {} | {} |",
            laps.len(),
            f(conf),
            f(margin),
            f(var),
            with_l4.len(),
            f(conf_l4),
            f(agree)
        );
    }
    md
}

/// Fig. 5: exposure, ISO and confidence (per lap and rolling mean) over the training laps, and the
/// cumulative regret.
pub fn learning_curve(path: &Path, run: &LapsRun) -> Result<(), BenchError> {
    fonts().map_err(io)?;
    let pts = &run.training;
    let n = pts.len().max(2) as f64;
    let root = BitMapBackend::new(path, (1000, 960)).into_drawing_area();
    root.fill(&WHITE).map_err(io)?;
    let panels = root.split_evenly((4, 1));
    let window = 20usize;
    let rolling: Vec<(f64, f64)> = (0..pts.len())
        .map(|i| {
            let lo = i.saturating_sub(window - 1);
            let s: f64 = pts[lo..=i].iter().map(|p| p.max_confidence).sum();
            (i as f64, s / (i - lo + 1) as f64)
        })
        .collect();
    type Series<'a> = (&'a str, Vec<(f64, f64)>, RGBColor);
    let series: [Series; 4] = [
        ("exposure (ms)", pts.iter().map(|p| (p.lap as f64, p.mean_exposure_s * 1e3)).collect(), BLUE),
        ("ISO", pts.iter().map(|p| (p.lap as f64, p.mean_iso)).collect(), GREEN),
        ("max L3 confidence", pts.iter().map(|p| (p.lap as f64, p.max_confidence)).collect(), BLACK),
        ("cumulative regret (est.)", cumulative_regret(pts), RED),
    ];
    for (panel, (name, data, color)) in panels.iter().zip(series.iter()) {
        let ymax =
            data.iter().map(|p| p.1).fold(0.0f64, f64::max).max(if *name == "max L3 confidence" { 1.0 } else { 1e-6 })
                * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .caption(
                format!("L2 training on `{}` (dark): {name}", run.scenes[run.train_scene].name),
                ("sans-serif", 16),
            )
            .build_cartesian_2d(0f64..n, 0f64..ymax)
            .map_err(io)?;
        chart.configure_mesh().x_desc("lap").label_style(("sans-serif", 12)).draw().map_err(io)?;
        chart.draw_series(data.iter().map(|(x, y)| Circle::new((*x, *y), 2, color.filled()))).map_err(io)?;
        if *name == "max L3 confidence" {
            chart
                .draw_series(LineSeries::new(rolling.iter().copied(), RED.stroke_width(2)))
                .map_err(io)?
                .label(format!("rolling mean ({window} laps)"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
            chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(io)?;
        }
    }
    root.present().map_err(io)
}

/// §5.4: L1/L2-L3-L4 and AE-L3-L4 accuracy and escalation rate for τ_conf from 0.3 to 0.9.
pub fn write_ablation(out: &Path, run: &LapsRun, rule: &LapRule) -> Result<String, BenchError> {
    fonts().map_err(io)?;
    let taus: Vec<f64> = (3..=9).map(|t| f64::from(t) / 10.0).collect();
    let mut rows = Vec::new();
    for sensing in [Sensing::Ae, Sensing::L1L2] {
        for &tau in &taus {
            let r = LapRule { tau_conf: tau, ..*rule };
            let m = matrix(run, &r);
            if let Some(c) = m.iter().find(|c| c.sensing == sensing.name() && c.inference == "L3-L4") {
                rows.push((sensing.name(), tau, c.total, c.l4_call_rate));
            }
        }
    }
    let mut md = String::from("| Config | τ_conf | accuracy (%) | escalation rate (%) |\n|---|---:|---:|---:|\n");
    let mut csv = String::from("sensing,tau_conf,accuracy,escalation_rate\n");
    for (s, t, a, e) in &rows {
        let _ = writeln!(md, "| {s}-L3-L4 | {t:.1} | {a:.1} | {e:.1} |");
        let _ = writeln!(csv, "{s},{t:.1},{a:.1},{e:.1}");
    }
    write(&out.join("ablation_tau.md"), &md)?;
    write(&out.join("ablation_tau.csv"), &csv)?;
    let png = out.join("ablation_tau.png");
    let root = BitMapBackend::new(&png, (1000, 400)).into_drawing_area();
    root.fill(&WHITE).map_err(io)?;
    let (l, r) = root.split_horizontally(500);
    for (panel, idx, name) in [(l, 0usize, "accuracy (%)"), (r, 1, "escalation rate (%)")] {
        let mut chart = ChartBuilder::on(&panel)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .caption(format!("L3-L4 {name} vs τ_conf"), ("sans-serif", 16))
            .build_cartesian_2d(0.25f64..0.95, 0f64..100.0)
            .map_err(io)?;
        chart.configure_mesh().x_desc("τ_conf").label_style(("sans-serif", 12)).draw().map_err(io)?;
        for (s, color) in [("AE", BLUE), ("L1/L2", RED)] {
            let pts: Vec<(f64, f64)> =
                rows.iter().filter(|x| x.0 == s).map(|x| (x.1, if idx == 0 { x.2 } else { x.3 })).collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(io)?
                .label(format!("{s}-L3-L4"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 3, color.filled()))).map_err(io)?;
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(io)?;
    }
    root.present().map_err(io)?;
    Ok(md)
}

/// §5.5: AE vs ATI under alternating light — L3 accuracy, L4 call rate, final accuracy, and traces.
pub fn write_alternating(out: &Path, run: &LapsRun, rule: &LapRule) -> Result<String, BenchError> {
    std::fs::create_dir_all(out).map_err(io)?;
    fonts().map_err(io)?;
    let rig = &run.rig;
    let scene = &run.scenes[run.train_scene];
    let mut md = format!(
        "Alternating light (dark < {} lux / bright {} lux, switching at every lap) on `{}`:\n\n| Sensing | L3 \
            accuracy (%) | L4 call rate (%) | L3-L4 accuracy (%) |\n|---|---:|---:|---:|\n",
        rig.cfg.track.dark_lux, rig.cfg.track.bright_lux, scene.name
    );
    let mut csv = String::from("sensing,l3_accuracy,l4_call_rate,l3_l4_accuracy\n");
    for (sensing, label) in [(Sensing::Ae, "AE"), (Sensing::L1L2, "ATI (L1/L2)")] {
        let laps: Vec<_> =
            run.laps.iter().filter(|(ph, l)| ph == "alternating" && l.sensing == sensing).map(|(_, l)| l).collect();
        let n = laps.len().max(1) as f64;
        let l3 = laps.iter().filter(|l| rig.outcome(scene, l, Inference::L3, rule).correct).count() as f64 / n * 100.0;
        let hy: Vec<_> = laps.iter().map(|l| rig.outcome(scene, l, Inference::L3L4, rule)).collect();
        let calls = hy.iter().filter(|o| o.l4_called).count() as f64 / n * 100.0;
        let fin = hy.iter().filter(|o| o.correct).count() as f64 / n * 100.0;
        let _ = writeln!(md, "| {label} | {l3:.1} | {calls:.1} | {fin:.1} |");
        let _ = writeln!(csv, "{},{l3:.1},{calls:.1},{fin:.1}", sensing.name());
    }
    write(&out.join("alternating.md"), &md)?;
    write(&out.join("alternating.csv"), &csv)?;
    // Fig. 9a: per-frame traces of the first laps.
    let png = out.join("alternating.png");
    let root = BitMapBackend::new(&png, (1000, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(io)?;
    let panels = root.split_evenly((4, 1));
    type Pick = fn(&ati_camera::experiment::FrameRecord) -> Option<f64>;
    let picks: [(&str, Pick); 4] = [
        ("lux", |f| Some(f.lux_reading)),
        ("exposure (ms)", |f| Some(f.exposure_s * 1e3)),
        ("ISO", |f| Some(f.iso)),
        ("sharpness", |f| f.qv.and_then(|q| q.get(Metric::Sharpness))),
    ];
    let laps_shown = 8u64;
    for (panel, (name, pick)) in panels.iter().zip(picks) {
        let mut all = Vec::new();
        for (sensing, color) in [(Sensing::Ae, BLUE), (Sensing::L1L2, BLACK)] {
            let pts: Vec<(f64, f64)> = run
                .laps
                .iter()
                .filter(|(ph, l)| ph == "alternating" && l.sensing == sensing && l.lap < 10_000 + laps_shown)
                .flat_map(|(_, l)| {
                    let t0 = (l.lap - 10_000) as f64 * rig.cfg.track.lap_s;
                    l.frames
                        .iter()
                        .filter_map(move |f| pick(f).map(|v| (t0 + f64::from(f.index) / rig.cfg.track.fps, v)))
                })
                .collect();
            all.push((sensing, color, pts));
        }
        let ymax = all.iter().flat_map(|a| a.2.iter().map(|p| p.1)).fold(1e-6f64, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .margin(6)
            .x_label_area_size(24)
            .y_label_area_size(55)
            .caption(name, ("sans-serif", 14))
            .build_cartesian_2d(0f64..laps_shown as f64 * rig.cfg.track.lap_s, 0f64..ymax)
            .map_err(io)?;
        chart.configure_mesh().x_desc("s").label_style(("sans-serif", 11)).draw().map_err(io)?;
        for (sensing, color, pts) in all {
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(1)))
                .map_err(io)?
                .label(if sensing == Sensing::Ae { "AE" } else { "ATI" })
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(io)?;
    }
    root.present().map_err(io)?;
    Ok(md)
}
