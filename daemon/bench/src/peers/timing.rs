//! Sampling a stage's cost: a sample times enough calls to last about 2 ms, and a figure is the
//! median over samples (the Python worker does the same, with `time.perf_counter_ns`).

use std::time::Instant;

/// The duration a sample aims at.
pub const SAMPLE_NS: f64 = 2e6;

/// Calls per sample so that a sample lasts about [`SAMPLE_NS`] (one call if a call is longer).
pub fn calibrate<F: FnMut()>(f: &mut F) -> u64 {
    // Warm-up: lazy initialisation, caches, the branch predictor.
    for _ in 0..3 {
        f();
    }
    let mut n: u64 = 1;
    loop {
        let t = Instant::now();
        for _ in 0..n {
            f();
        }
        let dt = t.elapsed().as_nanos() as f64;
        if dt >= SAMPLE_NS || n >= 1 << 24 {
            return ((n as f64 * SAMPLE_NS / dt.max(1.0)) as u64).max(1);
        }
        n *= if dt < SAMPLE_NS / 8.0 { 4 } else { 2 };
    }
}

/// `samples` samples of `iters` calls each, in ns per call.
pub fn sample<F: FnMut()>(f: &mut F, iters: u64, samples: usize) -> Vec<f64> {
    (0..samples)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..iters {
                f();
            }
            t.elapsed().as_nanos() as f64 / iters as f64
        })
        .collect()
}

/// Median and the 10th/90th percentiles of a set of samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Spread {
    pub median: f64,
    pub p10: f64,
    pub p90: f64,
    pub n: usize,
}

impl Spread {
    pub fn of(v: &[f64]) -> Spread {
        let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if s.is_empty() {
            return Spread { median: f64::NAN, p10: f64::NAN, p90: f64::NAN, n: 0 };
        }
        s.sort_by(f64::total_cmp);
        let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
        Spread { median: q(0.5), p10: q(0.1), p90: q(0.9), n: s.len() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_of_samples_is_their_order_statistics() {
        let s = Spread::of(&[5.0, 1.0, f64::NAN, 3.0, 2.0, 4.0]);
        assert_eq!((s.median, s.p10, s.p90, s.n), (3.0, 1.0, 5.0, 5));
        assert!(Spread::of(&[]).median.is_nan());
    }

    #[test]
    fn a_sample_lasts_about_the_target() {
        let mut x = 0u64;
        let mut f = || x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        let n = calibrate(&mut f);
        assert!(n > 1000, "a multiply-add is far below 2 ms: {n} calls per sample");
        let s = sample(&mut f, n, 3);
        assert_eq!(s.len(), 3);
        assert!(s.iter().all(|v| *v > 0.0));
    }
}
