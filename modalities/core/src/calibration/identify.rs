//! Best-arm identification for L2: when a context's arm may become a table entry (the
//! consolidation rule) and which arm to try next to get there (LUCB).
//!
//! The rule is (ε, δ)-PAC: it consolidates arm â of a context only when â is ε-good — its mean
//! reward at most ε below the best feasible arm's — with error at most δ (Even-Dar et al. 2006;
//! Kalyanakrishnan et al. 2012, LUCB; Mason et al. 2020, ε-good arm identification). Two bounds:
//!
//! - [`Bound::Posterior`] (default): the Bayesian form. Under a normal model with Jeffreys prior each
//!   arm's mean has a Student-t posterior; â passes when Σ_j P(μ_j − μ_â > ε | data) ≤ δ over
//!   every other feasible arm j (a union bound; the difference of two t posteriors by Welch and
//!   Satterthwaite). Under that prior the posterior tail is the one-sided p-value of Welch's
//!   t-test, so checking after every pull would spend δ again and again: the check after a
//!   context's n-th pull uses δ/(k(k+1)), k = ⌊log₂ n⌋ + 1, which sums to δ over the doubling
//!   epochs (the stitching of Howard et al. 2021; repeated checks within an epoch are not paid
//!   for separately — `tests/identification.rs` measures the error that leaves).
//! - [`Bound::EmpiricalBernstein`]: distribution-free for rewards in a known range R. Per arm the
//!   smaller of Hoeffding's and Maurer and Pontil's (2009, Thm. 4) radius, each at δ/(2·K·n(n+1))
//!   for an arm with n pulls, so all K arms' intervals hold at every n at once with probability
//!   ≥ 1 − δ (the union over n as in Mnih et al. 2008, empirical Bernstein stopping). â passes
//!   when LCB(â) ≥ UCB(j) − ε for every other feasible arm j. It needs far more pulls.
//!
//! Tie rule: among the arms that pass, the zero arm (L1's own setting) when it does, else the
//! context's current entry when it still does, else the arm with the highest mean — provided it
//! looks more than ε/2 better than both the zero arm and the entry. So an entry changes when the
//! evidence turns against it (or for L1's own setting), not whenever two tied arms swap places.

use serde::{Deserialize, Serialize};

use super::bandit::ArmStats;
use crate::rng::Rng;

/// Which bound backs the consolidation rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Bound {
    /// Student-t posteriors per arm, union bound over the other arms.
    Posterior,
    /// Anytime Hoeffding / empirical-Bernstein intervals for rewards in an interval of width `range`.
    EmpiricalBernstein { range: f64 },
}

/// When a context's arm becomes a table entry: every feasible arm (see `Bandit::feasible`) has at
/// least `min_pulls` pulls (at least 1), and an arm is ε-good with error at most δ under
/// `bound`. `epsilon` is in reward units. `prior_sd` is the posterior's prior on an arm's reward
/// spread, worth one observation (a scaled inverse-χ² prior with one degree of freedom): it keeps
/// two or three identical rewards from claiming certainty and fades as pulls accumulate. The
/// rule re-runs on every call, so an entry follows evidence that turns against it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Consolidation {
    pub epsilon: f64,
    pub delta: f64,
    #[serde(default = "min_pulls")]
    pub min_pulls: u32,
    #[serde(default = "prior_sd")]
    pub prior_sd: f64,
    #[serde(default = "default_bound")]
    pub bound: Bound,
}

fn min_pulls() -> u32 {
    2
}
fn prior_sd() -> f64 {
    0.25
}
fn default_bound() -> Bound {
    Bound::Posterior
}

impl Default for Consolidation {
    /// ε = 0.05 and δ = 0.05: see docs/design/l1-l2.md (L2) for what that means per modality.
    fn default() -> Self {
        Self { epsilon: 0.05, delta: 0.05, min_pulls: min_pulls(), prior_sd: prior_sd(), bound: Bound::Posterior }
    }
}

/// A rule whose numbers cannot mean anything.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RuleError {
    #[error("consolidation.epsilon = {0}: must be finite and ≥ 0 (reward units)")]
    Epsilon(f64),
    #[error("consolidation.delta = {0}: must be in (0, 1)")]
    Delta(f64),
    #[error("consolidation.prior_sd = {0}: must be finite and > 0 (reward units)")]
    PriorSd(f64),
    #[error("consolidation.bound.range = {0}: must be finite and > 0")]
    Range(f64),
}

impl Consolidation {
    pub fn check(&self) -> Result<(), RuleError> {
        if !(self.epsilon.is_finite() && self.epsilon >= 0.0) {
            return Err(RuleError::Epsilon(self.epsilon));
        }
        if !(self.delta > 0.0 && self.delta < 1.0) {
            return Err(RuleError::Delta(self.delta));
        }
        if !(self.prior_sd.is_finite() && self.prior_sd > 0.0) {
            return Err(RuleError::PriorSd(self.prior_sd));
        }
        if let Bound::EmpiricalBernstein { range } = self.bound
            && !(range.is_finite() && range > 0.0)
        {
            return Err(RuleError::Range(range));
        }
        Ok(())
    }
    fn min_pulls(&self) -> u32 {
        self.min_pulls.max(1)
    }
}

impl std::fmt::Display for Consolidation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let bound = match self.bound {
            Bound::Posterior => "Student-t posteriors".to_string(),
            Bound::EmpiricalBernstein { range } => format!("empirical Bernstein, range {range}"),
        };
        write!(f, "ε = {}, δ = {}, ≥ {} pulls per arm, {bound}", self.epsilon, self.delta, self.min_pulls())
    }
}

/// One context's arms as the rule sees them.
pub(crate) struct Evidence<'a, F: Fn(usize) -> bool> {
    pub stats: &'a [ArmStats],
    pub feasible: F,
    pub zero: usize,
    /// The context's table entry, if it has one.
    pub incumbent: Option<usize>,
}

impl<F: Fn(usize) -> bool> Evidence<'_, F> {
    fn arms(&self) -> impl Iterator<Item = (usize, &ArmStats)> {
        self.stats.iter().enumerate().filter(|(a, _)| (self.feasible)(*a))
    }

    /// True when every feasible arm has the pulls the rule needs.
    fn ready(&self, rule: &Consolidation) -> bool {
        let n = rule.min_pulls();
        self.arms().all(|(_, s)| s.pulls >= n)
    }

    fn best_mean(&self) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for (a, s) in self.arms().filter(|(_, s)| s.pulls > 0) {
            if best.is_none_or(|(_, m)| s.mean() > m) {
                best = Some((a, s.mean()));
            }
        }
        best.map(|(a, _)| a)
    }

    /// The arm the rule consolidates to, if any (the tie rule in the module doc).
    pub fn candidate(&self, rule: &Consolidation) -> Option<usize> {
        if !self.ready(rule) {
            return None;
        }
        let best = self.best_mean()?;
        let level = self.level(rule);
        let zero = Some(self.zero).filter(|&z| (self.feasible)(z));
        let incumbent = self.incumbent.filter(|&i| i < self.stats.len() && (self.feasible)(i) && Some(i) != zero);
        for a in [zero, incumbent].into_iter().flatten() {
            if self.passes(rule, a, level) {
                return Some(a);
            }
        }
        // The entry, and L1's own setting, give way only to an arm that looks more than ε/2 better.
        let close = |a: Option<usize>| {
            a.is_some_and(|a| {
                self.stats[a].pulls > 0 && self.stats[a].mean() >= self.stats[best].mean() - rule.epsilon / 2.0
            })
        };
        (Some(best) != zero && !close(zero) && !close(incumbent) && self.passes(rule, best, level)).then_some(best)
    }

    /// The error a check may spend. The rule is checked again after every pull, so δ is shared
    /// out over the doubling epochs of the context's pulls n (epoch k = ⌊log₂ n⌋ + 1 spends
    /// δ/(k(k+1)), Σₖ = δ), as stitched confidence sequences do (Howard et al. 2021).
    fn level(&self, rule: &Consolidation) -> f64 {
        let n: f64 = self.stats.iter().map(|s| f64::from(s.pulls)).sum::<f64>().max(1.0);
        let k = n.log2().floor() + 1.0;
        rule.delta / (k * (k + 1.0))
    }

    /// Is arm `a` ε-good with error at most δ?
    fn passes(&self, rule: &Consolidation, a: usize, level: f64) -> bool {
        let sa = self.stats[a];
        match rule.bound {
            Bound::Posterior => {
                let mut err = 0.0;
                for (_, sj) in self.arms().filter(|&(j, _)| j != a) {
                    err += p_exceeds(sj, &sa, rule.epsilon, rule.prior_sd);
                    if err > level {
                        return false;
                    }
                }
                true
            }
            // Its radii hold at every count already (δ is split over arms and counts inside
            // `eb_radius`), so `level` does not apply.
            Bound::EmpiricalBernstein { range } => {
                let k = self.stats.len();
                let lcb = sa.mean() - eb_radius(&sa, k, rule.delta, range);
                self.arms()
                    .filter(|&(j, _)| j != a)
                    .all(|(_, sj)| lcb >= sj.mean() + eb_radius(sj, k, rule.delta, range) - rule.epsilon)
            }
        }
    }

    /// LUCB's next arm: an arm short of the rule's pulls (the least pulled), else the
    /// candidate once there is one, else the more uncertain of the leader (the zero arm while its
    /// mean is within ε of the best, else the best) and the challenger that most threatens it.
    pub fn lucb(&self, rule: &Consolidation) -> Option<usize> {
        let n = rule.min_pulls();
        if let Some((a, _)) = self.arms().filter(|(_, s)| s.pulls < n).min_by_key(|(_, s)| s.pulls) {
            return Some(a);
        }
        if let Some(a) = self.candidate(rule) {
            return Some(a);
        }

        let best = self.best_mean()?;
        let leader =
            if (self.feasible)(self.zero) && self.stats[self.zero].mean() >= self.stats[best].mean() - rule.epsilon {
                self.zero
            } else {
                best
            };
        let sl = self.stats[leader];
        let k = self.stats.len();
        // The challenger's score and each arm's uncertainty, in the bound's own terms.
        let score = |s: &ArmStats| match rule.bound {
            Bound::Posterior => p_exceeds(s, &sl, rule.epsilon, rule.prior_sd),
            Bound::EmpiricalBernstein { range } => s.mean() + eb_radius(s, k, rule.delta, range),
        };
        let width = |s: &ArmStats| match rule.bound {
            Bound::Posterior => mean_posterior(s, rule.prior_sd).0,
            Bound::EmpiricalBernstein { range } => eb_radius(s, k, rule.delta, range),
        };
        let mut challenger: Option<(usize, f64)> = None;
        for (j, s) in self.arms().filter(|&(j, _)| j != leader) {
            let v = score(s);
            if challenger.is_none_or(|(_, b)| v > b) {
                challenger = Some((j, v));
            }
        }
        let Some((c, _)) = challenger else { return Some(leader) };
        Some(if width(&self.stats[c]) > width(&sl) { c } else { leader })
    }
}

/// An arm's posterior for its mean: (variance of the mean, degrees of freedom). The spread is
/// the sample's pooled with one pseudo-observation of `prior_sd`: s² = (σ₀² + Σ(x − x̄)²) / n.
fn mean_posterior(s: &ArmStats, prior_sd: f64) -> (f64, f64) {
    let n = f64::from(s.pulls.max(1));
    let ss = if s.pulls < 2 { 0.0 } else { s.sd().powi(2) * (n - 1.0) };
    let var = (prior_sd * prior_sd + ss) / n;
    (var / n, n)
}

/// A draw of an arm's mean from the posterior the rule judges it by (Student-t with the variance
/// and degrees of freedom of [`mean_posterior`]; ν > 30 drawn as normal). For an arm with pulls.
pub(crate) fn posterior_draw(s: &ArmStats, prior_sd: f64, rng: &mut Rng) -> f64 {
    let (var, nu) = mean_posterior(s, prior_sd);
    let z = rng.normal();
    let t = if nu > 30.0 {
        z
    } else {
        let k = nu.round().max(1.0) as u32;
        let chi2: f64 = (0..k).map(|_| rng.normal().powi(2)).sum();
        z / (chi2 / f64::from(k)).sqrt().max(1e-12)
    };
    s.mean() + var.sqrt() * t
}

/// P(μ_j − μ_a > ε) under the two arms' independent Student-t posteriors, their difference
/// approximated by Welch–Satterthwaite. 1 for an arm never pulled.
fn p_exceeds(j: &ArmStats, a: &ArmStats, epsilon: f64, prior_sd: f64) -> f64 {
    if j.pulls == 0 || a.pulls == 0 {
        return 1.0;
    }
    let ((vj, dj), (va, da)) = (mean_posterior(j, prior_sd), mean_posterior(a, prior_sd));
    let se = (vj + va).sqrt();
    let nu = (vj + va).powi(2) / (vj * vj / dj + va * va / da);
    let t = (epsilon - (j.mean() - a.mean())) / se;
    1.0 - student_t_cdf(t, nu)
}

/// The anytime radius of an arm with `n` pulls, K arms, level δ (see the module doc).
fn eb_radius(s: &ArmStats, k: usize, delta: f64, range: f64) -> f64 {
    if s.pulls < 2 {
        return f64::INFINITY;
    }
    let n = f64::from(s.pulls);
    let dn = delta / (k as f64 * n * (n + 1.0));
    let hoeffding = range * ((4.0 / dn).ln() / (2.0 * n)).sqrt();
    let var = s.sd().powi(2);
    let l = (8.0 / dn).ln();
    let bernstein = (2.0 * var * l / n).sqrt() + 7.0 * range * l / (3.0 * (n - 1.0));
    hoeffding.min(bernstein)
}

/// The Student-t distribution function with ν > 0 degrees of freedom.
pub fn student_t_cdf(t: f64, nu: f64) -> f64 {
    if t.is_nan() || nu.is_nan() || nu <= 0.0 {
        return f64::NAN;
    }
    if t.is_infinite() {
        return if t > 0.0 { 1.0 } else { 0.0 };
    }
    let x = nu / (nu + t * t);
    let tail = 0.5 * incomplete_beta(x, 0.5 * nu, 0.5);
    if t > 0.0 { 1.0 - tail } else { tail }
}

/// The p-quantile of the Student-t distribution (bisection on [`student_t_cdf`]), p in (0, 1).
pub fn student_t_quantile(p: f64, nu: f64) -> f64 {
    if !(p > 0.0 && p < 1.0) || nu.is_nan() || nu <= 0.0 {
        return f64::NAN;
    }
    let (mut lo, mut hi) = (-1e3, 1e3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_cdf(mid, nu) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-10 {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The regularised incomplete beta function I_x(a, b) by its continued fraction (Lentz).
fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) { front * beta_cf(x, a, b) / a } else { 1.0 - front * beta_cf(1.0 - x, b, a) / b }
}

fn beta_cf(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..300 {
        let m = f64::from(m);
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + aa / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = 1.0 + aa / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-14 {
            break;
        }
    }
    h
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; ~1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut s = G[0];
    for (i, g) in G.iter().enumerate().skip(1) {
        s += g / (x + i as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn student_t_matches_published_quantiles() {
        // Two-sided 95 % quantiles from standard tables.
        for (nu, q) in [(1.0, 12.706), (2.0, 4.303), (5.0, 2.571), (10.0, 2.228), (30.0, 2.042), (1e6, 1.960)] {
            let p = student_t_cdf(q, nu);
            assert!((p - 0.975).abs() < 2e-4, "ν = {nu}: F({q}) = {p}");
            assert!((student_t_cdf(-q, nu) - 0.025).abs() < 2e-4);
        }
        assert!((student_t_cdf(0.0, 3.0) - 0.5).abs() < 1e-12);
        // ν = 1 is Cauchy: F(t) = 1/2 + atan(t)/π.
        let t: f64 = 0.7;
        assert!((student_t_cdf(t, 1.0) - (0.5 + t.atan() / std::f64::consts::PI)).abs() < 1e-10);
        assert!(student_t_cdf(f64::NAN, 3.0).is_nan());
        assert!((student_t_quantile(0.975, 10.0) - 2.228).abs() < 1e-3);
        assert!((student_t_quantile(0.5, 4.0)).abs() < 1e-6);
    }

    #[test]
    fn ln_gamma_matches_factorials() {
        for n in 1..20u32 {
            let f: f64 = (1..n).map(f64::from).product();
            assert!((ln_gamma(f64::from(n)) - f.ln()).abs() < 1e-10, "Γ({n})");
        }
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-12);
    }

    #[test]
    fn broken_rules_are_refused_with_the_key() {
        let bad = Consolidation { delta: 1.5, ..Consolidation::default() };
        assert!(bad.check().unwrap_err().to_string().contains("consolidation.delta"));
        let bad = Consolidation { epsilon: f64::NAN, ..Consolidation::default() };
        assert!(bad.check().unwrap_err().to_string().contains("epsilon"));
        let bad = Consolidation { bound: Bound::EmpiricalBernstein { range: 0.0 }, ..Consolidation::default() };
        assert!(bad.check().is_err());
        assert!(Consolidation::default().check().is_ok());
    }
}
