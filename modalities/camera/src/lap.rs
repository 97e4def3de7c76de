//! §4.4's lap rule: at the end of a lap, accept L3's best frame if its confidence exceeds τ_conf, or
//! if the frame is too blurred to be worth sending (raw Laplacian variance below τ_valid); otherwise
//! escalate that frame and accept L4 only when its confidence beats L3's.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LapRule {
    pub tau_conf: f64,
    pub tau_valid: f64,
}

impl Default for LapRule {
    /// The paper's values: τ_conf = 0.5, τ_valid = 20.
    fn default() -> Self {
        Self { tau_conf: 0.5, tau_valid: 20.0 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LapRoute {
    /// Peak confidence above τ_conf.
    AcceptConfident,
    /// Unsure, but too blurred for L4 to help.
    AcceptDegraded,
    Escalate,
}

/// A class and its confidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    pub label: String,
    pub confidence: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    L3,
    L4,
}

impl LapRule {
    pub fn route(&self, peak_confidence: f64, laplacian_var: f64) -> LapRoute {
        if peak_confidence > self.tau_conf {
            LapRoute::AcceptConfident
        } else if laplacian_var < self.tau_valid {
            LapRoute::AcceptDegraded
        } else {
            LapRoute::Escalate
        }
    }

    /// Conditional acceptance: L4's answer wins only with a strictly higher confidence.
    pub fn merge(l3: Prediction, l4: Option<Prediction>) -> (Prediction, Source) {
        match l4 {
            Some(p) if p.confidence > l3.confidence => (p, Source::L4),
            _ => (l3, Source::L3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lap_truth_table() {
        let r = LapRule::default();
        assert_eq!(r.route(0.9, 5.0), LapRoute::AcceptConfident);
        assert_eq!(r.route(0.9, 500.0), LapRoute::AcceptConfident);
        assert_eq!(r.route(0.4, 5.0), LapRoute::AcceptDegraded);
        assert_eq!(r.route(0.4, 500.0), LapRoute::Escalate);
        // Boundaries: "exceeds τ_conf" is strict; sharpness equal to τ_valid is sharp enough.
        assert_eq!(r.route(0.5, 500.0), LapRoute::Escalate);
        assert_eq!(r.route(0.4, 20.0), LapRoute::Escalate);
        assert_eq!(r.route(f64::NAN, 500.0), LapRoute::Escalate);
    }

    #[test]
    fn l4_accepted_only_when_more_confident() {
        let l3 = Prediction { label: "orange".into(), confidence: 0.4 };
        let hi = Prediction { label: "lemon".into(), confidence: 0.7 };
        let lo = Prediction { label: "lemon".into(), confidence: 0.3 };
        assert_eq!(LapRule::merge(l3.clone(), Some(hi.clone())), (hi, Source::L4));
        assert_eq!(LapRule::merge(l3.clone(), Some(lo)).1, Source::L3);
        assert_eq!(LapRule::merge(l3.clone(), None), (l3, Source::L3));
    }
}
