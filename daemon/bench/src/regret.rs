//! L2's cumulative pseudo-regret over training episodes, the same way for every bench: per
//! episode, (best arm's mean − the credited arm's mean) in the episode's context, with the means
//! estimated from all the training episodes. It stops growing once L2 plays its best arm in every
//! context it meets; its slope over the last tenth of training is what L2 still gives away.
//!
//! The means are shrunk toward their context's mean (normal–normal empirical Bayes, Efron and
//! Morris 1975; the between-arm variance by DerSimonian and Laird's moment estimator). The raw empirical means would
//! make the best arm's mean the maximum of noisy estimates, biased upward by the arms pulled only
//! a few times (the winner's curse), and charge every episode of the context for that bias.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use plotters::prelude::*;

/// One training episode: the context, the arm its reward was credited to, the reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Credited {
    pub context: u16,
    pub realised: u16,
    pub reward: Option<f64>,
}

/// How the arms' means are estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Means {
    /// Shrunk toward the context's mean (the module doc); what the benches report.
    Shrunk,
    /// The empirical means, for comparison.
    Raw,
}

#[derive(Debug, Default, Clone, Copy)]
struct Sums {
    n: u32,
    sum: f64,
    sum_sq: f64,
}

impl Sums {
    fn mean(&self) -> f64 {
        self.sum / f64::from(self.n)
    }
    /// Σ(x − x̄)².
    fn ss(&self) -> f64 {
        (self.sum_sq - self.sum * self.sum / f64::from(self.n)).max(0.0)
    }
}

/// Each (context, arm)'s estimated mean reward.
fn means(eps: &[Credited], how: Means) -> HashMap<(u16, u16), f64> {
    let mut by_context: BTreeMap<u16, BTreeMap<u16, Sums>> = BTreeMap::new();
    for e in eps {
        if let Some(r) = e.reward {
            let s = by_context.entry(e.context).or_default().entry(e.realised).or_default();
            s.n += 1;
            s.sum += r;
            s.sum_sq += r * r;
        }
    }
    let mut out = HashMap::new();
    for (c, arms) in by_context {
        let k = arms.len();
        let n: u32 = arms.values().map(|s| s.n).sum();
        let dof = n.saturating_sub(k as u32);
        // Without two arms or a within-arm spread there is nothing to shrink with.
        let shrink = how == Means::Shrunk && k >= 2 && dof > 0 && arms.values().any(|s| s.ss() > 0.0);
        // (grand mean, τ², pooled within-arm variance); τ² = ∞ leaves the means as they are.
        let (grand, tau2, s2) = if shrink {
            // Pooled within-arm variance; each arm's mean has variance s²/n.
            let s2 = arms.values().map(Sums::ss).sum::<f64>() / f64::from(dof);
            // DerSimonian and Laird's between-arm variance τ² from Cochran's Q, and the
            // precision-weighted grand mean.
            let w = |s: &Sums| f64::from(s.n) / s2;
            let (sw, sw2) = arms.values().fold((0.0, 0.0), |(a, b), s| (a + w(s), b + w(s) * w(s)));
            let grand_w = arms.values().map(|s| w(s) * s.mean()).sum::<f64>() / sw;
            let q: f64 = arms.values().map(|s| w(s) * (s.mean() - grand_w).powi(2)).sum();
            let tau2 = ((q - (k - 1) as f64) / (sw - sw2 / sw)).max(0.0);
            // The random-effects grand mean, then each arm's posterior mean.
            let wr = |s: &Sums| 1.0 / (tau2 + s2 / f64::from(s.n));
            let grand = arms.values().map(|s| wr(s) * s.mean()).sum::<f64>() / arms.values().map(wr).sum::<f64>();
            (grand, tau2, s2)
        } else {
            (0.0, f64::INFINITY, 0.0)
        };
        let weight = |s: &Sums| if tau2.is_infinite() { 1.0 } else { tau2 / (tau2 + s2 / f64::from(s.n)) };
        for (a, s) in &arms {
            out.insert((c, *a), grand + weight(s) * (s.mean() - grand));
        }
    }
    out
}

/// The cumulative regret after each episode (episodes without a reward add nothing).
pub fn cumulative(eps: &[Credited]) -> Vec<f64> {
    cumulative_with(eps, Means::Shrunk)
}

/// A bench's regret: the curve the benches report, and the raw-means total beside it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Regret {
    /// Cumulative regret after each episode, shrunk means.
    pub curve: Vec<f64>,
    /// The final cumulative regret with the raw empirical means.
    pub raw_total: f64,
}

impl Regret {
    pub fn of(eps: &[Credited]) -> Self {
        Self { curve: cumulative(eps), raw_total: cumulative_with(eps, Means::Raw).last().copied().unwrap_or(0.0) }
    }
    /// (final cumulative regret, mean regret per episode over the last tenth of training).
    pub fn summary(&self) -> (f64, f64) {
        summary(&self.curve)
    }
}

/// [`cumulative`] with the means estimated `how`.
pub fn cumulative_with(eps: &[Credited], how: Means) -> Vec<f64> {
    let means = means(eps, how);
    let mut best: HashMap<u16, f64> = HashMap::new();
    for ((c, _), m) in &means {
        let b = best.entry(*c).or_insert(f64::NEG_INFINITY);
        *b = b.max(*m);
    }
    let mut total = 0.0;
    eps.iter()
        .map(|e| {
            if let (Some(_), Some(m), Some(b)) = (e.reward, means.get(&(e.context, e.realised)), best.get(&e.context)) {
                total += b - m;
            }
            total
        })
        .collect()
}

/// (final cumulative regret, mean regret per episode over the last tenth of training).
pub fn summary(curve: &[f64]) -> (f64, f64) {
    let n = curve.len();
    let last = curve.last().copied().unwrap_or(0.0);
    let k = (n / 10).max(1);
    let before = if n > k { curve[n - k - 1] } else { 0.0 };
    (last, (last - before) / k as f64)
}

/// One panel per series: cumulative regret against the episode number.
pub fn plot(path: &Path, title: &str, series: &[(String, Vec<f64>)]) -> Result<(), String> {
    crate::chart::fonts().map_err(|e| e.to_string())?;
    let rows = series.len().max(1);
    let root = BitMapBackend::new(path, (1000, 240 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((rows, 1));
    for (panel, (name, curve)) in panels.iter().zip(series) {
        let n = curve.len().max(2) as f64;
        let ymax = curve.iter().copied().fold(0.0f64, f64::max).max(1e-6) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .caption(format!("{title}: {name}"), ("sans-serif", 16))
            .build_cartesian_2d(0f64..n, 0f64..ymax)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("training episode")
            .y_desc("cumulative regret")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(curve.iter().enumerate().map(|(i, y)| (i as f64, *y)), RED.stroke_width(2)))
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regret_grows_only_while_a_worse_arm_is_credited() {
        let e = |context, realised, reward| Credited { context, realised, reward: Some(reward) };
        // Context 0: arm 1 (mean 1.0) beats arm 0 (mean 0.5). Context 1 has one arm: no regret.
        let eps = [
            e(0, 0, 0.5),
            e(1, 3, 0.2),
            e(0, 1, 1.0),
            e(0, 0, 0.5),
            Credited { context: 0, realised: 0, reward: None },
            e(0, 1, 1.0),
        ];
        let c = cumulative(&eps);
        assert_eq!(c, vec![0.5, 0.5, 0.5, 1.0, 1.0, 1.0]);
        let (last, slope) = summary(&c);
        assert_eq!(last, 1.0);
        assert_eq!(slope, 0.0, "the last episode played the best arm");
    }

    #[test]
    fn rarely_pulled_arms_do_not_inflate_the_best_mean() {
        // Nine arms of equal true mean 0.5 (sd 0.1): one pulled 2000 times, eight twice each.
        let (mut raw, mut shrunk) = (0.0, 0.0);
        for seed in 0..20 {
            let mut rng = ati_core::rng::Rng::seed(seed);
            let mut eps = Vec::new();
            let mut push = |arm: u16, eps: &mut Vec<Credited>| {
                eps.push(Credited { context: 0, realised: arm, reward: Some(0.5 + 0.1 * rng.normal()) })
            };
            for arm in 1..9 {
                push(arm, &mut eps);
                push(arm, &mut eps);
            }
            for _ in 0..2000 {
                push(0, &mut eps);
            }
            raw += cumulative_with(&eps, Means::Raw).last().unwrap();
            shrunk += cumulative(&eps).last().unwrap();
        }
        // Raw means: the best of eight two-pull means sits ≈ 0.1 above 0.5, charged to all 2016
        // episodes (≈ 200 per run); the true regret is 0.
        eprintln!("mean over 20 runs: raw {:.1}, shrunk {:.1}", raw / 20.0, shrunk / 20.0);
        assert!(raw / 20.0 > 100.0, "raw {raw}");
        assert!(shrunk < 0.25 * raw, "shrunk {shrunk} against raw {raw}");
    }

    #[test]
    fn shrinkage_keeps_a_real_gap() {
        // Arm 1 is 0.2 better than arm 0 and both are well pulled: the regret of playing arm 0 stays.
        let mut rng = ati_core::rng::Rng::seed(8);
        let mut eps = Vec::new();
        for i in 0..400 {
            let arm = u16::from(i % 2 == 1);
            eps.push(Credited {
                context: 0,
                realised: arm,
                reward: Some(0.4 + 0.2 * f64::from(arm) + 0.1 * rng.normal()),
            });
        }
        let shrunk = *cumulative(&eps).last().unwrap();
        assert!((shrunk - 200.0 * 0.2).abs() < 4.0, "{shrunk}");
    }
}
