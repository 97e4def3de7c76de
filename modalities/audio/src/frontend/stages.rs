//! The front end's per-channel stages after the filterbank: noise reduction (a per-channel noise
//! estimate subtracted with a floor), PCAN (per-channel automatic gain control from that estimate,
//! <https://research.google/pubs/pub45911.pdf>) and the fixed-point natural log.

pub const NOISE_REDUCTION_BITS: u32 = 14;
const PCAN_SNR_BITS: u32 = 12;
const PCAN_OUTPUT_BITS: u32 = 6;
const WIDE_DYNAMIC_BITS: u32 = 32;
const WIDE_DYNAMIC_LUT: usize = 4 * WIDE_DYNAMIC_BITS as usize - 3;
const LOG_SCALE_LOG2: u32 = 16;
const LOG_SEGMENTS_LOG2: u32 = 7;
const LOG_COEFF: u64 = 45426;

pub(crate) fn msb32(n: u32) -> u32 {
    32 - n.leading_zeros()
}

#[derive(Debug, Clone)]
pub struct NoiseReduction {
    smoothing_bits: u32,
    even: u32,
    odd: u32,
    min_remaining: u32,
    pub estimate: Vec<u32>,
}

impl NoiseReduction {
    /// Smoothing coefficients as fractions; they are truncated to Q14 as the reference does.
    pub fn new(channels: usize, smoothing_bits: u32, even: f32, odd: f32, min_remaining: f32) -> Self {
        let q = |v: f32| (v * (1u32 << NOISE_REDUCTION_BITS) as f32) as u16 as u32;
        Self {
            smoothing_bits,
            even: q(even),
            odd: q(odd),
            min_remaining: q(min_remaining),
            estimate: vec![0; channels],
        }
    }

    pub fn smoothing_bits(&self) -> u32 {
        self.smoothing_bits
    }

    pub fn apply(&mut self, signal: &mut [u32]) {
        for (i, (s, est)) in signal.iter_mut().zip(self.estimate.iter_mut()).enumerate() {
            let smoothing = if i & 1 == 0 { self.even } else { self.odd };
            let one_minus = (1u32 << NOISE_REDUCTION_BITS) - smoothing;
            let scaled = s.wrapping_shl(self.smoothing_bits);
            let mut e = ((u64::from(scaled) * u64::from(smoothing) + u64::from(*est) * u64::from(one_minus))
                >> NOISE_REDUCTION_BITS) as u32;
            *est = e;
            if e > scaled {
                e = scaled;
            }
            let floor = ((u64::from(*s) * u64::from(self.min_remaining)) >> NOISE_REDUCTION_BITS) as u32;
            let subtracted = (scaled - e) >> self.smoothing_bits;
            *s = subtracted.max(floor);
        }
    }
}

#[derive(Debug, Clone)]
pub struct Pcan {
    lut: Vec<i16>,
    snr_shift: u32,
}

impl Pcan {
    /// `input_correction_bits` = log2(fft_size) − 1 − FILTERBANK_BITS/2.
    pub fn new(
        strength: f32,
        offset: f32,
        gain_bits: u32,
        smoothing_bits: u32,
        input_correction_bits: u32,
    ) -> Option<Self> {
        let snr_shift = gain_bits.checked_sub(input_correction_bits + PCAN_SNR_BITS)?;
        let input_bits = smoothing_bits.checked_sub(input_correction_bits)?;
        let gain = |x: u32| -> i16 {
            let xf = x as f32 / (1u32 << input_bits) as f32;
            let g = (1u32 << gain_bits) as f32 * (xf + offset).powf(-strength);
            if g > f32::from(i16::MAX) { i16::MAX } else { (g + 0.5) as i16 }
        };
        let mut lut = vec![0i16; WIDE_DYNAMIC_LUT];
        lut[0] = gain(0);
        lut[1] = gain(1);
        for interval in 2..=WIDE_DYNAMIC_BITS {
            let x0 = 1u32 << (interval - 1);
            let x1 = x0 + (x0 >> 1);
            let x2 = if interval == WIDE_DYNAMIC_BITS { x0 + (x0 - 1) } else { 2 * x0 };
            let (y0, y1, y2) = (gain(x0), gain(x1), gain(x2));
            let diff1 = i32::from(y1) - i32::from(y0);
            let diff2 = i32::from(y2) - i32::from(y0);
            let a1 = 4 * diff1 - diff2;
            let a2 = diff2 - a1;
            let base = 4 * interval as usize - 6;
            lut[base] = y0;
            lut[base + 1] = a1 as i16;
            lut[base + 2] = a2 as i16;
        }
        Some(Self { lut, snr_shift })
    }

    fn wide_dynamic(&self, x: u32) -> i16 {
        if x <= 2 {
            return self.lut[x as usize];
        }
        let interval = msb32(x);
        let l = &self.lut[4 * interval as usize - 6..];
        let frac = (if interval < 11 { x << (11 - interval) } else { x >> (interval - 11) } & 0x3FF) as i32;
        let mut r = (i32::from(l[2]) * frac) >> 5;
        r = r.wrapping_add(i32::from(l[1]).wrapping_shl(5));
        r = r.wrapping_mul(frac);
        r = (r.wrapping_add(1 << 14)) >> 15;
        r = r.wrapping_add(i32::from(l[0]));
        r as i16
    }

    fn shrink(x: u32) -> u32 {
        if x < (2 << PCAN_SNR_BITS) {
            x.wrapping_mul(x) >> (2 + 2 * PCAN_SNR_BITS - PCAN_OUTPUT_BITS)
        } else {
            (x >> (PCAN_SNR_BITS - PCAN_OUTPUT_BITS)).wrapping_sub(1 << PCAN_OUTPUT_BITS)
        }
    }

    pub fn apply(&self, signal: &mut [u32], noise_estimate: &[u32]) {
        for (s, n) in signal.iter_mut().zip(noise_estimate) {
            let gain = self.wide_dynamic(*n) as i32 as u32;
            let snr = ((u64::from(*s) * u64::from(gain)) >> self.snr_shift) as u32;
            *s = Self::shrink(snr);
        }
    }
}

const LOG_LUT: [u16; 130] = [
    0, 224, 442, 654, 861, 1063, 1259, 1450, 1636, 1817, 1992, 2163, 2329, 2490, 2646, 2797, 2944, 3087, 3224, 3358,
    3487, 3611, 3732, 3848, 3960, 4068, 4172, 4272, 4368, 4460, 4549, 4633, 4714, 4791, 4864, 4934, 5001, 5063, 5123,
    5178, 5231, 5280, 5326, 5368, 5408, 5444, 5477, 5507, 5533, 5557, 5578, 5595, 5610, 5622, 5631, 5637, 5640, 5641,
    5638, 5633, 5626, 5615, 5602, 5586, 5568, 5547, 5524, 5498, 5470, 5439, 5406, 5370, 5332, 5291, 5249, 5203, 5156,
    5106, 5054, 5000, 4944, 4885, 4825, 4762, 4697, 4630, 4561, 4490, 4416, 4341, 4264, 4184, 4103, 4020, 3935, 3848,
    3759, 3668, 3575, 3481, 3384, 3286, 3186, 3084, 2981, 2875, 2768, 2659, 2549, 2437, 2323, 2207, 2090, 1971, 1851,
    1729, 1605, 1480, 1353, 1224, 1094, 963, 830, 695, 559, 421, 282, 142, 0, 0,
];

/// `log2` by a segment table (the correction of the mantissa's linear approximation), then scaled
/// to a natural log in Q`scale_shift`.
fn log_fixed(x: u32, scale_shift: u32) -> u32 {
    let integer = msb32(x) - 1;
    let mut frac = x.wrapping_sub(1u32 << integer) as i32;
    if integer < LOG_SCALE_LOG2 {
        frac <<= LOG_SCALE_LOG2 - integer;
    } else {
        frac >>= integer - LOG_SCALE_LOG2;
    }
    let base_seg = (frac >> (LOG_SCALE_LOG2 - LOG_SEGMENTS_LOG2)) as usize;
    let seg_unit = (1i32 << LOG_SCALE_LOG2) >> LOG_SEGMENTS_LOG2;
    let c0 = i32::from(LOG_LUT[base_seg]);
    let c1 = i32::from(LOG_LUT[base_seg + 1]);
    let rel = ((c1 - c0) * (frac - seg_unit * base_seg as i32)) >> LOG_SCALE_LOG2;
    let fraction = (frac + c0 + rel) as u32;
    let log2 = (integer << LOG_SCALE_LOG2).wrapping_add(fraction);
    let round = 1u32 << (LOG_SCALE_LOG2 - 1);
    let loge = ((LOG_COEFF * u64::from(log2) + u64::from(round)) >> LOG_SCALE_LOG2) as u32;
    (loge.wrapping_shl(scale_shift).wrapping_add(round)) >> LOG_SCALE_LOG2
}

/// The log stage: `correction_bits` = log2(fft_size) − 1 − FILTERBANK_BITS/2 undoes the
/// filterbank's scale; outputs saturate at 65535.
pub fn log_scale(signal: &[u32], enable: bool, scale_shift: u32, correction_bits: i32, out: &mut [u16]) {
    for (o, &s) in out.iter_mut().zip(signal) {
        let mut v = s;
        if enable {
            v = if correction_bits < 0 { v >> (-correction_bits) } else { v.wrapping_shl(correction_bits as u32) };
            v = if v > 1 { log_fixed(v, scale_shift) } else { 0 };
        }
        *o = v.min(0xFFFF) as u16;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_log_tracks_ln() {
        for x in [2u32, 10, 100, 1000, 65_535, 1 << 20, 3_000_000_000] {
            let got = f64::from(log_fixed(x, 6)) / 64.0;
            assert!((got - f64::from(x).ln()).abs() < 0.02, "ln({x}) ≈ {got}");
        }
    }

    #[test]
    fn noise_reduction_removes_a_steady_floor() {
        let mut nr = NoiseReduction::new(2, 10, 0.025, 0.06, 0.05);
        let mut s = [0u32; 2];
        for _ in 0..400 {
            s = [1000, 1000];
            nr.apply(&mut s);
        }
        // After the estimate converges on a constant input only the floor (5%) remains.
        assert!(s[0] <= 60 && s[1] <= 60, "{s:?}");
    }
}
