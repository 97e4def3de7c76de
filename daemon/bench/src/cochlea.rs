//! `atid bench cochlea`: keyword spotting through the smart cochlea (§6.1). Keywords synthesised
//! with espeak-ng (several voices and speeds, resampled with sox) are mixed into real noise
//! (`Noise.wav`), babble made of real speech (`Front_Center.wav`, `Front_Left.wav`) and pink noise,
//! at several speech levels and SNRs, with transient bangs. Passive AGC, L1 alone and L1/L2
//! (trained on some voices, evaluated in infer mode on held-out voices) are compared on keyword
//! accuracy, the SNR the chain achieves and clipping, for each keyword model. Writes `table.md`,
//! `table.csv`, `results.json`, `accuracy.png` and `regret.png`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ati_audio::cochlea::{Cochlea, Strategy};
use ati_audio::experiment::{self, Clip, Corpus, EpisodeResult, Trial};
use ati_audio::kws::{Recogniser, Spotter};
use ati_core::calibration::Mode;

use crate::paired::Paired;
use crate::regret::Credited;
use ati_core::rng::Rng;
use ati_core::{Reflex, Timestamp};
use plotters::prelude::*;
use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum CochleaBenchError {
    #[error(transparent)]
    Kws(#[from] ati_audio::kws::ModelError),
    #[error(transparent)]
    Synth(#[from] ati_audio::synth::SynthError),
    #[error(transparent)]
    Source(#[from] ati_audio::source::SourceError),
    #[error(transparent)]
    Frame(#[from] ati_audio::cochlea::FrameError),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
    #[error("{0}")]
    Io(String),
}

fn io(e: impl std::fmt::Display) -> CochleaBenchError {
    CochleaBenchError::Io(e.to_string())
}

#[derive(Debug, Clone)]
pub struct CochleaOptions {
    pub out: PathBuf,
    pub models: PathBuf,
    pub data: PathBuf,
    /// Model stems (`<models>/<stem>.onnx`).
    pub model_stems: Vec<String>,
    pub train_sessions: usize,
    pub test_sessions: usize,
    pub quick: bool,
    pub seed: u64,
    /// L2's explorer and consolidation rule (the config's `cochlea` modality: what `serve` runs).
    pub strategy: ati_core::calibration::Strategy,
    pub consolidation: ati_core::calibration::Consolidation,
}

pub const TRAIN_VOICES: &[&str] = &["en-us", "en-gb", "en-gb-scotland", "en-us+m3"];
pub const TEST_VOICES: &[&str] = &["en-us+f3", "en-gb-x-rp"];
const SPEEDS: &[u32] = &[130, 160, 190];
const LEVELS: &[f32] = &[-55.0, -42.0, -30.0, -18.0, -8.0];
/// Aurora-2's SNRs (Hirsch & Pearce 2000) from 0 dB up, 15 dB left out, and its clean condition:
/// a loud talker in a quiet room is the only way into the cochlea's (quiet, loud) context.
const SNRS: &[f32] = &[0.0, 5.0, 10.0, 20.0, ati_audio::scenario::CLEAN];
const PER_SESSION: usize = 4;
const BANG_P: f64 = 0.15;
/// Frames between keyword inferences.
const STRIDE: usize = 2;

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub model: String,
    pub strategy: &'static str,
    pub episodes: usize,
    pub accuracy: f64,
    pub by_level: Vec<(f32, f64)>,
    /// Accuracy by input SNR, named as [`snr_label`] names it (JSON has no infinity).
    pub by_snr: Vec<(String, f64)>,
    pub with_bang: f64,
    pub mean_confidence: f64,
    pub snr_gain_db: f64,
    pub clipped_samples: usize,
    pub clipped_episodes: usize,
    pub mean_gain_db: f64,
    pub mean_ns: f64,
}

/// What L2 chose for one context: its gain offset (dB) and suppression level, or nothing (L1).
#[derive(Debug, Clone, Serialize)]
pub struct TableRow {
    pub noise_bin: u16,
    pub speech_bin: u16,
    pub episodes: u32,
    /// Training utterances until the rule first held for this context (to the 4-utterance
    /// session), if it did.
    pub consolidated_after: Option<usize>,
    pub gain_offset_db: Option<f64>,
    pub ns_level: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelRun {
    pub model: String,
    pub keywords: Vec<String>,
    pub train_episodes: usize,
    pub train_accuracy: f64,
    pub consolidated: usize,
    pub contexts: usize,
    /// How well the training reward separates utterances spotted right from wrong (AUC).
    pub reward_auc: Option<f64>,
    /// The spread of one (context, arm)'s training rewards, median over the pairs with ≥ 10
    /// utterances: (the reward's own sd, the sd of what L2 learned from — relative to L1's
    /// setting on the same utterance).
    pub reward_sd: Option<(f64, f64)>,
    /// L2's cumulative pseudo-regret over the training utterances (`regret`).
    #[serde(skip)]
    pub regret: crate::regret::Regret,
    pub table: Vec<TableRow>,
    pub rows: Vec<Summary>,
    /// L1/L2 minus another strategy on the same test utterances: (against, accuracy in
    /// percentage points, SNR gain in dB).
    pub paired: Vec<(&'static str, Option<Paired>, Option<Paired>)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CochleaRun {
    pub runs: Vec<ModelRun>,
    pub clips: usize,
    pub wall_s: f64,
}

fn pct(n: usize, d: usize) -> f64 {
    if d == 0 { 0.0 } else { 100.0 * n as f64 / d as f64 }
}

fn summarise(
    model: &str,
    strategy: Strategy,
    trials: &[Trial],
    res: &[EpisodeResult],
    corpus: &Corpus,
    class_of: &dyn Fn(&str) -> Option<usize>,
) -> Summary {
    let ok = |i: usize| res[i].correct(class_of(&corpus.clips[trials[i].clip].word));
    let frac = |f: &dyn Fn(&Trial) -> bool| {
        let idx: Vec<usize> = (0..trials.len()).filter(|&i| f(&trials[i])).collect();
        pct(idx.iter().filter(|&&i| ok(i)).count(), idx.len())
    };
    let n = res.len().max(1) as f64;
    Summary {
        model: model.into(),
        strategy: strategy.name(),
        episodes: res.len(),
        accuracy: pct((0..res.len()).filter(|&i| ok(i)).count(), res.len()),
        by_level: LEVELS.iter().map(|&l| (l, frac(&|t: &Trial| t.cond.speech_dbfs == l))).collect(),
        by_snr: SNRS.iter().map(|&s| (snr_label(s), frac(&|t: &Trial| t.cond.snr_db == s))).collect(),
        with_bang: frac(&|t: &Trial| t.cond.bang_dbfs.is_some()),
        mean_confidence: res.iter().map(|r| r.confidence).sum::<f64>() / n,
        snr_gain_db: res.iter().map(|r| r.snr_gain_db()).sum::<f64>() / n,
        clipped_samples: res.iter().map(|r| r.clipped).sum(),
        clipped_episodes: res.iter().filter(|r| r.clipped > 0).count(),
        mean_gain_db: res.iter().map(|r| r.mean_gain_db).sum::<f64>() / n,
        mean_ns: res.iter().map(|r| r.mean_ns).sum::<f64>() / n,
    }
}

/// The median over (context, credited arm) pairs with at least 10 training utterances of the
/// sd of their rewards, and of their learned (relative) rewards.
fn reward_spread(res: &[EpisodeResult]) -> Option<(f64, f64)> {
    let mut by: std::collections::BTreeMap<(u16, u16), Vec<(f64, f64)>> = Default::default();
    for r in res {
        if let Some(key) = r.l2 {
            by.entry(key).or_default().push((r.reward(), r.learned()));
        }
    }
    let sd = |x: &[f64]| {
        let n = x.len() as f64;
        let m = x.iter().sum::<f64>() / n;
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    };
    let (mut a, mut b): (Vec<f64>, Vec<f64>) = by
        .values()
        .filter(|v| v.len() >= 10)
        .map(|v| (sd(&v.iter().map(|p| p.0).collect::<Vec<_>>()), sd(&v.iter().map(|p| p.1).collect::<Vec<_>>())))
        .unzip();
    let median = |x: &mut Vec<f64>| {
        x.sort_by(f64::total_cmp);
        x.get(x.len() / 2).copied()
    };
    median(&mut a).zip(median(&mut b))
}

fn corpus(opts: &CochleaOptions, words: &[String]) -> Result<Corpus, CochleaBenchError> {
    let mut c = Corpus::default();
    let speeds: &[u32] = if opts.quick { &SPEEDS[1..2] } else { SPEEDS };
    for w in words {
        for v in TRAIN_VOICES.iter().chain(TEST_VOICES) {
            for &s in speeds {
                c.clips.push(Clip {
                    word: w.clone(),
                    voice: (*v).into(),
                    speed: s,
                    samples: ati_audio::synth::speak(w, v, s)?,
                });
            }
        }
    }
    let mut rng = Rng::seed(opts.seed ^ 0x6e6f697365);
    c.beds.push(("Noise.wav".into(), ati_audio::source::load_wav(&opts.data.join("Noise.wav"))?));
    let talkers = vec![
        ati_audio::source::load_wav(&opts.data.join("Front_Center.wav"))?,
        ati_audio::source::load_wav(&opts.data.join("Front_Left.wav"))?,
    ];
    c.beds.push(("babble".into(), ati_audio::scenario::babble(&talkers, 4, 16_000 * 8, &mut rng)));
    c.beds.push(("pink".into(), ati_audio::scenario::pink_noise(16_000 * 8, &mut rng)));
    Ok(c)
}

fn model_run(
    opts: &CochleaOptions,
    stem: &str,
    reflex: &Reflex,
    bars: &indicatif::MultiProgress,
) -> Result<(ModelRun, usize), CochleaBenchError> {
    let rec = Recogniser::load_named(&opts.models, stem)?;
    let summary = rec.summary.clone();
    let words: Vec<String> = summary.keywords().map(|i| summary.classes[i].clone()).collect();
    let corpus = corpus(opts, &words)?;
    let class_of = |w: &str| summary.class_index(w);
    let split = |voices: &[&str]| -> Vec<usize> {
        (0..corpus.clips.len()).filter(|&i| voices.contains(&corpus.clips[i].voice.as_str())).collect()
    };
    let conds = experiment::Conditions { levels: LEVELS, snrs: SNRS, bang_p: BANG_P, per_session: PER_SESSION };
    let train = experiment::plan(&corpus, &split(TRAIN_VOICES), opts.train_sessions, &conds, opts.seed);
    let test = experiment::plan(&corpus, &split(TEST_VOICES), opts.test_sessions, &conds, opts.seed.wrapping_add(1));
    let mut rows = Vec::new();
    let mut out = ModelRun {
        model: summary.name.clone(),
        keywords: words.clone(),
        train_episodes: train.len(),
        train_accuracy: 0.0,
        consolidated: 0,
        contexts: 0,
        reward_auc: None,
        reward_sd: None,
        regret: crate::regret::Regret::default(),
        table: Vec::new(),
        rows: Vec::new(),
        paired: Vec::new(),
    };
    let mut scored: Vec<(Strategy, Vec<f64>, Vec<f64>)> = Vec::new();
    for strategy in Strategy::ALL {
        let spotter = Spotter::new(Recogniser::load_named(&opts.models, stem)?, STRIDE)?;
        let lc = ati_runtime::LoopConfig {
            strategy: opts.strategy,
            seed: opts.seed,
            mode: Mode::Learn,
            consolidation: opts.consolidation,
        };
        let reference = Spotter::new(Recogniser::load_named(&opts.models, stem)?, STRIDE)?;
        let mut c = Cochlea::new("<embedded mic.toml>", reflex.clone(), strategy, &lc)?
            .with_spotter(spotter)
            .with_reference(reference)?;
        if strategy == Strategy::L1L2 {
            let bar = bars.add(indicatif::ProgressBar::new(train.len() as u64));
            bar.set_message(format!("{stem}: training L2"));
            let mut res = Vec::with_capacity(train.len());
            let mut first: Vec<Option<usize>> = vec![None; usize::from(c.control.l2.bandit.contexts())];
            for chunk in train.chunks(PER_SESSION) {
                res.extend(experiment::run(&mut c, &corpus, chunk, true, &class_of)?);
                bar.inc(chunk.len() as u64);
                for (ctx, f) in first.iter_mut().enumerate() {
                    if f.is_none() && c.control.l2.bandit.table().get(ctx as u16).is_some() {
                        *f = Some(res.len());
                    }
                }
            }
            bar.finish_and_clear();
            let scored: Vec<(f64, bool)> = (0..res.len())
                .map(|i| (res[i].reward(), res[i].correct(class_of(&corpus.clips[train[i].clip].word))))
                .collect();
            out.reward_auc = crate::paired::auc(&scored);
            let credited: Vec<Credited> = res
                .iter()
                .filter_map(|r| {
                    r.l2.map(|(context, realised)| Credited { context, realised, reward: Some(r.learned()) })
                })
                .collect();
            out.reward_sd = reward_spread(&res);
            out.regret = crate::regret::Regret::of(&credited);
            out.train_accuracy = pct(
                (0..res.len()).filter(|&i| res[i].correct(class_of(&corpus.clips[train[i].clip].word))).count(),
                res.len(),
            );
            out.consolidated = c.control.l2.bandit.consolidate(Timestamp::ZERO);
            out.contexts = usize::from(c.control.l2.bandit.contexts());
            let env = c.reflex.envelope();
            let step = env.knobs()[0]
                .grid
                .values()
                .get(1)
                .zip(env.knobs()[0].grid.values().first())
                .map_or(2.0, |(b, a)| b - a);
            let nb = c.control.l2.contexts.dims().last().map_or(1, |d| d.bins());
            for ctx in 0..c.control.l2.bandit.contexts() {
                let pulls = c.control.l2.bandit.stats(ctx).iter().map(|s| s.pulls).sum();
                let chosen = c.control.l2.bandit.table().get(ctx).map(|e| {
                    let o = c.control.l2.arms.offsets(e.arm);
                    let ns_default = env.knobs()[1].grid.value(env.defaults().get(1));
                    (f64::from(o[0]) * step, (ns_default + f64::from(o[1])).clamp(0.0, 4.0))
                });
                out.table.push(TableRow {
                    noise_bin: ctx / nb,
                    speech_bin: ctx % nb,
                    episodes: pulls,
                    consolidated_after: first[usize::from(ctx)],
                    gain_offset_db: chosen.map(|c| c.0),
                    ns_level: chosen.map(|c| c.1),
                });
            }
            c.set_mode(Mode::Infer);
        }
        let res = experiment::run(&mut c, &corpus, &test, false, &class_of)?;
        rows.push(summarise(&summary.name, strategy, &test, &res, &corpus, &class_of));
        let correct = (0..res.len())
            .map(|i| f64::from(u8::from(res[i].correct(class_of(&corpus.clips[test[i].clip].word)))))
            .collect();
        scored.push((strategy, correct, res.iter().map(|r| r.snr_gain_db()).collect()));
    }
    out.rows = rows;
    if let Some((_, ours, ours_snr)) = scored.iter().find(|(s, ..)| *s == Strategy::L1L2) {
        for (s, theirs, theirs_snr) in scored.iter().filter(|(s, ..)| *s != Strategy::L1L2) {
            out.paired.push((
                s.name(),
                Paired::of(ours, theirs).map(|p| p.scaled(100.0)),
                Paired::of(ours_snr, theirs_snr),
            ));
        }
    }
    Ok((out, corpus.clips.len()))
}

pub fn run(opts: &CochleaOptions) -> Result<CochleaRun, CochleaBenchError> {
    let t0 = std::time::Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(|e| io(format!("creating {}: {e}", opts.out.display())))?;
    let reflex = Reflex::from_toml_str("<embedded mic.toml>", ati_core::devices::MIC)?;
    // Each model's run (its own spotters, corpus and L2, one ONNX Runtime thread) is independent
    // of the others': one thread each, results in the order the models were given.
    let bars = indicatif::MultiProgress::new();
    let done: Vec<Result<(ModelRun, usize), CochleaBenchError>> = std::thread::scope(|s| {
        let runs: Vec<_> =
            opts.model_stems.iter().map(|stem| s.spawn(|| model_run(opts, stem, &reflex, &bars))).collect();
        runs.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(io("a model's run panicked")))).collect()
    });
    let mut runs = Vec::new();
    let mut clips = 0;
    for d in done {
        let (r, n) = d?;
        runs.push(r);
        clips += n;
    }
    let run = CochleaRun { runs, clips, wall_s: t0.elapsed().as_secs_f64() };
    write_reports(&opts.out, opts, &run)?;
    Ok(run)
}

/// An SNR as the tables name it: dB, or `clean`.
fn snr_label(snr: f32) -> String {
    if snr.is_finite() { format!("{snr}") } else { "clean".into() }
}

/// An SNR with its unit, for prose and column headings: `20 dB`, `clean`.
fn snr_heading(snr: f32) -> String {
    if snr.is_finite() { format!("{snr} dB") } else { "clean".into() }
}

fn write(path: &Path, text: &str) -> Result<(), CochleaBenchError> {
    let text =
        if path.extension().is_some_and(|e| e == "md") { crate::provenance::headed(text) } else { text.to_string() };
    std::fs::write(path, text).map_err(|e| io(format!("writing {}: {e}", path.display())))
}

fn write_reports(out: &Path, opts: &CochleaOptions, run: &CochleaRun) -> Result<(), CochleaBenchError> {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Smart cochlea: keyword spotting through passive AGC, L1 and L1/L2\n\n{} synthesised clips (espeak-ng, \
            train voices {}, test voices {}, speeds {:?} wpm); noise beds Noise.wav, babble (real speech), pink; \
            speech levels {:?} dBFS, SNRs {}, bangs in {:.0} % of clips; {} test episodes per strategy and model. \
            Wall time {:.1} s.\n",
        run.clips,
        TRAIN_VOICES.join(", "),
        TEST_VOICES.join(", "),
        if opts.quick { &SPEEDS[1..2] } else { SPEEDS },
        LEVELS,
        SNRS.iter().map(|&s| snr_heading(s)).collect::<Vec<_>>().join(", "),
        BANG_P * 100.0,
        run.runs.first().and_then(|r| r.rows.first()).map_or(0, |s| s.episodes),
        run.wall_s
    );
    let mut csv = String::from("model,strategy,episodes,accuracy");
    for l in LEVELS {
        let _ = write!(csv, ",acc_level_{l}");
    }
    for &s in SNRS {
        let _ = write!(csv, ",acc_snr_{}", snr_label(s));
    }
    csv.push_str(",acc_with_bang,mean_confidence,snr_gain_db,clipped_samples,clipped_episodes,mean_gain_db,mean_ns\n");
    for m in &run.runs {
        let _ = writeln!(
            md,
            "## {} (keywords: {})\n\nL2 trained on {} episodes (accuracy while learning {:.1} %), then {} of {} \
                contexts consolidated ((ε, δ)-PAC rule: {}) and used in infer mode.\n",
            m.model,
            m.keywords.join(", "),
            m.train_episodes,
            m.train_accuracy,
            m.consolidated,
            m.contexts,
            opts.consolidation
        );
        md.push_str("| strategy | accuracy (%) |");
        for l in LEVELS {
            let _ = write!(md, " {l} dBFS |");
        }
        for &s in SNRS {
            let _ = write!(md, " SNR {} |", snr_heading(s));
        }
        md.push_str(
            " with bang | SNR gain (dB) | clipped samples (episodes) | mean gain (dB) | mean NS level |\n|---|---:|",
        );
        md.push_str(&"---:|".repeat(LEVELS.len() + SNRS.len() + 5));
        md.push('\n');
        for r in &m.rows {
            let _ = write!(md, "| {} | {:.1} |", r.strategy, r.accuracy);
            let _ = write!(csv, "{},{},{},{:.1}", r.model, r.strategy, r.episodes, r.accuracy);
            for (_, a) in &r.by_level {
                let _ = write!(md, " {a:.1} |");
                let _ = write!(csv, ",{a:.1}");
            }
            for (_, a) in &r.by_snr {
                let _ = write!(md, " {a:.1} |");
                let _ = write!(csv, ",{a:.1}");
            }
            let _ = writeln!(
                md,
                " {:.1} | {:+.2} | {} ({}) | {:+.1} | {:.2} |",
                r.with_bang, r.snr_gain_db, r.clipped_samples, r.clipped_episodes, r.mean_gain_db, r.mean_ns
            );
            let _ = writeln!(
                csv,
                ",{:.1},{:.4},{:.3},{},{},{:.2},{:.3}",
                r.with_bang,
                r.mean_confidence,
                r.snr_gain_db,
                r.clipped_samples,
                r.clipped_episodes,
                r.mean_gain_db,
                r.mean_ns
            );
        }
        let _ = writeln!(
            md,
            "\nThe reward (keyword confidence + 0.02 × SNR gained) separates the training utterances spotted right \
                from those spotted wrong with AUC {}.",
            m.reward_auc.map_or("-".to_string(), |a| format!("{a:.3}"))
        );
        if let Some((own, rel)) = m.reward_sd {
            let _ = writeln!(
                md,
                "\nL2 learns from the reward minus L1's own setting's on the same utterance. Spread of one (context, \
                    arm)'s training rewards (median sd over pairs with ≥ 10 utterances): {own:.3} for the reward \
                    itself, {rel:.3} for the relative reward."
            );
        }
        let (total, slope) = m.regret.summary();
        let _ = writeln!(
            md,
            "\nL2's cumulative pseudo-regret over training: {total:.1} reward units after {} utterances, {slope:.4} \
                per utterance over the last tenth (`regret.png`; arms' means shrunk toward their context's, {:.1} \
                with the raw means).",
            m.regret.curve.len(),
            m.regret.raw_total
        );
        md.push_str(
            "\nPaired differences, L1/L2 minus each strategy on the same test utterances (95 % CI):\n\n| \
            against | accuracy (pp) | SNR gain (dB) |\n|---|---:|---:|\n",
        );
        for (against, acc, snr) in &m.paired {
            let cell = |p: &Option<Paired>, d| p.map_or("-".to_string(), |p| p.text(d));
            let _ = writeln!(md, "| {against} | {} | {} |", cell(acc, 1), cell(snr, 2));
        }
        md.push_str(
            "\nL2's table (noise bin 0 quiet … 2 noisy; speech bin 0 quiet talker … 2 loud):\n\n| noise | \
            speech | episodes | consolidated after (utterances) | gain offset (dB) | NS level \
            |\n|---:|---:|---:|---:|---:|---:|\n",
        );
        for t in &m.table {
            let (n, s, e) = (t.noise_bin, t.speech_bin, t.episodes);
            let after = t.consolidated_after.map_or("never".to_string(), |a| a.to_string());
            match (t.gain_offset_db, t.ns_level) {
                (Some(g), Some(l)) => {
                    let _ = writeln!(md, "| {n} | {s} | {e} | {after} | {g:+.0} | {l:.0} |");
                }
                _ => {
                    let _ = writeln!(md, "| {n} | {s} | {e} | {after} | (L1) | (L1) |");
                }
            }
        }
        md.push('\n');
    }
    write(&out.join("table.md"), &md)?;
    write(&out.join("table.csv"), &csv)?;
    write(&out.join("results.json"), &serde_json::to_string_pretty(run).map_err(io)?)?;
    chart(&out.join("accuracy.png"), run)?;
    let series: Vec<(String, Vec<f64>)> = run.runs.iter().map(|m| (m.model.clone(), m.regret.curve.clone())).collect();
    crate::regret::plot(&out.join("regret.png"), "L1/L2 training", &series).map_err(io)?;
    Ok(())
}

/// Where the accuracy chart draws the clean condition on its SNR axis.
const CLEAN_AT_DB: f64 = 30.0;

/// Accuracy against SNR, one line per strategy, one panel per model.
fn chart(path: &Path, run: &CochleaRun) -> Result<(), CochleaBenchError> {
    crate::chart::fonts().map_err(io)?;
    let root = BitMapBackend::new(path, (1000, 420 * run.runs.len().max(1) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(io)?;
    let panels = root.split_evenly((run.runs.len().max(1), 1));
    let colors = [RGBColor(120, 120, 120), BLUE, RED];
    for (panel, m) in panels.iter().zip(&run.runs) {
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(32)
            .y_label_area_size(50)
            .caption(format!("{}: keyword accuracy on held-out voices", m.model), ("sans-serif", 18))
            .build_cartesian_2d(-1f64..(CLEAN_AT_DB + 1.0), 0f64..100f64)
            .map_err(io)?;
        chart
            .configure_mesh()
            .x_desc(format!("input SNR (dB; clean drawn at {CLEAN_AT_DB})"))
            .y_desc("accuracy (%)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(io)?;
        for (r, color) in m.rows.iter().zip(colors) {
            let pts: Vec<(f64, f64)> = SNRS
                .iter()
                .zip(&r.by_snr)
                .map(|(s, (_, a))| (if s.is_finite() { f64::from(*s) } else { CLEAN_AT_DB }, *a))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(io)?
                .label(format!("{} ({:.1} %)", r.strategy, r.accuracy))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 3, color.filled()))).map_err(io)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(io)?;
    }
    root.present().map_err(io)
}
