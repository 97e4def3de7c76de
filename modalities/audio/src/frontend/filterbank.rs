//! Mel filterbank: triangular channels on the power spectrum with Q12 weights (each bin's weight
//! goes to one channel, its complement to the previous one), accumulated in 64 bits, then an
//! integer square root. The float arithmetic that builds the weights is done in the same
//! precisions (f32 here, f64 there) as the reference, so the quantised weights agree exactly.

pub const FILTERBANK_BITS: u32 = 12;

fn freq_to_mel(freq: f32) -> f32 {
    (1127.0 * (f64::from(freq) / 700.0).ln_1p()) as f32
}

#[derive(Debug, Clone)]
pub struct Filterbank {
    pub num_channels: usize,
    pub start_index: usize,
    pub end_index: usize,
    /// Per channel (num_channels + 1, the first is discarded): first bin and its weights.
    starts: Vec<usize>,
    weights: Vec<Vec<u16>>,
    unweights: Vec<Vec<u16>>,
    work: Vec<u64>,
}

impl Filterbank {
    /// `spectrum_size` = fft_size / 2 + 1. `None` if the band does not fit the spectrum.
    pub fn new(num_channels: usize, lower: f32, upper: f32, sample_rate: u32, spectrum_size: usize) -> Option<Self> {
        if num_channels == 0 || !(lower >= 0.0 && upper > lower) {
            return None;
        }
        let n1 = num_channels + 1;
        let mel_low = freq_to_mel(lower);
        let mel_hi = freq_to_mel(upper);
        let mel_spacing = (mel_hi - mel_low) / n1 as f32;
        let centres: Vec<f32> = (0..n1).map(|i| mel_low + mel_spacing * (i + 1) as f32).collect();
        let hz_per_sbin = (0.5 * f64::from(sample_rate) / f64::from(spectrum_size as f32 - 1.0)) as f32;
        let start_index = (1.5 + f64::from(lower / hz_per_sbin)) as usize;
        let mut starts = Vec::with_capacity(n1);
        let mut weights = Vec::with_capacity(n1);
        let mut unweights = Vec::with_capacity(n1);
        let mut end_index = 0;
        let mut freq = start_index;
        for chan in 0..n1 {
            let first = freq;
            while freq_to_mel(freq as f32 * hz_per_sbin) <= centres[chan] {
                freq += 1;
                if freq > spectrum_size + 1 {
                    return None;
                }
            }
            let denom = if chan == 0 { mel_low } else { centres[chan - 1] };
            let (mut w, mut u) = (Vec::new(), Vec::new());
            for f in first..freq {
                let weight = (centres[chan] - freq_to_mel(f as f32 * hz_per_sbin)) / (centres[chan] - denom);
                w.push((f64::from(weight * (1 << FILTERBANK_BITS) as f32) + 0.5).floor() as u16);
                u.push(((1.0 - f64::from(weight)) * f64::from(1u32 << FILTERBANK_BITS) + 0.5).floor() as u16);
            }
            end_index = end_index.max(freq);
            starts.push(first);
            weights.push(w);
            unweights.push(u);
        }
        if end_index >= spectrum_size {
            return None;
        }
        Some(Self { num_channels, start_index, end_index, starts, weights, unweights, work: vec![0; n1] })
    }

    /// Accumulates `energy` (indexed by bin) into the channels and returns each channel's
    /// `sqrt >> scale_down_shift`.
    pub fn apply(&mut self, energy: &[u32], scale_down_shift: u32, out: &mut [u32]) {
        let mut carry = 0u64;
        for chan in 0..=self.num_channels {
            let s = self.starts[chan];
            let (mut acc, mut next) = (carry, 0u64);
            for (j, (w, u)) in self.weights[chan].iter().zip(&self.unweights[chan]).enumerate() {
                // The reference stores energies as int32 and widens them with sign extension.
                let e = i64::from(energy[s + j] as i32) as u64;
                acc = acc.wrapping_add(u64::from(*w).wrapping_mul(e));
                next = next.wrapping_add(u64::from(*u).wrapping_mul(e));
            }
            self.work[chan] = acc;
            carry = next;
        }
        for (o, w) in out.iter_mut().zip(&self.work[1..]) {
            *o = sqrt64(*w) >> scale_down_shift;
        }
    }
}

/// Digit-by-digit square root over `bits`-bit words, rounded up when the remainder exceeds the
/// root (unless the root is at `cap`).
fn isqrt(mut num: u64, bits: u32, cap: u64) -> u64 {
    if num == 0 {
        return 0;
    }
    let top = bits - 1;
    let max_bit = (bits - (64 - num.leading_zeros())) | 1;
    let mut bit = 1u64 << (top - max_bit);
    let mut res = 0u64;
    for _ in 0..(top - max_bit) / 2 + 1 {
        if num >= res + bit {
            num -= res + bit;
            res = (res >> 1) + bit;
        } else {
            res >>= 1;
        }
        bit >>= 2;
    }
    if num > res && res != cap {
        res += 1;
    }
    res
}

/// The reference's integer square root, with its 32-bit shortcut (and the off-by-one that comes
/// with it near 2^32) kept.
fn sqrt64(num: u64) -> u32 {
    if num >> 32 == 0 { isqrt(num, 32, 0xFFFF) as u16 as u32 } else { isqrt(num, 64, 0xFFFF_FFFF) as u32 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_square_roots_round_to_nearest() {
        for n in [0u64, 1, 2, 3, 4, 15, 16, 17, 1 << 20, 123_456_789, (1 << 40) + 12345, u64::from(u32::MAX) * 1000] {
            let exact = (n as f64).sqrt();
            assert!((f64::from(sqrt64(n)) - exact).abs() <= 1.0, "sqrt({n}) = {} vs {exact}", sqrt64(n));
        }
    }

    #[test]
    fn micro_speech_band_starts_after_dc() {
        let fb = Filterbank::new(40, 125.0, 7500.0, 16000, 257).expect("fits");
        assert_eq!(fb.start_index, 5);
        assert!(fb.end_index <= 241 && fb.end_index > 200, "end {}", fb.end_index);
    }
}
