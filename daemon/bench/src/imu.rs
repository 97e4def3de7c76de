//! `atid bench imu`: replays the shipped IMU recordings through fixed-gain filters and through the
//! L2-tuned filter, and reports orientation error against each device's reference quaternions
//! (tilt; heading where the reference used a magnetometer and the filter does too), plus the
//! no-ground-truth score L2 optimises (the mean hindcast error, `ati_imu::reward`) and, beside it,
//! the one-step tilt innovation it replaced. Writes `table.md` and `table.csv`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ati_core::calibration::{Mode, Strategy};
use ati_core::{Reflex, Timestamp};
use ati_imu::error::{Stats, circular_mean, heading, stats, tilt, wrap};
use ati_imu::modality::{ImuFrontEnd, ImuLoop};
use ati_imu::recording::{self, Recording, RecordingError};
use ati_imu::{Filter, FilterKind, G};

use crate::paired::Paired;
use crate::regret::Credited;
use nalgebra::UnitQuaternion;

#[derive(Debug, thiserror::Error)]
pub enum ImuBenchError {
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
    #[error("{0}")]
    Io(String),
}

#[derive(Debug, Clone)]
pub struct ImuBenchOptions {
    pub data: PathBuf,
    pub out: PathBuf,
    /// Learning passes over each recording before L2's infer pass.
    pub passes: u32,
    pub seed: u64,
    /// L2's explorer and consolidation rule (the config's `imu` modality: what `serve` runs).
    pub strategy: Strategy,
    pub consolidation: ati_core::calibration::Consolidation,
}

/// One row of the table.
#[derive(Debug, Clone)]
pub struct Row {
    pub recording: String,
    pub filter: &'static str,
    pub axes: u8,
    pub gain: String,
    pub tilt: Option<Stats>,
    pub heading: Option<Stats>,
    /// Mean one-step tilt innovation on samples near 1 g, degrees (the former reward, for comparison).
    pub innovation_deg: f64,
    /// Mean hindcast error, degrees (what L2's reward measures).
    pub hindcast_deg: f64,
    /// Mean tilt error per whole second of the recording (for paired comparisons), degrees.
    pub tilt_by_second: std::collections::BTreeMap<i64, f64>,
}

/// Warm-up excluded from the errors, s.
const WARMUP_S: f64 = 2.0;

/// Errors and innovation of a sequence of estimates.
struct Scorer<'a> {
    rec: &'a Recording,
    heading_on: bool,
    tilts: Vec<f64>,
    headings: Vec<(f64, f64)>,
    innovation: (f64, u32),
    by_second: std::collections::BTreeMap<i64, (f64, u32)>,
}

impl<'a> Scorer<'a> {
    fn new(rec: &'a Recording, nine_axis: bool) -> Self {
        Self {
            rec,
            heading_on: nine_axis && rec.reference_heading,
            tilts: Vec::new(),
            headings: Vec::new(),
            innovation: (0.0, 0),
            by_second: Default::default(),
        }
    }

    fn observe(&mut self, t_s: f64, q: &UnitQuaternion<f64>, innovation: f64, acc_norm: f64) {
        // The same readings the reward trusts as gravity alone.
        if innovation.is_finite() && (acc_norm - G).abs() < ati_imu::reward::HindcastConfig::default().trusted_acc {
            self.innovation.0 += innovation;
            self.innovation.1 += 1;
        }
        if t_s < WARMUP_S {
            return;
        }
        if let Some(r) = self.rec.reference_at(t_s, 0.02) {
            let e = tilt(q, r);
            self.tilts.push(e);
            let w = self.by_second.entry(t_s.floor() as i64).or_default();
            w.0 += e.to_degrees();
            w.1 += 1;
            if self.heading_on {
                self.headings.push((t_s, wrap(heading(q) - heading(r))));
            }
        }
    }

    /// The row, with `hindcast_deg` the front end's score over the same samples.
    fn finish(self, filter: &'static str, axes: u8, gain: String, hindcast_deg: Option<f64>) -> Row {
        // The two earth frames' headings differ by a constant: remove the mean offset of the
        // first 2 s after warm-up, then score the rest.
        let heading = (!self.headings.is_empty()).then(|| {
            let first: Vec<f64> = self.headings.iter().filter(|(t, _)| *t < WARMUP_S + 2.0).map(|(_, d)| *d).collect();
            let off = circular_mean(&first);
            let rest: Vec<f64> =
                self.headings.iter().filter(|(t, _)| *t >= WARMUP_S + 2.0).map(|(_, d)| wrap(d - off)).collect();
            stats(&rest)
        });
        Row {
            recording: self.rec.name.clone(),
            filter,
            axes,
            gain,
            tilt: (!self.tilts.is_empty()).then(|| stats(&self.tilts)),
            heading: heading.filter(|h| h.n > 0),
            innovation_deg: if self.innovation.1 > 0 {
                (self.innovation.0 / f64::from(self.innovation.1)).to_degrees()
            } else {
                f64::NAN
            },
            hindcast_deg: hindcast_deg.unwrap_or(f64::NAN),
            tilt_by_second: self.by_second.into_iter().map(|(k, (s, n))| (k, s / f64::from(n))).collect(),
        }
    }
}

/// A fixed-gain filter through the same front end the loop runs (bias correction, filter, reward).
fn fixed(rec: &Recording, reflex: &Reflex, kind: FilterKind, gain: f64, nine: bool) -> Result<Row, ImuBenchError> {
    let mut front = ImuFrontEnd::new("<embedded imu.toml>", reflex, kind)?;
    front.device.filter = Filter::new(kind, gain);
    front.device.filter.use_mag = nine;
    let mut sc = Scorer::new(rec, nine);
    for s in &rec.samples {
        front.step(s);
        sc.observe(s.t_s, &front.device.filter.quaternion(), front.device.filter.innovation(), s.acc.norm());
    }
    let label = match kind {
        FilterKind::Madgwick => format!("β {gain}"),
        FilterKind::Mahony { ki } => format!("Kp {} Ki {ki}", 10.0 * gain),
        FilterKind::Complementary => format!("{gain}/s"),
    };
    Ok(sc.finish(kind.name(), if nine { 9 } else { 6 }, label, front.hindcast.total_deg()))
}

/// L2 on Madgwick: `passes` learning passes, then one pass in infer mode on what it consolidated.
fn tuned(
    rec: &Recording,
    reflex: &Reflex,
    nine: bool,
    opts: &ImuBenchOptions,
) -> Result<(Row, Row, String, crate::regret::Regret), ImuBenchError> {
    let (passes, seed) = (opts.passes, opts.seed);
    let lc =
        ati_runtime::LoopConfig { strategy: opts.strategy, seed, mode: Mode::Learn, consolidation: opts.consolidation };
    let mut l = ImuLoop::new("<embedded imu.toml>", reflex.clone(), FilterKind::Madgwick, &lc)?;
    l.front.device.filter.use_mag = nine;
    let mut online = None;
    let mut credited = Vec::new();
    let mut credit = |e: Option<ati_imu::modality::EpisodeRecord>| {
        if let Some(e) = e {
            credited.push(Credited { context: e.choice.context, realised: e.realised, reward: e.reward });
        }
    };
    for pass in 0..passes.max(1) {
        // Each pass replays the recording on a fresh filter, keeping what L2 learned.
        l.reset_filter();
        l.front.hindcast.reset_total();
        let mut sc = Scorer::new(rec, nine);
        let t0 = f64::from(pass) * (rec.duration_s() + 1.0);
        for s in &rec.samples {
            let shifted = ati_imu::Sample { t_s: s.t_s + t0, ..*s };
            let st = l.push(&shifted);
            sc.observe(s.t_s, &st.q, l.front.device.filter.innovation(), s.acc.norm());
            credit(st.episode);
        }
        credit(l.flush());
        if pass == 0 {
            online = Some(sc.finish(
                "madgwick",
                if nine { 9 } else { 6 },
                "L2 online (1st pass)".into(),
                l.front.hindcast.total_deg(),
            ));
        }
    }
    let consolidated = l.control.l2.bandit.consolidate(Timestamp::ZERO);
    l.set_mode(Mode::Infer);
    let mut sc = Scorer::new(rec, nine);
    l.reset_filter();
    l.front.hindcast.reset_total();
    let t0 = f64::from(passes.max(1)) * (rec.duration_s() + 1.0);
    for s in &rec.samples {
        let st = l.push(&ati_imu::Sample { t_s: s.t_s + t0, ..*s });
        sc.observe(s.t_s, &st.q, l.front.device.filter.innovation(), s.acc.norm());
    }
    let arms = &l.control.l2.arms;
    let grid = l.control.reflex.envelope().knobs()[0].grid.values().to_vec();
    let default = usize::from(l.control.reflex.envelope().defaults().get(0));
    let learned: Vec<String> = (0..l.control.l2.bandit.contexts())
        .map(|c| {
            let st = l.control.l2.bandit.stats(c);
            let pulls: u32 = st.iter().map(|s| s.pulls).sum();
            let arm = l.control.l2.bandit.table().get(c).map_or(l.control.l2.bandit.greedy(c), |e| e.arm);
            let idx = (default as i64 + i64::from(arms.offsets(arm)[0])).clamp(0, grid.len() as i64 - 1) as usize;
            let mark = if l.control.l2.bandit.table().get(c).is_some() { "*" } else { "" };
            format!("m{c}: β {}{mark} ({pulls} ep)", grid[idx])
        })
        .collect();
    let infer = sc.finish(
        "madgwick",
        if nine { 9 } else { 6 },
        format!("L2 infer after {passes} passes ({consolidated} consolidated)"),
        l.front.hindcast.total_deg(),
    );
    let online = online.ok_or_else(|| ImuBenchError::Io("no training pass ran".into()))?;
    Ok((online, infer, learned.join(", "), crate::regret::Regret::of(&credited)))
}

pub struct ImuRun {
    pub rows: Vec<Row>,
    /// Per recording and axes: what L2 chose per motion context, and how it compares.
    pub learned: Vec<Learned>,
}

/// Every recording under `data`, recognised by its header (`ati_imu::recording::FORMATS`).
pub fn load_all(data: &Path) -> Result<Vec<Recording>, ImuBenchError> {
    Ok(recording::discover(data)?)
}

pub fn run(opts: &ImuBenchOptions) -> Result<ImuRun, ImuBenchError> {
    let reflex = Reflex::from_toml_str("<embedded imu.toml>", ati_core::devices::IMU)?;
    let mut rows = Vec::new();
    let mut learned = Vec::new();
    for rec in load_all(&opts.data)? {
        let axes: &[bool] = if rec.has_mag { &[false, true] } else { &[false] };
        for &nine in axes {
            if !nine {
                for g in [0.3, 1.0, 3.0] {
                    rows.push(fixed(&rec, &reflex, FilterKind::Complementary, g, false)?);
                }
            }
            for b in [0.01, 0.03, 0.1, 0.3] {
                rows.push(fixed(&rec, &reflex, FilterKind::Madgwick, b, nine)?);
            }
            for g in [0.05, 0.2, 0.5] {
                rows.push(fixed(&rec, &reflex, FilterKind::Mahony { ki: 0.05 }, g, nine)?);
            }
            let (online, infer, what, regret) = tuned(&rec, &reflex, nine, opts)?;
            // Against L1 alone: the same filter at L1's default gain, second by second.
            let l1_gain = reflex.envelope().knobs()[0].grid.value(reflex.envelope().defaults().get(0));
            let l1 = fixed(&rec, &reflex, FilterKind::Madgwick, l1_gain, nine)?;
            let (a, b): (Vec<f64>, Vec<f64>) =
                infer.tilt_by_second.iter().filter_map(|(k, v)| l1.tilt_by_second.get(k).map(|w| (*v, *w))).unzip();
            let vs_l1 = Paired::of(&a, &b);
            // Does the reward track the task? Across the gain grid, rank the reward against the
            // tilt error (ρ = −1: the reward's best gain is the most accurate).
            let grid = reflex.envelope().knobs()[0]
                .grid
                .values()
                .iter()
                .map(|&g| fixed(&rec, &reflex, FilterKind::Madgwick, g, nine))
                .collect::<Result<Vec<Row>, _>>()?;
            let rho_of = |score: &dyn Fn(&Row) -> f64, error: &dyn Fn(&Row) -> Option<f64>| {
                let pairs: Vec<(f64, f64)> =
                    grid.iter().filter_map(|r| error(r).map(|e| (ati_imu::reward::reward(score(r)), e))).collect();
                spearman(&pairs)
            };
            let tilt = |r: &Row| r.tilt.as_ref().map(|t| t.rmse_deg);
            let rho = rho_of(&|r| r.hindcast_deg, &tilt);
            let rho_innovation = rho_of(&|r| r.innovation_deg, &tilt);
            // A 9-axis filter also answers for heading, which the gain trades against tilt.
            let rho_heading = rho_of(&|r| r.hindcast_deg, &|r| r.heading.as_ref().map(|h| h.rmse_deg));
            let best_reward =
                grid.iter().max_by(|x, y| x.hindcast_deg.total_cmp(&y.hindcast_deg).reverse()).map(|r| r.gain.clone());
            let best_tilt = grid
                .iter()
                .filter(|r| r.tilt.is_some())
                .min_by(|x, y| cell_v(x).total_cmp(&cell_v(y)))
                .map(|r| r.gain.clone());
            let heading_rms = |r: &Row| r.heading.as_ref().map_or(f64::INFINITY, |h| h.rmse_deg);
            let best_heading = grid
                .iter()
                .filter(|r| r.heading.is_some())
                .min_by(|x, y| heading_rms(x).total_cmp(&heading_rms(y)))
                .map(|r| r.gain.clone());
            rows.push(online);
            rows.push(infer);
            learned.push(Learned {
                recording: rec.name.clone(),
                axes: if nine { 9 } else { 6 },
                what,
                vs_l1,
                rho,
                rho_innovation,
                rho_heading,
                best_reward,
                best_tilt,
                best_heading,
                regret,
            });
        }
    }
    write_reports(&rows, &learned, &opts.out)?;
    Ok(ImuRun { rows, learned })
}

/// What L2 did on one recording, and whether its reward tracks the tilt error.
pub struct Learned {
    pub recording: String,
    pub axes: u8,
    pub what: String,
    /// L2 infer minus Madgwick at L1's gain: tilt error per second, degrees.
    pub vs_l1: Option<Paired>,
    /// Spearman's ρ between the reward (hindcast) and the tilt RMS across the gain grid.
    pub rho: Option<f64>,
    /// The same for the one-step innovation, the reward the hindcast replaced.
    pub rho_innovation: Option<f64>,
    /// Spearman's ρ between the reward and the heading RMS (where the reference has heading).
    pub rho_heading: Option<f64>,
    pub best_reward: Option<String>,
    pub best_tilt: Option<String>,
    pub best_heading: Option<String>,
    /// L2's cumulative pseudo-regret over the training episodes.
    pub regret: crate::regret::Regret,
}

fn cell_v(r: &Row) -> f64 {
    r.tilt.as_ref().map_or(f64::INFINITY, |t| t.rmse_deg)
}

/// Spearman's rank correlation of (x, y) pairs (average ranks on ties); `None` under 3 pairs.
pub fn spearman(pairs: &[(f64, f64)]) -> Option<f64> {
    if pairs.len() < 3 {
        return None;
    }
    let ranks = |v: Vec<f64>| -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for k in i..=j {
                r[idx[k]] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    };
    let rx = ranks(pairs.iter().map(|p| p.0).collect());
    let ry = ranks(pairs.iter().map(|p| p.1).collect());
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let cov: f64 = rx.iter().zip(&ry).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = rx.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = ry.iter().map(|b| (b - my).powi(2)).sum();
    (vx > 0.0 && vy > 0.0).then(|| cov / (vx * vy).sqrt())
}

fn cell(s: &Option<Stats>, f: impl Fn(&Stats) -> f64) -> String {
    s.as_ref().map_or("—".into(), |s| format!("{:.2}", f(s)))
}

pub fn write_reports(rows: &[Row], learned: &[Learned], out: &Path) -> Result<(), ImuBenchError> {
    std::fs::create_dir_all(out).map_err(|e| ImuBenchError::Io(format!("creating {}: {e}", out.display())))?;
    let mut md = String::from(
        "# IMU orientation error vs each device's reference (after 2 s warm-up)\n\n\
         Tilt and heading in degrees (RMS / p95). Heading only where the reference used a magnetometer and the filter \
             is 9-axis. \
         Hindcast: the mean angle between the accelerometer where it read gravity alone and the gravity the filter's \
             attitude implies \
         for that moment when carried back to it from 1 s later by the gyro (deg), the no-ground-truth score L2 \
             maximises as 1/(1+x). \
         Innovation: the mean one-step tilt innovation on samples near 1 g (deg), the score it replaced, for \
             comparison. \
         References are the vendors' own fusion, not motion capture. EuRoC has no reference in this file.\n\n\
         | recording | filter | axes | gain | tilt RMS | tilt p95 | heading RMS | heading p95 | hindcast | innovation \
             |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut csv = String::from(
        "recording,filter,axes,gain,tilt_rms_deg,tilt_p95_deg,heading_rms_deg,heading_p95_deg,innovation_deg,\
            hindcast_deg\n",
    );
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.3} | {:.3} |",
            r.recording,
            r.filter,
            r.axes,
            r.gain,
            cell(&r.tilt, |s| s.rmse_deg),
            cell(&r.tilt, |s| s.p95_deg),
            cell(&r.heading, |s| s.rmse_deg),
            cell(&r.heading, |s| s.p95_deg),
            r.hindcast_deg,
            r.innovation_deg
        );
        let c = |s: &Option<Stats>, f: fn(&Stats) -> f64| s.as_ref().map_or(String::new(), |s| format!("{:.4}", f(s)));
        let _ = writeln!(
            csv,
            "{},{},{},\"{}\",{},{},{},{},{:.4},{:.4}",
            r.recording,
            r.filter,
            r.axes,
            r.gain,
            c(&r.tilt, |s| s.rmse_deg),
            c(&r.tilt, |s| s.p95_deg),
            c(&r.heading, |s| s.rmse_deg),
            c(&r.heading, |s| s.p95_deg),
            r.innovation_deg,
            r.hindcast_deg
        );
    }
    md.push_str("\nWhat L2 chose per motion context (m0 still … m4 violent; * = consolidated; ep = episodes):\n\n");
    for l in learned {
        let _ = writeln!(md, "- {} ({}-axis): {}", l.recording, l.axes, l.what);
    }
    md.push_str(
        "\nL2 (infer) against L1 alone (Madgwick at L1's default gain), paired second by second: mean tilt error \
            difference in degrees \
         with its 95 % CI (negative = L2 better). And whether the reward tracks the task: Spearman's ρ between the \
             reward 1/(1+hindcast) \
         and the tilt RMS across the gain grid (−1: the gain the reward prefers is the most accurate; +1: the least), \
             and the same ρ for the \
         one-step innovation it replaced; for a 9-axis filter whose reference has heading, also ρ against the heading \
             RMS (the gain trades \
         tilt against heading) and the gain with the least heading error.\n\n\
         L2's cumulative pseudo-regret over the training passes is in reward units, with its mean per episode over \
             the last tenth (`regret.png`); arms' means are shrunk toward their context's (empirical Bayes), the raw \
                 means' total in brackets.\n\n\
         | recording | axes | L2 − L1 tilt (deg) | seconds | ρ(reward, tilt RMS) | ρ, one-step innovation | ρ(reward, \
             heading RMS) | reward's best gain | most accurate gain | least heading error | regret (episodes) | \
                 regret / episode, last tenth |\n|---|---|---:|---:|---:|---:|---:|---|---|---|---:|---:|\n",
    );
    for l in learned {
        let (total, slope) = l.regret.summary();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {total:.2} [{:.2}] ({}) | {slope:.5} |",
            l.recording,
            l.axes,
            l.vs_l1.map_or("—".into(), |p| p.text(3)),
            l.vs_l1.map_or(0, |p| p.n),
            l.rho.map_or("—".into(), |r| format!("{r:+.2}")),
            l.rho_innovation.map_or("—".into(), |r| format!("{r:+.2}")),
            l.rho_heading.map_or("—".into(), |r| format!("{r:+.2}")),
            l.best_reward.as_deref().unwrap_or("—"),
            l.best_tilt.as_deref().unwrap_or("—"),
            l.best_heading.as_deref().unwrap_or("—"),
            l.regret.raw_total,
            l.regret.curve.len()
        );
    }
    let series: Vec<(String, Vec<f64>)> =
        learned.iter().map(|l| (format!("{} ({}-axis)", l.recording, l.axes), l.regret.curve.clone())).collect();
    crate::regret::plot(&out.join("regret.png"), "L2 on Madgwick, training passes", &series)
        .map_err(ImuBenchError::Io)?;
    let write = |p: PathBuf, s: &str| {
        std::fs::write(&p, s).map_err(|e| ImuBenchError::Io(format!("writing {}: {e}", p.display())))
    };
    write(out.join("table.md"), &crate::provenance::headed(&md))?;
    write(out.join("table.csv"), &csv)?;
    Ok(())
}
