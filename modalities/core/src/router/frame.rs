//! §3.4: escalate only if L3 is uncertain, the input is not blinded, the deadline can hold a full
//! escalation cycle, and the expected benefit beats the cost. Uncertain but blinded → ask L2 to
//! resample instead of offloading.

use serde::{Deserialize, Serialize};

use crate::clock::Timestamp;
use crate::qv::{Metric, QualityVector};

/// QV thresholds beyond which a frame counts as blinded. Metrics absent from the QV pass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QualityGate {
    /// Minimum raw Laplacian variance (the prototype's τ_valid = 20).
    pub min_laplacian_var: f64,
    pub max_saturation_ratio: f64,
    pub max_dark_ratio: f64,
    pub min_mean_luminance: f64,
    pub max_clipping_ratio: f64,
    pub min_snr_db: f64,
}

impl Default for QualityGate {
    fn default() -> Self {
        Self {
            min_laplacian_var: 20.0,
            max_saturation_ratio: 0.5,
            max_dark_ratio: 0.9,
            min_mean_luminance: 0.02,
            max_clipping_ratio: 0.2,
            min_snr_db: 0.0,
        }
    }
}

impl QualityGate {
    /// True when the QV says the sensor is effectively blinded.
    pub fn blinded(&self, qv: &QualityVector) -> bool {
        let below = |m, t: f64| qv.get(m).is_some_and(|v| v < t);
        let above = |m, t: f64| qv.get(m).is_some_and(|v| v > t);
        below(Metric::LaplacianVar, self.min_laplacian_var)
            || above(Metric::SaturationRatio, self.max_saturation_ratio)
            || above(Metric::DarkRatio, self.max_dark_ratio)
            || below(Metric::MeanLuminance, self.min_mean_luminance)
            || above(Metric::ClippingRatio, self.max_clipping_ratio)
            || below(Metric::SnrDb, self.min_snr_db)
    }
}

/// Everything the per-frame rule looks at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameInputs {
    /// L3's uncertainty u(x) (e.g. 1 − max softmax).
    pub uncertainty: f64,
    /// τ_task.
    pub tau: f64,
    pub blinded: bool,
    pub now: Timestamp,
    /// Expected network round trip, ns.
    pub rtt_ns: u64,
    /// Expected L4 inference time, ns.
    pub l4_inference_ns: u64,
    pub deadline: Timestamp,
    /// Expected reduction of error from escalating, in the same units as `cost`.
    pub expected_benefit: f64,
    pub cost: f64,
}

/// The four conditions, each as evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Conditions {
    pub uncertain: bool,
    pub quality_ok: bool,
    pub deadline_ok: bool,
    pub benefit_ok: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Route {
    /// Keep L3's answer.
    Local,
    /// Send the payload to L4 (advisory; the loop does not wait).
    Escalate,
    /// The frame is too degraded to be worth offloading: ask L2 for another capture.
    Resample,
}

/// The per-frame routing decision. Non-finite numbers make their condition false.
pub fn route(x: &FrameInputs) -> (Route, Conditions) {
    let c = Conditions {
        uncertain: x.uncertainty > x.tau,
        quality_ok: !x.blinded,
        deadline_ok: x
            .now
            .0
            .checked_add(x.rtt_ns)
            .and_then(|t| t.checked_add(x.l4_inference_ns))
            .is_some_and(|t| t <= x.deadline.0),
        benefit_ok: x.expected_benefit > x.cost,
    };
    let r = match c {
        Conditions { uncertain: false, .. } => Route::Local,
        Conditions { quality_ok: false, .. } => Route::Resample,
        Conditions { deadline_ok: true, benefit_ok: true, .. } => Route::Escalate,
        _ => Route::Local,
    };
    (r, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> FrameInputs {
        FrameInputs {
            uncertainty: 0.8,
            tau: 0.5,
            blinded: false,
            now: Timestamp(0),
            rtt_ns: 2_000_000_000,
            l4_inference_ns: 220_000_000,
            deadline: Timestamp(3_000_000_000),
            expected_benefit: 1.0,
            cost: 0.1,
        }
    }

    #[test]
    fn truth_table_over_all_sixteen_combinations() {
        for bits in 0u8..16 {
            let (u, q, d, b) = (bits & 1 != 0, bits & 2 != 0, bits & 4 != 0, bits & 8 != 0);
            let mut x = base();
            x.uncertainty = if u { 0.8 } else { 0.2 };
            x.blinded = !q;
            x.deadline = if d { Timestamp(3_000_000_000) } else { Timestamp(1_000_000_000) };
            x.cost = if b { 0.1 } else { 2.0 };
            let (r, c) = route(&x);
            assert_eq!(c, Conditions { uncertain: u, quality_ok: q, deadline_ok: d, benefit_ok: b });
            let want = if !u {
                Route::Local
            } else if !q {
                Route::Resample
            } else if d && b {
                Route::Escalate
            } else {
                Route::Local
            };
            assert_eq!(r, want, "u={u} q={q} d={d} b={b}");
        }
    }

    #[test]
    fn deadline_boundary_is_inclusive_and_overflow_is_infeasible() {
        let mut x = base();
        x.deadline = Timestamp(2_220_000_000);
        assert!(route(&x).1.deadline_ok);
        x.deadline = Timestamp(2_219_999_999);
        assert!(!route(&x).1.deadline_ok);
        x.now = Timestamp(u64::MAX - 1);
        x.deadline = Timestamp(u64::MAX);
        assert!(!route(&x).1.deadline_ok);
        x = base();
        x.uncertainty = f64::NAN;
        assert_eq!(route(&x).0, Route::Local);
    }

    #[test]
    fn quality_gate_flags_blinded_frames() {
        let g = QualityGate::default();
        assert!(!g.blinded(&QualityVector::new()));
        assert!(g.blinded(&QualityVector::new().with(Metric::LaplacianVar, 5.0)));
        assert!(g.blinded(&QualityVector::new().with(Metric::SaturationRatio, 0.8)));
        assert!(!g.blinded(&QualityVector::new().with(Metric::LaplacianVar, 50.0).with(Metric::MeanLuminance, 0.4)));
    }
}
