//! Rewards for L2. The camera's is once per lap: `α·max Conf_L3 + (1−α)·Sharpness`, with the
//! sharpness of the frame that gave the highest confidence (§4.3, α = 0.9).

/// A reward computed from what L3 reported over one episode (a lap, an utterance, a window).
pub trait Reward {
    /// Feeds one frame's L3 confidence and normalised sharpness (both in [0, 1]).
    fn observe(&mut self, confidence: f64, sharpness: f64);
    /// The episode's reward in [0, 1], or `None` if nothing usable was observed; resets.
    fn finish(&mut self) -> Option<f64>;
}

/// §4.3's lap reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LapReward {
    pub alpha: f64,
    best: Option<(f64, f64)>,
}

impl LapReward {
    pub const PAPER_ALPHA: f64 = 0.9;

    pub fn new(alpha: f64) -> Self {
        Self { alpha: alpha.clamp(0.0, 1.0), best: None }
    }
    /// The frame with the highest confidence so far: (confidence, sharpness).
    pub fn best(&self) -> Option<(f64, f64)> {
        self.best
    }
}

impl Default for LapReward {
    fn default() -> Self {
        Self::new(Self::PAPER_ALPHA)
    }
}

impl Reward for LapReward {
    fn observe(&mut self, confidence: f64, sharpness: f64) {
        if !(confidence.is_finite() && sharpness.is_finite()) {
            return;
        }
        let (c, s) = (confidence.clamp(0.0, 1.0), sharpness.clamp(0.0, 1.0));
        if self.best.is_none_or(|(bc, _)| c > bc) {
            self.best = Some((c, s));
        }
    }
    fn finish(&mut self) -> Option<f64> {
        self.best.take().map(|(c, s)| self.alpha * c + (1.0 - self.alpha) * s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lap_reward_uses_the_sharpness_of_the_most_confident_frame() {
        let mut r = LapReward::default();
        r.observe(0.3, 0.9);
        r.observe(0.8, 0.2);
        r.observe(0.5, 1.0);
        r.observe(f64::NAN, 1.0);
        let v = r.finish().unwrap();
        assert!((v - (0.9 * 0.8 + 0.1 * 0.2)).abs() < 1e-12);
        assert_eq!(r.finish(), None);
    }
}
