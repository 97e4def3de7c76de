//! `atid bench laps --camera adb`: the lap protocol on a camera that is not simulated — a phone
//! over adb, or any camera backend with an automatic mode of its own ([`Backend::sensor_auto`]).
//!
//! It drives the modality's runtime loop ([`Modality::tick`], what `atid serve` runs) in real time
//! at the backend's period, in two phases:
//!
//! 1. **Training**: `train_episodes` episodes in learn mode, with the modality's configured
//!    strategy and consolidation rule (the consolidation rule runs after every episode).
//! 2. **Evaluation**: `blocks` blocks of the three sensing conditions — the sensor's own AE,
//!    L1 alone (infer mode, empty table: the zero arm everywhere), L1/L2 (the trained table,
//!    frozen: infer mode) — in an order rotated from block to block, so that a drift of the scene
//!    or the light falls on every condition alike. Each condition runs one warm-up episode that
//!    is not scored (a phone applies settings a few frames late, AE converges, and L1/L2 needs a
//!    previous episode for its context), then one scored episode.
//!
//! An episode is scored by the backend's lap reward (§4.3, the reward L2 learns from) and, when
//! the bench is told what the camera is pointed at (`labels`), by L3's accuracy on the frames it
//! classified and by whether the most confident frame is right (the lap outcome of §5.3). The
//! conditions are compared as paired differences over the blocks with 95 % intervals.
//!
//! [`Backend::sensor_auto`]: ati_runtime::Backend::sensor_auto

use std::time::Instant;

use ati_core::Timestamp;
use ati_core::calibration::Mode;
use ati_core::qv::Metric;
use ati_runtime::{Bus, DecisionRow, Gauges, Modality, RouterConfig, gauge};
use serde::Serialize;

use crate::laps::BenchError;
use crate::paired::Paired;
use crate::regret::{self, Credited};

#[derive(Debug, Clone)]
pub struct DeviceOptions {
    pub train_episodes: u64,
    pub blocks: u64,
    /// Accepted L3 labels (ImageNet short names, as `data/scenes/scenes.toml` writes them);
    /// empty: no accuracy, the lap reward only.
    pub labels: Vec<String>,
    pub progress: bool,
}

/// A sensing condition of the evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Condition {
    /// The sensor's own automatic exposure (L1 decides, nothing it decides is sent).
    Ae,
    /// L1's rule alone (L2's zero arm).
    L1,
    /// L1 with the trained L2 table, frozen.
    L1L2,
}

impl Condition {
    pub const ALL: [Condition; 3] = [Condition::Ae, Condition::L1, Condition::L1L2];
    pub fn name(self) -> &'static str {
        match self {
            Condition::Ae => "AE",
            Condition::L1 => "L1",
            Condition::L1L2 => "L1/L2",
        }
    }
}

/// What one episode measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Tally {
    pub ticks: u64,
    pub frames_classified: u64,
    pub frames_correct: u64,
    /// The most confident frame's label and confidence.
    pub best: Option<(String, f32)>,
    /// L1's enforced exposure and ISO (under AE: what it would have sent).
    pub exposure_s_sum: f64,
    pub iso_sum: f64,
    pub settings: u64,
    /// The QV's sharpness and mean luminance of the measured frames (as the phone exposed them).
    pub sharpness_sum: f64,
    pub luminance_sum: f64,
    pub measured: u64,
    /// The exposure and ISO the sensor reported applying to the measured frames (backends
    /// with the [`gauge`] names; under AE: what the phone's AE chose).
    pub applied_exposure_s_sum: f64,
    pub applied_iso_sum: f64,
    pub applied: u64,
    pub clamped: u64,
    /// Ticks on which the backend failed (the loop went on).
    pub errors: u64,
}

impl Tally {
    pub fn accuracy(&self) -> Option<f64> {
        (self.frames_classified > 0).then(|| self.frames_correct as f64 / self.frames_classified as f64)
    }
    pub fn mean_setting(&self) -> (f64, f64) {
        let n = self.settings.max(1) as f64;
        (self.exposure_s_sum / n, self.iso_sum / n)
    }
    /// Mean applied (exposure s, ISO) of the measured frames whose capture result was known.
    pub fn mean_applied(&self) -> Option<(f64, f64)> {
        let n = self.applied as f64;
        (self.applied > 0).then(|| (self.applied_exposure_s_sum / n, self.applied_iso_sum / n))
    }
    /// Mean (sharpness, luminance) of the measured frames.
    pub fn mean_quality(&self) -> Option<(f64, f64)> {
        let n = self.measured as f64;
        (self.measured > 0).then(|| (self.sharpness_sum / n, self.luminance_sum / n))
    }
}

/// One scored (or training) episode.
#[derive(Debug, Clone, Serialize)]
pub struct Scored {
    pub condition: Condition,
    /// The evaluation block (`None` in training).
    pub block: Option<u64>,
    pub context: u16,
    pub arm: u16,
    pub realised: u16,
    /// L2's probability of choosing `arm` (1 for a deterministic choice).
    pub propensity: f64,
    /// When the episode began, s since the run began.
    pub at_s: f64,
    pub reward: Option<f64>,
    pub tally: Tally,
    /// Whether the most confident frame's label is accepted (with labels).
    pub best_correct: Option<bool>,
    /// After a training episode: whether its context held a table entry.
    pub consolidated: bool,
    /// The loop's decision row for the episode, as `serve` logs it (none if nothing was decided).
    #[serde(skip)]
    pub decision: Option<DecisionRow>,
}

/// A whole run.
#[derive(Debug, Clone, Serialize)]
pub struct DeviceRun {
    pub modality: String,
    pub backend: &'static str,
    pub ticks_per_episode: u64,
    pub period_s: f64,
    pub labels: Vec<String>,
    pub training: Vec<Scored>,
    /// Contexts the training met, and how many of them hold a table entry at its end.
    pub contexts_trained: usize,
    pub consolidated: usize,
    pub evaluation: Vec<Scored>,
    /// The unscored warm-up episode before each scored one (logged with the rest).
    pub warmups: Vec<Scored>,
    pub wall_s: f64,
    /// L2 as training left it (learn mode; the table the L1/L2 condition ran, frozen).
    #[serde(skip)]
    pub trained: ati_core::calibration::Calibration,
}

/// The paired comparisons of the evaluation: (metric, A, B, A − B over the blocks).
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub metric: &'static str,
    pub a: &'static str,
    pub b: &'static str,
    pub paired: Option<Paired>,
}

/// One condition's scored episodes: means over them (accuracies in %).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub episodes: usize,
    pub reward: Option<f64>,
    pub frame_accuracy: Option<f64>,
    pub lap_correct: Option<f64>,
    pub sharpness: Option<f64>,
    pub luminance: Option<f64>,
    /// What L1 enforced (under AE: would have sent).
    pub l1_exposure_ms: f64,
    pub l1_iso: f64,
    /// What the sensor reported applying to the measured frames (`None`: it does not say).
    pub applied_exposure_ms: Option<f64>,
    pub applied_iso: Option<f64>,
}

/// Drives `m` through training and the evaluation blocks (blocking: real time at the backend's
/// period). The modality's L2 is replaced by a fresh one in learn mode first.
pub fn run(m: &Modality, bus: &Bus, router: RouterConfig, opts: &DeviceOptions) -> Result<DeviceRun, BenchError> {
    if opts.blocks < 2 {
        return Err(BenchError::Invalid("--blocks must be at least 2 (a paired interval needs two pairs)".into()));
    }
    if !m.backend().sensor_auto(false) {
        return Err(BenchError::Invalid(format!(
            "the `{}` backend has no automatic mode of its own: nothing to compare L1 and L1/L2 against",
            m.caps.kind
        )));
    }
    let started = Instant::now();
    let knobs = {
        let c = m.control();
        let env = c.reflex.envelope();
        (env.knob_index("exposure"), env.knob_index("iso"))
    };
    let gauges = m.backend().gauges();
    let mut driver = Driver { m, bus, router, started, tick: 0, labels: &opts.labels, knobs, gauges };
    let fresh = {
        let c = m.control();
        let mut l2 = c.l2.clone();
        l2.bandit.reset();
        l2
    };
    // Training: learn mode from nothing.
    {
        let mut c = m.control();
        c.l2 = fresh.clone();
        c.l2.bandit.set_mode(Mode::Learn);
    }
    let total = opts.train_episodes + opts.blocks * 6;
    let pb = crate::laps::progress(total, "device", opts.progress);
    let mut training = Vec::new();
    for _ in 0..opts.train_episodes {
        let mut s = driver.episode(Condition::L1L2, None)?;
        s.consolidated = m.control().l2.bandit.table().get(s.context).is_some();
        training.push(s);
        pb.inc(1);
    }
    let learned = m.control().l2.clone();
    let (trained, contexts_trained, consolidated) = {
        let mut l2 = learned.clone();
        l2.bandit.set_mode(Mode::Infer);
        let mut met: Vec<u16> = training.iter().map(|s| s.context).collect();
        met.sort_unstable();
        met.dedup();
        let consolidated = met.iter().filter(|&&ctx| l2.bandit.table().get(ctx).is_some()).count();
        (l2, met.len(), consolidated)
    };
    let mut l1_only = fresh;
    l1_only.bandit.set_mode(Mode::Infer);

    let (mut evaluation, mut warmups) = (Vec::new(), Vec::new());
    for block in 0..opts.blocks {
        for k in 0..3 {
            let cond = Condition::ALL[((block + k) % 3) as usize];
            {
                let mut c = m.control();
                c.l2 = if cond == Condition::L1L2 { trained.clone() } else { l1_only.clone() };
            }
            m.backend().sensor_auto(cond == Condition::Ae);
            warmups.push(driver.episode(cond, Some(block))?);
            pb.inc(1);
            evaluation.push(driver.episode(cond, Some(block))?);
            pb.inc(1);
        }
    }
    m.backend().sensor_auto(false);
    pb.finish_and_clear();
    Ok(DeviceRun {
        modality: m.name.clone(),
        backend: m.caps.kind,
        ticks_per_episode: m.caps.ticks_per_episode.max(1),
        period_s: m.caps.period.as_secs_f64(),
        labels: opts.labels.clone(),
        training,
        contexts_trained,
        consolidated,
        evaluation,
        warmups,
        wall_s: started.elapsed().as_secs_f64(),
        trained: learned,
    })
}

struct Driver<'a> {
    m: &'a Modality,
    bus: &'a Bus,
    router: RouterConfig,
    started: Instant,
    tick: u64,
    labels: &'a [String],
    /// The exposure and ISO knobs' indices in the envelope.
    knobs: (Option<usize>, Option<usize>),
    /// The backend's gauges (what the sensor applied, where it says).
    gauges: Option<std::sync::Arc<dyn Gauges>>,
}

impl Driver<'_> {
    fn now(&self) -> Timestamp {
        Timestamp::from_secs_f64(self.started.elapsed().as_secs_f64())
    }

    /// One episode of the loop in real time, ended (and credited) at its last tick.
    fn episode(&mut self, condition: Condition, block: Option<u64>) -> Result<Scored, BenchError> {
        let tpe = self.m.caps.ticks_per_episode.max(1);
        let period = self.m.caps.period;
        let mut tally = Tally::default();
        let mut first: Option<(u16, u16)> = None;
        let at_s = self.started.elapsed().as_secs_f64();
        for _ in 0..tpe {
            let due = self.started + period.mul_f64(self.tick as f64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let t = self.m.tick(self.tick, self.now(), self.bus, &self.router);
            self.tick += 1;
            tally.ticks += 1;
            tally.errors += u64::from(t.error.is_some());
            if let Some(s) = &t.step {
                first.get_or_insert((s.context, s.arm));
                tally.clamped += u64::from(s.view.clamped());
                let value = |k: Option<usize>| k.and_then(|k| s.view.knobs().get(k)).map(|v| v.value);
                if let (Some(e), Some(i)) = (value(self.knobs.0), value(self.knobs.1)) {
                    tally.exposure_s_sum += e;
                    tally.iso_sum += i;
                    tally.settings += 1;
                }
            }
            if let Some(qv) = &t.obs.qv
                && let (Some(sh), Some(lum)) = (qv.get(Metric::Sharpness), qv.get(Metric::MeanLuminance))
            {
                tally.sharpness_sum += sh;
                tally.luminance_sum += lum;
                tally.measured += 1;
                if let Some((e, i)) = self.gauges.as_ref().and_then(|g| applied(&g.read())) {
                    tally.applied_exposure_s_sum += e;
                    tally.applied_iso_sum += i;
                    tally.applied += 1;
                }
            }
            if let Some(a) = &t.obs.l3 {
                tally.frames_classified += 1;
                tally.frames_correct += u64::from(accepts(self.labels, &a.label));
                if tally.best.as_ref().is_none_or(|(_, c)| a.confidence > *c) {
                    tally.best = Some((a.label.clone(), a.confidence));
                }
            }
        }
        // Credit the episode now, before the caller changes L2 or the sensor's mode; the next
        // tick's boundary then finds no episode to end.
        let row = self.m.end_episode(self.now());
        let realised = self.m.control().last_realised().unwrap_or(0);
        let (context, arm) = row.as_ref().map_or(first.unwrap_or((0, 0)), |r| (r.context, r.arm));
        let best_correct =
            (!self.labels.is_empty()).then(|| tally.best.as_ref().is_some_and(|(l, _)| accepts(self.labels, l)));
        let propensity = row.as_ref().map_or(1.0, |r| r.propensity);
        let reward = row.as_ref().and_then(|r| r.reward);
        Ok(Scored {
            condition,
            block,
            context,
            arm,
            realised,
            propensity,
            at_s,
            reward,
            tally,
            best_correct,
            consolidated: false,
            decision: row,
        })
    }
}

/// The applied (exposure s, ISO) among a backend's gauges, when it reports both.
fn applied(gauges: &[ati_runtime::Gauge]) -> Option<(f64, f64)> {
    let value = |name: &str| gauges.iter().find(|g| g.name == name).map(|g| g.value);
    Some((value(gauge::APPLIED_EXPOSURE_SECONDS)?, value(gauge::APPLIED_ISO)?))
}

/// Whether L3's `label` (a line of the label file: "fox squirrel, eastern fox squirrel, …") is
/// one of `accepted` (its first name, compared without case).
pub fn accepts(accepted: &[String], label: &str) -> bool {
    let short = label.split(',').next().unwrap_or("").trim();
    accepted.iter().any(|a| a.trim().eq_ignore_ascii_case(short))
}

impl DeviceRun {
    /// `metric` of `a`'s and `b`'s scored episodes, paired by block (blocks where either has
    /// no score are left out).
    fn paired_scores(
        &self,
        a: Condition,
        b: Condition,
        metric: impl Fn(&Scored) -> Option<f64>,
    ) -> (Vec<f64>, Vec<f64>) {
        let of = |cond: Condition| -> std::collections::BTreeMap<u64, f64> {
            self.evaluation
                .iter()
                .filter(|s| s.condition == cond)
                .filter_map(|s| Some((s.block?, metric(s)?)))
                .collect()
        };
        let (xa, xb) = (of(a), of(b));
        xa.iter().filter_map(|(blk, x)| Some((*x, *xb.get(blk)?))).unzip()
    }

    /// L1/L2 − L1, L1/L2 − AE and L1 − AE for the reward, and with labels for frame accuracy
    /// (percentage points) and lap correctness (percentage points); blocks where either side
    /// has no score are left out of that pair.
    pub fn comparisons(&self) -> Vec<Comparison> {
        type Score = fn(&Scored) -> Option<f64>;
        let mut metrics: Vec<(&'static str, f64, Score)> = vec![("lap reward", 1.0, |s| s.reward)];
        if !self.labels.is_empty() {
            metrics.push(("frame accuracy (pp)", 100.0, |s| s.tally.accuracy()));
            metrics.push(("lap correct (pp)", 100.0, |s| s.best_correct.map(|c| f64::from(u8::from(c)))));
        }
        let pairs =
            [(Condition::L1L2, Condition::L1), (Condition::L1L2, Condition::Ae), (Condition::L1, Condition::Ae)];
        let mut out = Vec::new();
        for (metric, k, f) in metrics {
            for (a, b) in pairs {
                let (pa, pb) = self.paired_scores(a, b, f);
                out.push(Comparison {
                    metric,
                    a: a.name(),
                    b: b.name(),
                    paired: Paired::of(&pa, &pb).map(|p| p.scaled(k)),
                });
            }
        }
        out
    }

    /// One condition's scored episodes, summed up.
    pub fn summary(&self, cond: Condition) -> Summary {
        let eps: Vec<&Scored> = self.evaluation.iter().filter(|s| s.condition == cond).collect();
        let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let (c, n) = eps.iter().fold((0, 0), |(c, n), s| (c + s.tally.frames_correct, n + s.tally.frames_classified));
        let labelled = !self.labels.is_empty();
        Summary {
            episodes: eps.len(),
            reward: mean(eps.iter().filter_map(|s| s.reward).collect()),
            frame_accuracy: (labelled && n > 0).then(|| 100.0 * c as f64 / n as f64),
            lap_correct: if labelled {
                mean(eps.iter().filter_map(|s| s.best_correct).map(|c| 100.0 * f64::from(u8::from(c))).collect())
            } else {
                None
            },
            sharpness: mean(eps.iter().filter_map(|s| s.tally.mean_quality()).map(|q| q.0).collect()),
            luminance: mean(eps.iter().filter_map(|s| s.tally.mean_quality()).map(|q| q.1).collect()),
            l1_exposure_ms: mean(eps.iter().map(|s| s.tally.mean_setting().0 * 1e3).collect()).unwrap_or(0.0),
            l1_iso: mean(eps.iter().map(|s| s.tally.mean_setting().1).collect()).unwrap_or(0.0),
            applied_exposure_ms: mean(eps.iter().filter_map(|s| s.tally.mean_applied()).map(|a| a.0 * 1e3).collect()),
            applied_iso: mean(eps.iter().filter_map(|s| s.tally.mean_applied()).map(|a| a.1).collect()),
        }
    }

    /// L2's cumulative pseudo-regret over training ([`regret`]).
    pub fn regret(&self) -> regret::Regret {
        let eps: Vec<Credited> = self
            .training
            .iter()
            .map(|s| Credited { context: s.context, realised: s.realised, reward: s.reward })
            .collect();
        regret::Regret::of(&eps)
    }

    /// `device.md`, `device.json` and `device_regret.png` in `out`; returns the Markdown.
    pub fn write(&self, out: &std::path::Path) -> Result<String, BenchError> {
        std::fs::create_dir_all(out).map_err(|e| BenchError::Io(format!("{}: {e}", out.display())))?;
        let opt = |x: Option<f64>, d: usize| x.map_or("–".to_string(), |v| format!("{v:.d$}"));
        let mut md = format!(
            "# Lap protocol on `{}` ({} backend)\n\n{} training episodes, {} evaluation blocks of AE / L1 / L1/L2 \
                (rotated order, one warm-up episode each), \
             {} ticks per episode at {:.1} Hz; {:.0} s wall.\n\nTraining met {} context(s); {} consolidated under the \
                 configured rule.\n\n",
            self.modality,
            self.backend,
            self.training.len(),
            self.evaluation.len() / 3,
            self.ticks_per_episode,
            1.0 / self.period_s.max(1e-9),
            self.wall_s,
            self.contexts_trained,
            self.consolidated,
        );
        let l1l2: Vec<&Scored> = self.evaluation.iter().filter(|s| s.condition == Condition::L1L2).collect();
        let tabled = l1l2.iter().filter(|s| self.trained.bandit.table().get(s.context).is_some()).count();
        md.push_str(&format!(
            "Scored L1/L2 episodes in a consolidated context: {tabled} of {} (elsewhere L1/L2 plays the zero arm, \
                L1's own setting, and equals L1).\n\n",
            l1l2.len()
        ));
        if self.labels.is_empty() {
            md.push_str("No `--label`: accuracy is not scored (the lap reward only).\n\n");
        } else {
            md.push_str(&format!("Accepted labels: {}.\n\n", self.labels.join(", ")));
        }
        md.push_str(
            "| sensing | episodes | mean reward | frame accuracy % | lap correct % | sharpness | mean luminance | \
                L1's exposure ms | L1's ISO | applied exposure ms | applied ISO \
                |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for c in Condition::ALL {
            let x = self.summary(c);
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.0} | {} | {} |\n",
                c.name(),
                x.episodes,
                opt(x.reward, 3),
                opt(x.frame_accuracy, 1),
                opt(x.lap_correct, 1),
                opt(x.sharpness, 3),
                opt(x.luminance, 3),
                x.l1_exposure_ms,
                x.l1_iso,
                opt(x.applied_exposure_ms, 2),
                opt(x.applied_iso, 0)
            ));
        }
        md.push_str(
            "\nUnder AE the phone exposes the frames; L1's columns say what L1 would have sent. The applied \
            columns are the frames' capture results (the setting after the phone's ranges and its pipeline delay).\n",
        );
        md.push_str("\n| metric | difference | mean [95 % CI] | pairs |\n|---|---|---|---|\n");
        let comparisons = self.comparisons();
        for c in &comparisons {
            let (text, n) = c
                .paired
                .map_or(("–".to_string(), 0), |p| (p.text(if c.metric == "lap reward" { 3 } else { 1 }), p.n));
            md.push_str(&format!("| {} | {} − {} | {text} | {n} |\n", c.metric, c.a, c.b));
        }
        let regret = self.regret();
        let (total, slope) = regret.summary();
        md.push_str(&format!(
            "\nL2's pseudo-regret over training: {total:.3} (last tenth: {slope:.4} per episode; arms' means shrunk \
                toward their context's, {:.3} with the raw means); `device_regret.png`.\n",
            regret.raw_total
        ));
        let curve = regret.curve;
        crate::provenance::write_md(&out.join("device.md"), &md).map_err(|e| BenchError::Io(e.to_string()))?;
        let summaries: Vec<(&str, Summary)> = Condition::ALL.iter().map(|c| (c.name(), self.summary(*c))).collect();
        let json =
            serde_json::json!({ "run": self, "summary": summaries, "comparisons": comparisons, "regret": curve });
        std::fs::write(out.join("device.json"), serde_json::to_string_pretty(&json).unwrap_or_default())
            .map_err(|e| BenchError::Io(e.to_string()))?;
        if !curve.is_empty() {
            regret::plot(
                &out.join("device_regret.png"),
                "L2 training on the device",
                &[(self.modality.clone(), curve)],
            )
            .map_err(BenchError::Io)?;
        }
        Ok(md)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_matched_on_their_first_name() {
        let accepted = vec!["fox squirrel".to_string(), "tabby".to_string()];
        assert!(accepts(&accepted, "fox squirrel, eastern fox squirrel, Sciurus niger"));
        assert!(accepts(&accepted, "Tabby, tabby cat"));
        assert!(!accepts(&accepted, "tiger cat"));
        assert!(!accepts(&[], "tabby"));
    }

    fn scored(condition: Condition, block: u64, context: u16, reward: Option<f64>, correct: u64) -> Scored {
        let tally = Tally {
            ticks: 10,
            frames_classified: 10,
            frames_correct: correct,
            measured: 10,
            sharpness_sum: 1.0,
            luminance_sum: 2.0,
            applied_exposure_s_sum: 0.02 * f64::from(context),
            applied_iso_sum: 8000.0,
            applied: 10,
            ..Tally::default()
        };
        Scored {
            condition,
            block: Some(block),
            context,
            arm: 0,
            realised: 0,
            propensity: 1.0,
            at_s: 0.0,
            reward,
            tally,
            best_correct: Some(correct > 5),
            consolidated: false,
            decision: None,
        }
    }

    /// A run with L1/L2 ahead of L1 by 0.1 in every block but the last, whose L1/L2 episode has
    /// no reward; the evaluation is stored in a scrambled order, as blocks would not be.
    fn run() -> DeviceRun {
        use ati_core::calibration::table::{LookupTable, TableEntry};
        use ati_core::calibration::{Calibration, Strategy};
        let reflex = ati_camera::rule::reflex("sim-camera.toml", ati_core::devices::SIM_CAMERA).unwrap();
        let mut trained = Calibration::from_reflex("sim-camera.toml", &reflex, Strategy::default(), 1).unwrap();
        let mut table = LookupTable::empty(trained.contexts.len() as u16, trained.arms.len() as u16);
        table.entries[3] = Some(TableEntry { arm: 1, value: 0.5, visits: 40, consolidated_at: Timestamp::ZERO });
        trained.bandit.set_table(table).unwrap();
        let mut evaluation = Vec::new();
        for block in (0..4).rev() {
            let last = block == 3;
            evaluation.push(scored(
                Condition::L1L2,
                block,
                if block < 2 { 3 } else { 4 },
                (!last).then_some(0.5 + 0.1 * block as f64),
                8,
            ));
            evaluation.push(scored(Condition::L1, block, 3, Some(0.4 + 0.1 * block as f64), 6));
            evaluation.push(scored(Condition::Ae, block, 3, Some(0.2), 2));
        }
        DeviceRun {
            modality: "camera".into(),
            backend: "adb",
            ticks_per_episode: 10,
            period_s: 1.0 / 30.0,
            labels: vec!["orange".into()],
            training: Vec::new(),
            contexts_trained: 2,
            consolidated: 1,
            evaluation,
            warmups: Vec::new(),
            wall_s: 1.0,
            trained,
        }
    }

    #[test]
    fn conditions_are_paired_by_block_and_missing_scores_drop_their_pair() {
        let r = run();
        let c = r.comparisons();
        assert_eq!(c.len(), 9, "three metrics × three pairs");
        let find = |metric: &str, a: &str, b: &str| {
            c.iter().find(|x| x.metric == metric && x.a == a && x.b == b).and_then(|x| x.paired).unwrap()
        };
        let d = find("lap reward", "L1/L2", "L1");
        assert_eq!(d.n, 3, "block 3's L1/L2 episode has no reward");
        assert!((d.mean - 0.1).abs() < 1e-12 && (d.lo - 0.1).abs() < 1e-9 && (d.hi - 0.1).abs() < 1e-9, "{d:?}");
        let d = find("lap reward", "L1", "AE");
        assert_eq!(d.n, 4);
        assert!((d.mean - 0.35).abs() < 1e-12, "{d:?}");
        let d = find("frame accuracy (pp)", "L1/L2", "AE");
        assert_eq!(d.n, 4);
        assert!((d.mean - 60.0).abs() < 1e-9, "{d:?}");
        let d = find("lap correct (pp)", "L1", "AE");
        assert!((d.mean - 100.0).abs() < 1e-9, "{d:?}");
        let s = r.summary(Condition::L1L2);
        assert_eq!(s.episodes, 4);
        assert!((s.reward.unwrap() - 0.6).abs() < 1e-12, "the mean over the three rewarded episodes");
        assert!((s.frame_accuracy.unwrap() - 80.0).abs() < 1e-9);
        assert!((s.sharpness.unwrap() - 0.1).abs() < 1e-12 && (s.luminance.unwrap() - 0.2).abs() < 1e-12);
        // Two episodes at 6 ms (context 3), two at 8 ms (context 4).
        assert!(
            (s.applied_exposure_ms.unwrap() - 7.0).abs() < 1e-9 && (s.applied_iso.unwrap() - 800.0).abs() < 1e-9,
            "{s:?}"
        );
    }

    #[test]
    fn applied_settings_are_read_from_the_gauges_by_name() {
        use ati_runtime::Gauge;
        let g = |name, value| Gauge { name, counter: false, help: "", value };
        assert_eq!(
            applied(&[g("x", 1.0), g(gauge::APPLIED_ISO, 400.0), g(gauge::APPLIED_EXPOSURE_SECONDS, 0.01)]),
            Some((0.01, 400.0))
        );
        assert_eq!(applied(&[g(gauge::APPLIED_EXPOSURE_SECONDS, 0.01)]), None, "no ISO: nothing applied is known");
        assert_eq!(applied(&[]), None);
    }

    #[test]
    fn the_report_counts_scored_episodes_in_a_consolidated_context() {
        let dir = std::env::temp_dir().join(format!("ati-device-report-{}", std::process::id()));
        let md = run().write(&dir).unwrap();
        assert!(md.contains("Scored L1/L2 episodes in a consolidated context: 2 of 4"), "{md}");
        assert!(md.contains("| lap reward | L1/L2 − L1 | +0.100 [+0.100, +0.100] | 3 |"), "{md}");
        assert!(dir.join("device.json").is_file());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
