//! The cochlea's reward, one implementation for the bench and `atid serve`: the spotter's best
//! averaged score on the utterance's keyword (on any keyword when there is no ground truth) plus
//! 0.02 × the SNR the chain gained over the keyword's span (±10 dB), measured on the speech and
//! noise tracks it processed as shadows.
//!
//! What L2 learns from is this reward *relative to L1's own setting on the same sound*
//! ([`crate::cochlea::Reference`]): the episode's reward minus the reference chain's. The arms are
//! digital gain and suppression, so the counterfactual is exact, and the difference cancels what
//! the utterance contributes to both (how loud, noisy and clearly spoken it was) — common random
//! numbers, as in ranking and selection by simulation (Nelson & Matejcik 1995). Arms are ranked
//! as before (the reference's mean is the same for every arm of a context); their rewards differ
//! by far less from one utterance to the next.

/// The reward's SNR term: this much per dB of SNR gained, the gain clamped to ±[`SNR_CLAMP_DB`].
pub const SNR_WEIGHT: f64 = 0.02;
pub const SNR_CLAMP_DB: f64 = 10.0;

/// 10·log₁₀ of the energy ratio of `s` to `n` (each floored at 1e-20).
pub fn snr_db(s: &[f32], n: &[f32]) -> f64 {
    let e = |x: &[f32]| x.iter().map(|v| f64::from(*v) * f64::from(*v)).sum::<f64>();
    10.0 * (e(s).max(1e-20) / e(n).max(1e-20)).log10()
}

/// The reward of an utterance heard with `confidence` on its keyword, its speech-to-noise ratio
/// going from `snr_in_db` to `snr_out_db`.
pub fn reward(confidence: f64, snr_in_db: f64, snr_out_db: f64) -> f64 {
    confidence + SNR_WEIGHT * (snr_out_db - snr_in_db).clamp(-SNR_CLAMP_DB, SNR_CLAMP_DB)
}

/// An utterance's ground truth: the keyword's span (samples) in the input tracks.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    pub span: (usize, usize),
    pub speech: &'a [f32],
    pub noise: &'a [f32],
}

/// One utterance as one chain heard it.
#[derive(Debug, Clone, Default)]
pub struct Utterance {
    /// Best averaged score of the target keyword (of any of `keywords` without a target).
    pub confidence: f32,
    s_out: Vec<f32>,
    n_out: Vec<f32>,
}

impl Utterance {
    /// After a frame: the spotter's averaged scores, and the frame's speech and noise tracks as
    /// the chain output them (with ground truth).
    pub fn hear(
        &mut self,
        average: &[f32],
        target: Option<usize>,
        keywords: &[usize],
        tracks: Option<(&[f32], &[f32])>,
    ) {
        let score = match target {
            Some(t) => average.get(t).copied(),
            None => keywords.iter().filter_map(|&k| average.get(k).copied()).reduce(f32::max),
        };
        if let Some(p) = score {
            self.confidence = self.confidence.max(p);
        }
        if let Some((s, n)) = tracks {
            self.s_out.extend_from_slice(s);
            self.n_out.extend_from_slice(n);
        }
    }

    /// The SNR over the keyword's span in the input and, one frame later (the suppressor's
    /// delay), in the output: (in, out) in dB; `None` when the output does not cover it.
    pub fn snr(&self, t: &Truth) -> Option<(f64, f64)> {
        let (a, b) = (t.span.0.min(t.speech.len()), t.span.1.min(t.speech.len()).min(t.noise.len()));
        let snr_in = snr_db(&t.speech[a..b.max(a)], &t.noise[a..b.max(a)]);
        let f = crate::dsp::FRAME;
        let (oa, ob) = ((a + f).min(self.s_out.len()), (b + f).min(self.s_out.len()).min(self.n_out.len()));
        (oa < ob).then(|| (snr_in, snr_db(&self.s_out[oa..ob], &self.n_out[oa..ob])))
    }

    /// The utterance's reward: with ground truth, confidence + the SNR term (`None` when the
    /// output does not cover the keyword); without, the confidence.
    pub fn reward(&self, truth: Option<&Truth>) -> Option<f64> {
        let c = f64::from(self.confidence);
        match truth {
            Some(t) => self.snr(t).map(|(i, o)| reward(c, i, o)),
            None => Some(c),
        }
    }

    pub fn clear(&mut self) {
        self.confidence = 0.0;
        self.s_out.clear();
        self.n_out.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dsp::FRAME;

    #[test]
    fn the_reward_is_the_keyword_confidence_plus_the_clamped_snr_gain() {
        assert!((reward(0.5, 0.0, 5.0) - 0.6).abs() < 1e-12);
        assert!((reward(0.5, 0.0, 50.0) - 0.7).abs() < 1e-12, "the SNR term is clamped at +10 dB");
        assert!((reward(0.5, 10.0, -40.0) - 0.3).abs() < 1e-12, "and at -10 dB");
    }

    #[test]
    fn an_utterance_scores_its_target_or_else_its_best_keyword_and_its_shifted_span() {
        let mut u = Utterance::default();
        u.hear(&[0.9, 0.2, 0.4], Some(2), &[1, 2], None);
        u.hear(&[0.9, 0.3, 0.1], Some(2), &[1, 2], None);
        assert_eq!(u.confidence, 0.4, "the target's best score, not the silence class's");
        let mut v = Utterance::default();
        v.hear(&[0.9, 0.2, 0.4], None, &[1, 2], None);
        assert_eq!(v.confidence, 0.4, "without a target, the best keyword's");
        assert_eq!(v.reward(None), Some(0.4f32 as f64));

        // Speech at twice the noise's amplitude on the input; the output, one frame late, at
        // ten times.
        let n = 4 * FRAME;
        let (speech, noise) = (vec![0.2f32; n], vec![0.1f32; n]);
        let mut w = Utterance::default();
        for k in 0..4 {
            let gain = if k == 0 { 1.0 } else { 5.0 };
            w.hear(&[0.0, 0.5], Some(1), &[1], Some((&vec![0.2 * gain; FRAME], &vec![0.1f32; FRAME])));
        }
        let t = Truth { span: (0, 2 * FRAME), speech: &speech, noise: &noise };
        let (i, o) = w.snr(&t).expect("covered");
        assert!((i - 20.0 * 2f64.log10()).abs() < 1e-6 && (o - 20.0 * 10f64.log10()).abs() < 1e-4, "{i} {o}");
        let late = Truth { span: (3 * FRAME, 4 * FRAME), ..t };
        assert_eq!(w.reward(Some(&late)), None, "the output ends before the shifted span");
    }
}
