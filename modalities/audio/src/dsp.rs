//! DSP on 10 ms frames (160 samples at 16 kHz): the level trackers that give L1/L2 their readings,
//! digital gain with saturation, a Wiener noise suppressor with a per-bin noise-floor tracker, and
//! the passive AGC baseline. Samples are `f32` in [-1, 1) (full scale = 1, as `dasp` converts
//! `i16`).

use std::sync::Arc;

use dasp::Sample;
use realfft::num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

pub const SAMPLE_RATE: u32 = 16_000;
/// Samples in one 10 ms frame.
pub const FRAME: usize = 160;
/// Levels below this are reported as this (digital silence).
pub const FLOOR_DBFS: f32 = -120.0;

#[inline]
pub fn dbfs(amplitude: f32) -> f32 {
    if amplitude > 0.0 { (20.0 * amplitude.log10()).max(FLOOR_DBFS) } else { FLOOR_DBFS }
}

/// [`dbfs`] of an input level, which cannot exceed full scale.
#[inline]
fn input_dbfs(amplitude: f32) -> f32 {
    dbfs(amplitude).min(0.0)
}

#[inline]
pub fn db_to_gain(db: f32) -> f32 {
    10f32.powf(db / 20.0)
}

pub fn rms(x: &[f32]) -> f32 {
    if x.is_empty() {
        return 0.0;
    }
    (x.iter().map(|v| v * v).sum::<f32>() / x.len() as f32).sqrt()
}

pub fn peak(x: &[f32]) -> f32 {
    x.iter().fold(0.0f32, |m, v| m.max(v.abs()))
}

pub fn to_f32(x: &[i16], out: &mut Vec<f32>) {
    out.clear();
    out.extend(x.iter().map(|s| s.to_sample::<f32>()));
}

/// Converts to 16 bits, saturating; returns how many samples were clipped.
pub fn to_i16(x: &[f32], out: &mut Vec<i16>) -> usize {
    out.clear();
    let mut clipped = 0;
    for v in x {
        if v.abs() >= 1.0 {
            clipped += 1;
        }
        out.push(v.clamp(-1.0, 1.0).to_sample::<i16>());
    }
    clipped
}

/// The readings L1 and L2 see for one input frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelReadings {
    /// Peak with a slow release, dBFS.
    pub peak: f32,
    /// Noise floor, dBFS.
    pub noise: f32,
    /// Active speech level, dBFS.
    pub speech: f32,
    /// This frame's RMS, dBFS.
    pub rms: f32,
}

impl LevelReadings {
    /// The blind SNR estimate: speech level over the noise floor.
    pub fn snr_db(&self) -> f32 {
        self.speech - self.noise
    }
}

/// Input level trackers. The peak holds with a release of `release_db_s`; the noise floor follows
/// the frame RMS down at once and up at `noise_rise_db_s`; the speech level is an average of the
/// RMS of frames `speech_margin_db` over the floor (time constant `speech_tau_s`).
#[derive(Debug, Clone)]
pub struct Levels {
    pub release_db_s: f32,
    pub noise_rise_db_s: f32,
    pub speech_margin_db: f32,
    pub speech_tau_s: f32,
    /// The speech level assumed before any speech is heard.
    pub speech_prior_dbfs: f32,
    peak: f32,
    noise: Option<f32>,
    speech: Option<f32>,
}

impl Default for Levels {
    fn default() -> Self {
        Self {
            release_db_s: 20.0,
            noise_rise_db_s: 1.0,
            speech_margin_db: 6.0,
            speech_tau_s: 0.3,
            speech_prior_dbfs: -30.0,
            peak: FLOOR_DBFS,
            noise: None,
            speech: None,
        }
    }
}

impl Levels {
    /// Forgets what was heard (the settings stay).
    pub fn reset(&mut self) {
        self.peak = FLOOR_DBFS;
        self.noise = None;
        self.speech = None;
    }

    /// Updates with one input frame (before gain) and returns the readings.
    pub fn observe(&mut self, frame: &[f32]) -> LevelReadings {
        let dt = frame.len() as f32 / SAMPLE_RATE as f32;
        let p = input_dbfs(peak(frame));
        self.peak = p.max(self.peak - self.release_db_s * dt);
        let r = input_dbfs(rms(frame));
        let noise = match self.noise {
            None => r,
            Some(n) if r < n => r,
            Some(n) => (n + self.noise_rise_db_s * dt).min(r),
        };
        self.noise = Some(noise);
        if r > noise + self.speech_margin_db {
            let a = (dt / self.speech_tau_s).min(1.0);
            self.speech = Some(match self.speech {
                None => r,
                Some(s) => s + a * (r - s),
            });
        }
        LevelReadings { peak: self.peak, noise, speech: self.speech.unwrap_or(self.speech_prior_dbfs), rms: r }
    }
}

/// The suppressor's five levels: noise over-estimation and the gain floor (dB).
const NS_LEVELS: [(f32, f32); 5] = [(0.0, 0.0), (1.0, -6.0), (1.5, -12.0), (2.0, -18.0), (3.0, -24.0)];

/// Wiener noise suppression, decision-directed a-priori SNR, on 20 ms sqrt-Hann windows with a
/// 10 ms hop (one frame of latency). Level 0 passes the signal through the same analysis and
/// synthesis, so every level has the same delay. The same per-bin gains can be applied to
/// "shadow" signals (the clean speech and the noise of a mixture) to measure the SNR it achieves.
pub struct NoiseSuppressor {
    level: usize,
    fwd: Arc<dyn RealToComplex<f32>>,
    inv: Arc<dyn ComplexToReal<f32>>,
    window: Vec<f32>,
    noise: Vec<f32>,
    smoothed: Vec<f32>,
    prev_clean: Vec<f32>,
    gains: Vec<f32>,
    frames: u32,
    chans: Vec<Channel>,
    scratch: Vec<f32>,
    spec: Vec<Complex32>,
    fft_scratch: Vec<Complex32>,
}

/// Per-signal overlap-add state (the mixture first, then shadows).
struct Channel {
    history: Vec<f32>,
    overlap: Vec<f32>,
}

impl Channel {
    fn new() -> Self {
        Self { history: vec![0.0; FRAME], overlap: vec![0.0; FRAME] }
    }
}

impl NoiseSuppressor {
    /// A suppressor at `level`; shadow tracks are added as [`NoiseSuppressor::process`] meets them.
    pub fn new(level: usize) -> Self {
        let n = 2 * FRAME;
        let mut planner = RealFftPlanner::<f32>::new();
        let fwd = planner.plan_fft_forward(n);
        let inv = planner.plan_fft_inverse(n);
        let window = (0..n).map(|i| (std::f32::consts::PI * (i as f32 + 0.5) / n as f32).sin()).collect();
        let bins = n / 2 + 1;
        let fft_scratch = vec![Complex32::default(); fwd.get_scratch_len().max(inv.get_scratch_len())];
        Self {
            level: level.min(NS_LEVELS.len() - 1),
            fwd,
            inv,
            window,
            noise: vec![0.0; bins],
            smoothed: vec![0.0; bins],
            prev_clean: vec![0.0; bins],
            gains: vec![1.0; bins],
            frames: 0,
            chans: vec![Channel::new()],
            scratch: vec![0.0; n],
            spec: vec![Complex32::default(); bins],
            fft_scratch,
        }
    }

    pub fn level(&self) -> usize {
        self.level
    }
    pub fn set_level(&mut self, level: usize) {
        self.level = level.min(NS_LEVELS.len() - 1);
    }

    pub fn reset(&mut self) {
        *self = Self::new(self.level);
    }

    fn analyse(&mut self, ch: usize, frame: &[f32]) {
        let c = &mut self.chans[ch];
        let (head, tail) = self.scratch.split_at_mut(FRAME);
        let (w_head, w_tail) = self.window.split_at(FRAME);
        for ((s, x), w) in head.iter_mut().zip(&c.history).zip(w_head) {
            *s = x * w;
        }
        for ((s, x), w) in tail.iter_mut().zip(frame).zip(w_tail) {
            *s = x * w;
        }
        c.history.copy_from_slice(frame);
        // Lengths are fixed at construction: the transform cannot fail.
        let _ = self.fwd.process_with_scratch(&mut self.scratch, &mut self.spec, &mut self.fft_scratch);
    }

    fn synthesise(&mut self, ch: usize, out: &mut [f32]) {
        for (s, g) in self.spec.iter_mut().zip(&self.gains) {
            *s *= *g;
        }
        // realfft's inverse needs purely real DC and Nyquist bins.
        self.spec[0].im = 0.0;
        if let Some(last) = self.spec.last_mut() {
            last.im = 0.0;
        }
        let _ = self.inv.process_with_scratch(&mut self.spec, &mut self.scratch, &mut self.fft_scratch);
        // The inverse transform is unnormalised. (Dividing, rather than multiplying by 1/n, keeps the
        // output bit-identical to recordings made before these loops were vectorised.)
        let n = self.scratch.len() as f32;
        let c = &mut self.chans[ch];
        let (head, tail) = self.scratch.split_at(FRAME);
        let (w_head, w_tail) = self.window.split_at(FRAME);
        for ((((o, ov), x), w), (y, v)) in
            out.iter_mut().zip(c.overlap.iter_mut()).zip(head).zip(w_head).zip(tail.iter().zip(w_tail))
        {
            *o = *ov + x * w / n;
            *ov = y * v / n;
        }
    }

    fn update_gains(&mut self) {
        let first = self.frames < 10;
        self.frames = self.frames.saturating_add(1);
        let (over, floor_db) = NS_LEVELS[self.level];
        let floor = db_to_gain(floor_db);
        let bins = self.spec.len();
        let (smoothed, noise) = (&mut self.smoothed[..bins], &mut self.noise[..bins]);
        let (gains, prev_clean) = (&mut self.gains[..bins], &mut self.prev_clean[..bins]);
        for (b, x) in self.spec.iter().enumerate() {
            let p = x.norm_sqr();
            let s = if first { p } else { 0.8 * smoothed[b] + 0.2 * p };
            smoothed[b] = s;
            // Minimum tracking: down at once, up by ~0.9 dB/s.
            noise[b] = if first || s < noise[b] { s.max(1e-12) } else { noise[b] * 1.002 };
        }
        if self.level == 0 {
            gains.fill(1.0);
            return;
        }
        // A second pass, recomputing each bin's power: faster than one loop with the level test
        // inside (1.14 against 1.27 µs a frame, `frame_gain_suppressor_level3`).
        for (b, x) in self.spec.iter().enumerate() {
            let p = x.norm_sqr();
            let nn = noise[b] * over;
            let gamma = p / nn;
            let xi = 0.98 * prev_clean[b] / nn + 0.02 * (gamma - 1.0).max(0.0);
            let g = (xi / (1.0 + xi)).max(floor);
            gains[b] = g;
            prev_clean[b] = g * g * p;
        }
    }

    /// Processes one frame of the mixture in place (`frame.len() == FRAME`), and the shadows with
    /// the same gains.
    pub fn process(&mut self, frame: &mut [f32], shadows: &mut [&mut [f32]]) {
        self.analyse(0, frame);
        self.update_gains();
        self.synthesise(0, frame);
        while self.chans.len() < shadows.len() + 1 {
            self.chans.push(Channel::new());
        }
        for (i, s) in shadows.iter_mut().enumerate() {
            self.analyse(i + 1, s);
            self.synthesise(i + 1, s);
        }
    }
}

/// The passive baseline: an adaptive digital gain toward a target speech level, rate-limited like
/// WebRTC's AGC2 adaptive digital controller, with an instant limiter on the frame peak.
#[derive(Debug, Clone)]
pub struct Agc {
    pub target_dbfs: f32,
    pub min_gain_db: f32,
    pub max_gain_db: f32,
    pub rate_db_s: f32,
    pub headroom_dbfs: f32,
    gain_db: f32,
}

impl Default for Agc {
    fn default() -> Self {
        Self {
            target_dbfs: -18.0,
            min_gain_db: -12.0,
            max_gain_db: 30.0,
            rate_db_s: 3.0,
            headroom_dbfs: -1.0,
            gain_db: 0.0,
        }
    }
}

impl Agc {
    pub fn reset(&mut self) {
        self.gain_db = 0.0;
    }
    /// The gain (dB) for the frame these readings describe.
    pub fn gain_db(&mut self, r: &LevelReadings, frame_s: f32) -> f32 {
        let want = (self.target_dbfs - r.speech).clamp(self.min_gain_db, self.max_gain_db);
        let step = self.rate_db_s * frame_s;
        self.gain_db += (want - self.gain_db).clamp(-step, step);
        self.gain_db.min(self.headroom_dbfs - r.peak)
    }
}

/// Applies a gain in dB.
pub fn apply_gain(frame: &mut [f32], db: f32) {
    let g = db_to_gain(db);
    for v in frame {
        *v *= g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tone(amp: f32, f: f32, n: usize, phase0: usize) -> Vec<f32> {
        (0..n)
            .map(|i| amp * (2.0 * std::f32::consts::PI * f * (i + phase0) as f32 / SAMPLE_RATE as f32).sin())
            .collect()
    }

    fn lcg_noise(amp: f32, n: usize, seed: &mut u64) -> Vec<f32> {
        (0..n)
            .map(|_| {
                *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                amp * (((*seed >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0)
            })
            .collect()
    }

    #[test]
    fn level_zero_reconstructs_the_input_one_frame_late() {
        let mut ns = NoiseSuppressor::new(0);
        let x = tone(0.3, 440.0, FRAME * 20, 0);
        let mut y = Vec::new();
        for f in x.chunks(FRAME) {
            let mut f = f.to_vec();
            ns.process(&mut f, &mut []);
            y.extend(f);
        }
        for i in 2 * FRAME..x.len() {
            assert!((y[i] - x[i - FRAME]).abs() < 1e-4, "sample {i}: {} vs {}", y[i], x[i - FRAME]);
        }
    }

    #[test]
    fn suppression_raises_the_snr_of_tone_bursts_in_white_noise() {
        let mut seed = 7;
        let n = FRAME * 300;
        // 200 ms bursts every 500 ms: non-stationary, like syllables.
        let speech: Vec<f32> = tone(0.1, 700.0, n, 0)
            .into_iter()
            .enumerate()
            .map(|(i, v)| if i % 8000 < 3200 { v } else { 0.0 })
            .collect();
        let noise = lcg_noise(0.05, n, &mut seed);
        let mut ns = NoiseSuppressor::new(3);
        let (mut s_out, mut n_out) = (Vec::new(), Vec::new());
        for k in 0..n / FRAME {
            let r = k * FRAME..(k + 1) * FRAME;
            let mut s = speech[r.clone()].to_vec();
            let mut nz = noise[r.clone()].to_vec();
            let mut mix: Vec<f32> = s.iter().zip(&nz).map(|(a, b)| a + b).collect();
            ns.process(&mut mix, &mut [&mut s, &mut nz]);
            if k > 100 {
                s_out.extend(s);
                n_out.extend(nz);
            }
        }
        let snr_in = 20.0 * (rms(&speech) / rms(&noise)).log10();
        let snr_out = 20.0 * (rms(&s_out) / rms(&n_out)).log10();
        assert!(snr_out > snr_in + 10.0, "in {snr_in:.1} dB, out {snr_out:.1} dB");
    }

    #[test]
    fn noise_floor_tracks_down_fast_and_up_slowly() {
        let mut lv = Levels::default();
        let mut seed = 1;
        for _ in 0..50 {
            lv.observe(&lcg_noise(0.01, FRAME, &mut seed));
        }
        let quiet = lv.observe(&lcg_noise(0.01, FRAME, &mut seed)).noise;
        let mut r = lv.observe(&lcg_noise(0.1, FRAME, &mut seed));
        assert!(r.noise < quiet + 0.5, "the floor must not jump with a loud frame");
        for _ in 0..100 {
            r = lv.observe(&lcg_noise(0.1, FRAME, &mut seed));
        }
        assert!(r.noise > quiet + 0.5 && r.noise < quiet + 1.5, "1 dB/s: {} → {}", quiet, r.noise);
        assert!(r.speech > r.noise, "20 dB louder frames count as speech");
    }

    #[test]
    fn agc_moves_at_its_rate_and_limits_peaks() {
        let mut agc = Agc::default();
        let r = LevelReadings { peak: -40.0, noise: -70.0, speech: -38.0, rms: -40.0 };
        let g1 = agc.gain_db(&r, 0.01);
        assert!((g1 - 0.03).abs() < 1e-4, "{g1}");
        for _ in 0..1000 {
            agc.gain_db(&r, 0.01);
        }
        assert!((agc.gain_db(&r, 0.01) - 20.0).abs() < 1e-3);
        let bang = LevelReadings { peak: -6.0, ..r };
        assert!(agc.gain_db(&bang, 0.01) <= 5.0);
    }
}
