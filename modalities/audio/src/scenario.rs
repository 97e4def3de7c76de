//! The scenario mixer: a keyword clip placed in a noise bed at a given SNR and speech level, with
//! optional transient bangs. Speech and noise are kept as separate tracks, so that the SNR a
//! processing chain achieves can be measured by running the tracks through the mixture's own
//! gains ([`crate::dsp::NoiseSuppressor`]'s shadows).

use ati_core::rng::Rng;

use crate::dsp::{FRAME, SAMPLE_RATE, db_to_gain, rms};

/// RMS of the frames within 30 dB of the loudest: the level of the speech itself, not of the
/// silence around it.
pub fn active_rms(x: &[f32]) -> f32 {
    let frames: Vec<f32> = x.chunks(FRAME).map(rms).collect();
    let top = frames.iter().copied().fold(0.0f32, f32::max);
    let active: Vec<f32> = frames.into_iter().filter(|r| *r > top * 0.0316).collect();
    if active.is_empty() {
        return 0.0;
    }
    (active.iter().map(|r| r * r).sum::<f32>() / active.len() as f32).sqrt()
}

/// Pink noise (-3 dB/octave) by Paul Kellet's filter on white noise, at unit RMS.
#[allow(clippy::excessive_precision)] // the filter's published coefficients
pub fn pink_noise(n: usize, rng: &mut Rng) -> Vec<f32> {
    let mut b = [0.0f32; 7];
    let mut out: Vec<f32> = (0..n)
        .map(|_| {
            let w = (rng.f64() * 2.0 - 1.0) as f32;
            b[0] = 0.99886 * b[0] + w * 0.0555179;
            b[1] = 0.99332 * b[1] + w * 0.0750759;
            b[2] = 0.96900 * b[2] + w * 0.1538520;
            b[3] = 0.86650 * b[3] + w * 0.3104856;
            b[4] = 0.55000 * b[4] + w * 0.5329522;
            b[5] = -0.7616 * b[5] - w * 0.0168980;
            let y = b[..6].iter().sum::<f32>() + b[6] + w * 0.5362;
            b[6] = w * 0.115926;
            y
        })
        .collect();
    normalise(&mut out);
    out
}

/// Babble: `voices` copies of the talkers' recordings, each looped from a random offset, summed,
/// at unit RMS.
pub fn babble(talkers: &[Vec<f32>], voices: usize, n: usize, rng: &mut Rng) -> Vec<f32> {
    let mut out = vec![0.0f32; n];
    let usable: Vec<&Vec<f32>> = talkers.iter().filter(|t| !t.is_empty()).collect();
    if usable.is_empty() {
        return out;
    }
    for v in 0..voices {
        let t = usable[v % usable.len()];
        let off = rng.below(t.len() as u32) as usize;
        let g = 1.0 / rms(t).max(1e-6);
        for (i, o) in out.iter_mut().enumerate() {
            *o += g * t[(off + i) % t.len()];
        }
    }
    normalise(&mut out);
    out
}

fn normalise(x: &mut [f32]) {
    let r = rms(x);
    if r > 0.0 {
        x.iter_mut().for_each(|v| *v /= r);
    }
}

/// Aurora-2's "clean" condition (Hirsch & Pearce 2000): no noise bed; what is left is the
/// microphone's own noise.
pub const CLEAN: f32 = f32::INFINITY;

/// The microphone's self-noise, dBFS RMS, in every scene: a MEMS microphone's sensitivity of
/// −26 dBFS at 94 dB SPL less its 65 dBA SNR (the ICS-43434 and SPH0645 datasheets), white.
pub const SELF_NOISE_DBFS: f32 = -91.0;

/// How one clip is heard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Condition {
    /// Active speech RMS over the bed's RMS, dB; [`CLEAN`] for no bed.
    pub snr_db: f32,
    /// Active speech RMS, dBFS.
    pub speech_dbfs: f32,
    /// A transient bang (a 5 ms burst decaying over 20 ms) with this peak, dBFS.
    pub bang_dbfs: Option<f32>,
}

/// One clip: speech and noise tracks of equal length.
#[derive(Debug, Clone)]
pub struct Scene {
    pub speech: Vec<f32>,
    pub noise: Vec<f32>,
    /// Where the keyword starts, samples.
    pub onset: usize,
}

impl Scene {
    pub fn mix(&self) -> Vec<f32> {
        self.speech.iter().zip(&self.noise).map(|(s, n)| s + n).collect()
    }
    pub fn duration_s(&self) -> f32 {
        self.speech.len() as f32 / SAMPLE_RATE as f32
    }
}

/// Places `keyword` at `onset` in `total` samples of `bed` (looped from a random offset), scaled to
/// the condition's speech level and SNR; adds the microphone's self-noise and the bang, if any, to
/// the noise track, the bang at a random time in the keyword.
pub fn compose(keyword: &[f32], bed: &[f32], cond: &Condition, total: usize, onset: usize, rng: &mut Rng) -> Scene {
    let mut speech = vec![0.0f32; total];
    let g = db_to_gain(cond.speech_dbfs) / active_rms(keyword).max(1e-6);
    for (i, v) in keyword.iter().enumerate() {
        if let Some(s) = speech.get_mut(onset + i) {
            *s = v * g;
        }
    }
    let mut noise = vec![0.0f32; total];
    if !bed.is_empty() && cond.snr_db.is_finite() {
        let nrms = db_to_gain(cond.speech_dbfs - cond.snr_db) / rms(bed).max(1e-9);
        let off = rng.below(bed.len() as u32) as usize;
        for (i, n) in noise.iter_mut().enumerate() {
            *n = bed[(off + i) % bed.len()] * nrms;
        }
    }
    let self_noise = f64::from(db_to_gain(SELF_NOISE_DBFS));
    for n in &mut noise {
        *n += (self_noise * rng.normal()) as f32;
    }
    if let Some(b) = cond.bang_dbfs {
        let at = onset + rng.below(keyword.len().max(1) as u32) as usize;
        let amp = db_to_gain(b);
        let len = SAMPLE_RATE as usize / 40;
        for k in 0..len {
            if let Some(n) = noise.get_mut(at + k) {
                let env = if k < len / 5 { 1.0 } else { (-((k - len / 5) as f32) / (len as f32 / 6.0)).exp() };
                let sign = if rng.below(2) == 0 { -1.0 } else { 1.0 };
                *n += sign * amp * env * (0.6 + 0.4 * rng.f64() as f32);
            }
        }
    }
    Scene { speech, noise, onset }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dsp::dbfs;

    #[test]
    fn compose_hits_the_requested_level_and_snr() {
        let mut rng = Rng::seed(3);
        let kw: Vec<f32> =
            (0..8000).map(|i| (i as f32 * 0.05).sin() * if i % 4000 < 3000 { 1.0 } else { 0.0 }).collect();
        let bed = pink_noise(32000, &mut rng);
        let cond = Condition { snr_db: 10.0, speech_dbfs: -30.0, bang_dbfs: None };
        let s = compose(&kw, &bed, &cond, 24000, 4000, &mut rng);
        assert!((dbfs(active_rms(&s.speech)) + 30.0).abs() < 0.1);
        assert!((dbfs(rms(&s.noise)) + 40.0).abs() < 0.5);
        let bang = compose(&kw, &bed, &Condition { bang_dbfs: Some(-1.0), ..cond }, 24000, 4000, &mut rng);
        let p = bang.noise.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(dbfs(p) > -3.0 && dbfs(p) < 0.5, "bang peak {} dBFS", dbfs(p));
    }

    #[test]
    fn a_clean_scene_has_only_the_microphones_own_noise() {
        let mut rng = Rng::seed(4);
        let kw: Vec<f32> = (0..8000).map(|i| (i as f32 * 0.05).sin()).collect();
        let bed = pink_noise(32000, &mut rng);
        let cond = Condition { snr_db: CLEAN, speech_dbfs: -18.0, bang_dbfs: None };
        let s = compose(&kw, &bed, &cond, 24000, 4000, &mut rng);
        assert!((dbfs(rms(&s.noise)) - SELF_NOISE_DBFS).abs() < 0.2, "{} dBFS", dbfs(rms(&s.noise)));
        let snr = crate::reward::snr_db(&s.speech[4000..12000], &s.noise[4000..12000]);
        assert!(snr.is_finite() && (snr - 73.0).abs() < 1.0, "clean SNR {snr} dB");
    }
}
