//! Off-policy evaluation: score a candidate policy (e.g. a lookup table) from logged decisions,
//! each carrying the propensity of the logging policy.

use serde::{Deserialize, Serialize};

use super::table::LookupTable;
use crate::clock::Timestamp;

/// One logged L2 decision.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DecisionRecord {
    pub at: Timestamp,
    pub context: u16,
    pub arm: u16,
    pub propensity: f64,
    pub reward: Option<f64>,
}

/// A policy to evaluate: the probability that it picks `arm` in `context`.
pub trait TargetPolicy {
    fn probability(&self, context: u16, arm: u16) -> f64;
}

/// A table as a deterministic policy; contexts without an entry play `fallback` (L1's zero arm).
pub struct TablePolicy<'a> {
    pub table: &'a LookupTable,
    pub fallback: u16,
}

impl TargetPolicy for TablePolicy<'_> {
    fn probability(&self, context: u16, arm: u16) -> f64 {
        let chosen = self.table.get(context).map_or(self.fallback, |e| e.arm);
        if chosen == arm { 1.0 } else { 0.0 }
    }
}

impl<F: Fn(u16) -> u16> TargetPolicy for F {
    fn probability(&self, context: u16, arm: u16) -> f64 {
        if self(context) == arm { 1.0 } else { 0.0 }
    }
}

/// An off-policy estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Inverse propensity scoring: mean of w·r.
    pub ips: f64,
    /// Standard error of the IPS mean.
    pub ips_stderr: f64,
    /// Self-normalised IPS: Σ w·r / Σ w.
    pub snips: f64,
    /// Effective sample size (Σw)² / Σw².
    pub ess: f64,
    /// Records used (with a reward and a positive, finite propensity).
    pub n: usize,
    /// Records skipped (no reward, or an unusable propensity).
    pub skipped: usize,
}

/// Scores `policy` on `logs`. Records without a reward or with a propensity outside (0, 1] are
/// skipped and counted.
pub fn evaluate(logs: &[DecisionRecord], policy: &dyn TargetPolicy) -> Estimate {
    let (mut n, mut skipped) = (0usize, 0usize);
    let (mut sw, mut sw2, mut swr, mut swr2) = (0.0, 0.0, 0.0, 0.0);
    for d in logs {
        let Some(r) = d.reward.filter(|r| r.is_finite()) else {
            skipped += 1;
            continue;
        };
        if !(d.propensity.is_finite() && d.propensity > 0.0 && d.propensity <= 1.0) {
            skipped += 1;
            continue;
        }
        let w = policy.probability(d.context, d.arm) / d.propensity;
        n += 1;
        sw += w;
        sw2 += w * w;
        swr += w * r;
        swr2 += (w * r) * (w * r);
    }
    if n == 0 {
        return Estimate { ips: f64::NAN, ips_stderr: f64::NAN, snips: f64::NAN, ess: 0.0, n, skipped };
    }
    let nf = n as f64;
    let ips = swr / nf;
    let var = if n > 1 { ((swr2 / nf) - ips * ips).max(0.0) * nf / (nf - 1.0) } else { f64::NAN };
    Estimate {
        ips,
        ips_stderr: (var / nf).sqrt(),
        snips: if sw > 0.0 { swr / sw } else { f64::NAN },
        ess: if sw2 > 0.0 { sw * sw / sw2 } else { 0.0 },
        n,
        skipped,
    }
}
