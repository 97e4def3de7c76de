//! The TensorFlow Lite Micro audio front end, in Rust and bit-exact with the reference C library
//! (`tensorflow/lite/experimental/microfrontend`): per window (e.g. 30 ms every 20 ms) a Hann
//! window in Q12 → a 16-bit fixed-point real FFT, scaled up to use the full range → power
//! spectrum → mel filterbank and integer square root → per-channel noise reduction → optional PCAN
//! gain control → fixed-point log. Each frame gives one 16-bit value per channel; [`to_int8`] maps
//! it to the keyword models' int8 input. Configured from a model summary's `fe.*` lines.

pub mod fft;
pub mod filterbank;
pub mod stages;

use filterbank::{FILTERBANK_BITS, Filterbank};
use stages::{NoiseReduction, Pcan, msb32};

const WINDOW_BITS: u32 = 12;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrontendError {
    #[error("front-end setting `{key}`: {reason}")]
    Setting { key: String, reason: String },
}

fn bad(key: &str, reason: impl Into<String>) -> FrontendError {
    FrontendError::Setting { key: key.into(), reason: reason.into() }
}

/// The front end's settings, with the names of a model summary's `fe.*` lines.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontendConfig {
    pub sample_rate_hz: u32,
    pub sample_length_ms: u32,
    pub window_size_ms: u32,
    pub window_step_ms: u32,
    pub filterbank_n_channels: usize,
    pub filterbank_lower_band_limit: f32,
    pub filterbank_upper_band_limit: f32,
    pub noise_reduction_enable: bool,
    pub noise_reduction_smoothing_bits: u32,
    pub noise_reduction_even_smoothing: f32,
    pub noise_reduction_odd_smoothing: f32,
    pub noise_reduction_min_signal_remaining: f32,
    pub pcan_enable: bool,
    pub pcan_strength: f32,
    pub pcan_offset: f32,
    pub pcan_gain_bits: u32,
    pub log_scale_enable: bool,
    pub log_scale_shift: u32,
}

impl FrontendConfig {
    /// The micro_speech example's settings (the golden clips' front end).
    pub fn micro_speech() -> Self {
        Self {
            sample_rate_hz: 16000,
            sample_length_ms: 1000,
            window_size_ms: 30,
            window_step_ms: 20,
            filterbank_n_channels: 40,
            filterbank_lower_band_limit: 125.0,
            filterbank_upper_band_limit: 7500.0,
            noise_reduction_enable: true,
            noise_reduction_smoothing_bits: 10,
            noise_reduction_even_smoothing: 0.025,
            noise_reduction_odd_smoothing: 0.06,
            noise_reduction_min_signal_remaining: 0.05,
            pcan_enable: true,
            pcan_strength: 0.95,
            pcan_offset: 80.0,
            pcan_gain_bits: 21,
            log_scale_enable: true,
            log_scale_shift: 6,
        }
    }

    /// Reads `fe.<name>: <value>` lines (other lines are ignored). Every setting must be present;
    /// a line that does not parse is named in the error.
    pub fn from_summary(text: &str) -> Result<Self, FrontendError> {
        let map: std::collections::HashMap<&str, &str> = text
            .lines()
            .filter_map(|l| l.trim().strip_prefix("fe.")?.split_once(':'))
            .map(|(k, v)| (k.trim(), v.trim()))
            .collect();
        let get = |k: &str| map.get(k).copied().ok_or_else(|| bad(&format!("fe.{k}"), "missing"));
        let int = |k: &str| -> Result<u32, FrontendError> {
            let v = get(k)?;
            v.parse::<u32>()
                .or_else(|_| {
                    v.parse::<f64>().ok().filter(|f| f.fract() == 0.0 && *f >= 0.0).map(|f| f as u32).ok_or(())
                })
                .map_err(|_| bad(&format!("fe.{k}"), format!("`{v}` is not a non-negative integer")))
        };
        let float = |k: &str| -> Result<f32, FrontendError> {
            let v = get(k)?;
            v.parse::<f32>()
                .ok()
                .filter(|f| f.is_finite())
                .ok_or_else(|| bad(&format!("fe.{k}"), format!("`{v}` is not a number")))
        };
        let flag = |k: &str| -> Result<bool, FrontendError> {
            match get(k)? {
                "True" | "true" | "1" => Ok(true),
                "False" | "false" | "0" => Ok(false),
                v => Err(bad(&format!("fe.{k}"), format!("`{v}` is not a boolean"))),
            }
        };
        let c = Self {
            sample_rate_hz: int("sample_rate_hz")?,
            sample_length_ms: int("sample_length_ms")?,
            window_size_ms: int("window_size_ms")?,
            window_step_ms: int("window_step_ms")?,
            filterbank_n_channels: int("filterbank_n_channels")? as usize,
            filterbank_lower_band_limit: float("filterbank_lower_band_limit")?,
            filterbank_upper_band_limit: float("filterbank_upper_band_limit")?,
            noise_reduction_enable: flag("noise_reduction_enable")?,
            noise_reduction_smoothing_bits: int("noise_reduction_smoothing_bits")?,
            noise_reduction_even_smoothing: float("noise_reduction_even_smoothing")?,
            noise_reduction_odd_smoothing: float("noise_reduction_odd_smoothing")?,
            noise_reduction_min_signal_remaining: float("noise_reduction_min_signal_remaining")?,
            pcan_enable: flag("pcan_enable")?,
            pcan_strength: float("pcan_strength")?,
            pcan_offset: float("pcan_offset")?,
            pcan_gain_bits: int("pcan_gain_bits")?,
            log_scale_enable: flag("log_scale_enable")?,
            log_scale_shift: int("log_scale_shift")?,
        };
        if let Some(v) = map.get("fft_length") {
            let want = c.window_samples().next_power_of_two();
            if v.parse::<usize>().ok() != Some(want) {
                return Err(bad("fe.fft_length", format!("`{v}` disagrees with the window ({want})")));
            }
        }
        Ok(c)
    }

    pub fn window_samples(&self) -> usize {
        (self.window_size_ms * self.sample_rate_hz / 1000) as usize
    }
    pub fn step_samples(&self) -> usize {
        (self.window_step_ms * self.sample_rate_hz / 1000) as usize
    }
    /// Feature frames in one model input (`sample_length_ms` of audio).
    pub fn frames(&self) -> usize {
        let n = (self.sample_length_ms * self.sample_rate_hz / 1000) as usize;
        (n.saturating_sub(self.window_samples())) / self.step_samples().max(1) + 1
    }
}

/// The streaming front end.
#[derive(Debug, Clone)]
pub struct Frontend {
    cfg: FrontendConfig,
    coefficients: Vec<i16>,
    input: Vec<i16>,
    input_used: usize,
    step: usize,
    fft_in: Vec<i16>,
    fft: fft::RealFft,
    energy: Vec<u32>,
    filterbank: Filterbank,
    noise: NoiseReduction,
    pcan: Option<Pcan>,
    channels: Vec<u32>,
    output: Vec<u16>,
    correction_bits: i32,
}

impl Frontend {
    pub fn new(cfg: &FrontendConfig) -> Result<Self, FrontendError> {
        let size = cfg.window_samples();
        let step = cfg.step_samples();
        if size < 4 || step == 0 || step > size {
            return Err(bad(
                "fe.window_size_ms",
                format!("window {size} samples, step {step}: need 4 ≤ window and 0 < step ≤ window"),
            ));
        }
        let fft_size = size.next_power_of_two();
        let fft = fft::RealFft::new(fft_size).ok_or_else(|| bad("fe.fft_length", "not a power of two"))?;
        let arg = (std::f64::consts::PI * 2.0 / f64::from(size as f32)) as f32;
        let coefficients = (0..size)
            .map(|i| {
                let v = (0.5 - 0.5 * (f64::from(arg) * (i as f64 + 0.5)).cos()) as f32;
                (f64::from(v * (1 << WINDOW_BITS) as f32) + 0.5).floor() as i16
            })
            .collect();
        let n = cfg.filterbank_n_channels;
        let filterbank = Filterbank::new(
            n,
            cfg.filterbank_lower_band_limit,
            cfg.filterbank_upper_band_limit,
            cfg.sample_rate_hz,
            fft_size / 2 + 1,
        )
        .ok_or_else(|| {
            bad("fe.filterbank_upper_band_limit", "the band does not fit the spectrum (0 ≤ lower < upper < Nyquist)")
        })?;
        let noise = NoiseReduction::new(
            n,
            cfg.noise_reduction_smoothing_bits,
            cfg.noise_reduction_even_smoothing,
            cfg.noise_reduction_odd_smoothing,
            cfg.noise_reduction_min_signal_remaining,
        );
        let correction_bits = msb32(fft_size as u32) as i32 - 1 - (FILTERBANK_BITS / 2) as i32;
        let pcan = if cfg.pcan_enable {
            let icb = u32::try_from(correction_bits).map_err(|_| bad("fe.fft_length", "too short for PCAN"))?;
            Some(
                Pcan::new(
                    cfg.pcan_strength,
                    cfg.pcan_offset,
                    cfg.pcan_gain_bits,
                    cfg.noise_reduction_smoothing_bits,
                    icb,
                )
                .ok_or_else(|| bad("fe.pcan_gain_bits", "too small for this FFT size and smoothing"))?,
            )
        } else {
            None
        };
        Ok(Self {
            cfg: cfg.clone(),
            coefficients,
            input: vec![0; size],
            input_used: 0,
            step,
            fft_in: vec![0; fft_size],
            fft,
            energy: vec![0; fft_size / 2 + 1],
            filterbank,
            noise,
            pcan,
            channels: vec![0; n],
            output: vec![0; n],
            correction_bits,
        })
    }

    pub fn config(&self) -> &FrontendConfig {
        &self.cfg
    }
    pub fn channels(&self) -> usize {
        self.cfg.filterbank_n_channels
    }

    /// Forgets the window's samples and the noise estimate.
    pub fn reset(&mut self) {
        self.input.fill(0);
        self.input_used = 0;
        self.noise.estimate.fill(0);
    }

    /// Feeds samples; returns how many were consumed and, when a window is complete, its features.
    pub fn process(&mut self, samples: &[i16]) -> (usize, Option<&[u16]>) {
        let size = self.input.len();
        let take = (size - self.input_used).min(samples.len());
        self.input[self.input_used..self.input_used + take].copy_from_slice(&samples[..take]);
        self.input_used += take;
        if self.input_used < size {
            return (take, None);
        }
        let mut max_abs: i16 = 0;
        for ((o, &x), &c) in self.fft_in.iter_mut().zip(&self.input).zip(&self.coefficients) {
            let v = ((i32::from(x) * i32::from(c)) >> WINDOW_BITS) as i16;
            *o = v;
            max_abs = max_abs.max(v.wrapping_abs());
        }
        self.input.copy_within(self.step.., 0);
        self.input_used -= self.step;
        let shift = 15 - msb32(max_abs as u16 as u32);
        for v in &mut self.fft_in[..size] {
            *v = ((*v as u16) << shift) as i16;
        }
        self.fft_in[size..].fill(0);
        let spectrum = self.fft.process(&self.fft_in);
        let (s, e) = (self.filterbank.start_index, self.filterbank.end_index);
        for (en, c) in self.energy[s..e].iter_mut().zip(&spectrum[s..e]) {
            let (r, i) = (i32::from(c.r), i32::from(c.i));
            *en = (r * r).wrapping_add(i * i) as u32;
        }
        self.filterbank.apply(&self.energy, shift, &mut self.channels);
        if self.cfg.noise_reduction_enable {
            self.noise.apply(&mut self.channels);
        }
        if let Some(p) = &self.pcan {
            p.apply(&mut self.channels, &self.noise.estimate);
        }
        stages::log_scale(
            &self.channels,
            self.cfg.log_scale_enable,
            self.cfg.log_scale_shift,
            self.correction_bits,
            &mut self.output,
        );
        (take, Some(&self.output))
    }

    /// Streams `samples` through and appends every completed frame's features to `out`; returns
    /// the number of frames.
    pub fn features(&mut self, mut samples: &[i16], out: &mut Vec<u16>) -> usize {
        let mut frames = 0;
        while !samples.is_empty() {
            let (n, f) = self.process(samples);
            if let Some(f) = f {
                out.extend_from_slice(f);
                frames += 1;
            }
            samples = &samples[n..];
        }
        frames
    }
}

/// The micro_speech mapping of a 16-bit feature to the models' int8 input:
/// `round(v · 256 / 666) − 128`, saturated (666 = 25.6 · 26, the training pipeline's scale).
#[inline]
pub fn to_int8(v: u16) -> i8 {
    const DIV: i32 = 666;
    let x = (i32::from(v) * 256 + DIV / 2) / DIV - 128;
    x.clamp(-128, 127) as i8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_lines_configure_the_front_end() {
        let text = "Name: x\nfe.sample_rate_hz: 16000\nfe.sample_length_ms: 1000\nfe.window_size_ms: \
            30\nfe.window_step_ms: 20\n\
fe.filterbank_n_channels: 40\nfe.filterbank_upper_band_limit: 7500.0\nfe.filterbank_lower_band_limit: 125.0\n\
fe.noise_reduction_enable: True\nfe.noise_reduction_smoothing_bits: 10\nfe.noise_reduction_even_smoothing: \
    0.02500000037252903\n\
fe.noise_reduction_odd_smoothing: 0.05999999865889549\nfe.noise_reduction_min_signal_remaining: 0.05000000074505806\n\
fe.pcan_enable: True\nfe.pcan_strength: 0.949999988079071\nfe.pcan_offset: 80.0\nfe.pcan_gain_bits: 21\n\
fe.log_scale_enable: True\nfe.log_scale_shift: 6\nfe.fft_length: 512\n";
        let c = FrontendConfig::from_summary(text).expect("parses");
        assert_eq!(c, FrontendConfig::micro_speech());
        assert_eq!(c.frames(), 49);
        let broken = text.replace("fe.pcan_offset: 80.0", "fe.pcan_offset: eighty");
        assert_eq!(
            FrontendConfig::from_summary(&broken).unwrap_err().to_string(),
            "front-end setting `fe.pcan_offset`: `eighty` is not a number"
        );
        let missing = text.replace("fe.log_scale_shift: 6\n", "");
        assert!(FrontendConfig::from_summary(&missing).unwrap_err().to_string().contains("fe.log_scale_shift"));
        let fft = text.replace("fe.fft_length: 512", "fe.fft_length: 256");
        assert!(FrontendConfig::from_summary(&fft).is_err());
    }

    #[test]
    fn int8_mapping_saturates() {
        assert_eq!(to_int8(0), -128);
        assert_eq!(to_int8(666), 127);
        assert_eq!(to_int8(333), 0);
        assert_eq!(to_int8(u16::MAX), 127);
    }
}
