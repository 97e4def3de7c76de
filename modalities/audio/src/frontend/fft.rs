//! The 16-bit fixed-point real FFT the TFLM front end runs (KISS FFT 1.3.0 built with
//! `FIXED_POINT=16`), reimplemented so its rounding matches bit for bit: Q15 twiddles rounded with
//! `floor(0.5 + 32767·cos φ)`, every butterfly input pre-divided by its radix, products rounded
//! with `(x + 2^14) >> 15`, sums wrapped to 16 bits.

/// A complex 16-bit value.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cpx {
    pub r: i16,
    pub i: i16,
}

#[inline]
fn sround(x: i32) -> i16 {
    (x.wrapping_add(1 << 14) >> 15) as i16
}
#[inline]
fn smul(a: i16, b: i16) -> i32 {
    i32::from(a) * i32::from(b)
}
#[inline]
fn cmul(a: Cpx, b: Cpx) -> Cpx {
    Cpx {
        r: sround(smul(a.r, b.r).wrapping_sub(smul(a.i, b.i))),
        i: sround(smul(a.r, b.i).wrapping_add(smul(a.i, b.r))),
    }
}
#[inline]
fn fixdiv(c: Cpx, div: i16) -> Cpx {
    let k = i16::MAX / div;
    Cpx { r: sround(smul(c.r, k)), i: sround(smul(c.i, k)) }
}
#[inline]
fn add(a: Cpx, b: Cpx) -> Cpx {
    Cpx { r: a.r.wrapping_add(b.r), i: a.i.wrapping_add(b.i) }
}
#[inline]
fn sub(a: Cpx, b: Cpx) -> Cpx {
    Cpx { r: a.r.wrapping_sub(b.r), i: a.i.wrapping_sub(b.i) }
}

fn cexp(phase: f64) -> Cpx {
    let q = |v: f64| (0.5 + f64::from(i16::MAX) * v).floor() as i16;
    Cpx { r: q(phase.cos()), i: q(phase.sin()) }
}

/// A forward real FFT of a power-of-two length `n` (≥ 4), giving `n/2 + 1` bins.
#[derive(Debug, Clone)]
pub struct RealFft {
    n: usize,
    /// (radix, remaining length) per stage, KISS FFT's factorisation of `n/2`: 4s first, then 2.
    factors: Vec<(usize, usize)>,
    twiddles: Vec<Cpx>,
    super_twiddles: Vec<Cpx>,
    packed: Vec<Cpx>,
    spectrum: Vec<Cpx>,
}

impl RealFft {
    /// `None` unless `n` is a power of two ≥ 4.
    pub fn new(n: usize) -> Option<Self> {
        if n < 4 || !n.is_power_of_two() {
            return None;
        }
        let nc = n / 2;
        let mut factors = Vec::new();
        let mut m = nc;
        while m > 1 {
            let p = if m.is_multiple_of(4) { 4 } else { 2 };
            m /= p;
            factors.push((p, m));
        }
        let pi = std::f64::consts::PI;
        let twiddles = (0..nc).map(|i| cexp(-2.0 * pi * i as f64 / nc as f64)).collect();
        let super_twiddles = (0..nc / 2).map(|i| cexp(-pi * ((i + 1) as f64 / nc as f64 + 0.5))).collect();
        Some(Self {
            n,
            factors,
            twiddles,
            super_twiddles,
            packed: vec![Cpx::default(); nc],
            spectrum: vec![Cpx::default(); nc + 1],
        })
    }

    /// The spectrum of `input` (`n` samples): bins 0 … n/2.
    pub fn process(&mut self, input: &[i16]) -> &[Cpx] {
        let nc = self.n / 2;
        let mut packed = std::mem::take(&mut self.packed);
        self.work(&mut packed, 0, input, 0, 1, 0);
        let out = &mut self.spectrum;
        let tdc = fixdiv(packed[0], 2);
        out[0] = Cpx { r: tdc.r.wrapping_add(tdc.i), i: 0 };
        out[nc] = Cpx { r: tdc.r.wrapping_sub(tdc.i), i: 0 };
        for k in 1..=nc / 2 {
            let fpk = fixdiv(packed[k], 2);
            let c = packed[nc - k];
            let fpnk = fixdiv(Cpx { r: c.r, i: c.i.wrapping_neg() }, 2);
            let f1k = add(fpk, fpnk);
            let f2k = sub(fpk, fpnk);
            let tw = cmul(f2k, self.super_twiddles[k - 1]);
            let half = |x: i32| (x >> 1) as i16;
            out[k] = Cpx { r: half(i32::from(f1k.r) + i32::from(tw.r)), i: half(i32::from(f1k.i) + i32::from(tw.i)) };
            out[nc - k] =
                Cpx { r: half(i32::from(f1k.r) - i32::from(tw.r)), i: half(i32::from(tw.i) - i32::from(f1k.i)) };
        }
        self.packed = packed;
        &self.spectrum
    }

    /// KISS FFT's recursive decimation in time over the real input read as complex pairs.
    fn work(&self, out: &mut [Cpx], o: usize, input: &[i16], f: usize, fstride: usize, stage: usize) {
        let (p, m) = self.factors[stage];
        let pair = |j: usize| Cpx { r: input[2 * j], i: input[2 * j + 1] };
        if m == 1 {
            for q in 0..p {
                out[o + q] = pair(f + q * fstride);
            }
        } else {
            for q in 0..p {
                self.work(out, o + q * m, input, f + q * fstride, fstride * p, stage + 1);
            }
        }
        match p {
            4 => self.bfly4(&mut out[o..o + 4 * m], fstride, m),
            _ => self.bfly2(&mut out[o..o + 2 * m], fstride, m),
        }
    }

    fn bfly2(&self, f: &mut [Cpx], fstride: usize, m: usize) {
        for k in 0..m {
            let a = fixdiv(f[k], 2);
            let b = fixdiv(f[k + m], 2);
            let t = cmul(b, self.twiddles[k * fstride]);
            f[k + m] = sub(a, t);
            f[k] = add(a, t);
        }
    }

    fn bfly4(&self, f: &mut [Cpx], fstride: usize, m: usize) {
        let tw = &self.twiddles;
        for k in 0..m {
            let f0 = fixdiv(f[k], 4);
            let f1 = fixdiv(f[k + m], 4);
            let f2 = fixdiv(f[k + 2 * m], 4);
            let f3 = fixdiv(f[k + 3 * m], 4);
            let s0 = cmul(f1, tw[k * fstride]);
            let s1 = cmul(f2, tw[2 * k * fstride]);
            let s2 = cmul(f3, tw[3 * k * fstride]);
            let s5 = sub(f0, s1);
            let f0 = add(f0, s1);
            let s3 = add(s0, s2);
            let s4 = sub(s0, s2);
            f[k + 2 * m] = sub(f0, s3);
            f[k] = add(f0, s3);
            f[k + m] = Cpx { r: s5.r.wrapping_add(s4.i), i: s5.i.wrapping_sub(s4.r) };
            f[k + 3 * m] = Cpx { r: s5.r.wrapping_sub(s4.i), i: s5.i.wrapping_add(s4.r) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dft(x: &[i16]) -> Vec<(f64, f64)> {
        let n = x.len();
        (0..=n / 2)
            .map(|k| {
                x.iter().enumerate().fold((0.0, 0.0), |(re, im), (t, &v)| {
                    let a = -2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64;
                    (re + f64::from(v) * a.cos(), im + f64::from(v) * a.sin())
                })
            })
            .collect()
    }

    #[test]
    fn matches_a_float_dft_scaled_by_one_over_n() {
        for n in [8usize, 32, 512] {
            let x: Vec<i16> = (0..n).map(|t| ((t * 7919 % 2001) as i32 - 1000) as i16 * 20).collect();
            let mut f = RealFft::new(n).expect("power of two");
            let got = f.process(&x).to_vec();
            for (k, (re, im)) in dft(&x).into_iter().enumerate() {
                let (er, ei) = (re / n as f64, im / n as f64);
                // Fixed-point rounding: a few LSBs per stage.
                assert!(
                    (f64::from(got[k].r) - er).abs() < 4.0 && (f64::from(got[k].i) - ei).abs() < 4.0,
                    "n={n} bin {k}: {:?} vs ({er:.1}, {ei:.1})",
                    got[k]
                );
            }
        }
    }

    #[test]
    fn refuses_lengths_that_are_not_powers_of_two() {
        assert!(RealFft::new(480).is_none());
        assert!(RealFft::new(2).is_none());
    }
}
