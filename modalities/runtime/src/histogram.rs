//! A fixed-bucket histogram of durations that the loop thread records into without a lock or an
//! allocation, and any thread reads (`/metrics`). Bounded memory however long nobody reads it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// The `p` quantile (0..=1) of a sample by nearest rank; NaN for an empty one.
pub fn quantile(v: &[f64], p: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(((v.len().max(1) - 1) as f64 * p).round() as usize).copied().unwrap_or(f64::NAN)
}

/// Upper bounds, seconds, ascending; a last `+Inf` bucket is implied.
pub type Bounds = &'static [f64];

/// Bucket bounds for the daemon's timings, chosen so that the frame periods are bounds: a 10 ms
/// audio frame and a 30–33 ms camera frame fall on an edge, so "within the frame" is one bucket.
pub mod buckets {
    /// One loop step (readings to telemetry), wall or thread CPU time.
    pub const STEP: super::Bounds =
        &[0.000_1, 0.000_25, 0.000_5, 0.001, 0.002, 0.005, 0.007_5, 0.01, 0.015, 0.02, 0.03, 0.033_4, 0.05, 0.1, 0.25];
    /// One L3 inference.
    pub const INFERENCE: super::Bounds =
        &[0.001, 0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.033_4, 0.05, 0.1, 0.25, 0.5, 1.0];
    /// One RPC, to its response's headers.
    pub const RPC: super::Bounds =
        &[0.000_05, 0.000_1, 0.000_25, 0.000_5, 0.001, 0.002_5, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0];
    /// A setting's round trip through a device: sent to the first frame that applied it.
    pub const ROUND_TRIP: super::Bounds = &[0.01, 0.02, 0.033_4, 0.05, 0.067, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0];
}

/// At most this many bounds.
const MAX_BOUNDS: usize = 24;

#[derive(Debug)]
pub struct Histogram {
    bounds: Bounds,
    /// Per bucket (not cumulative), the last one `+Inf`.
    counts: [AtomicU64; MAX_BOUNDS + 1],
    sum_ns: AtomicU64,
}

/// A histogram as read: cumulative counts per bound, the observations' count and sum.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub bounds: Bounds,
    /// Observations ≤ each bound (cumulative), one per bound.
    pub cumulative: Vec<u64>,
    pub count: u64,
    pub sum_seconds: f64,
}

impl Histogram {
    /// # Panics
    /// If `bounds` has more than 24 entries or is not strictly ascending (a constant's bug).
    pub fn new(bounds: Bounds) -> Self {
        assert!(
            bounds.len() <= MAX_BOUNDS && bounds.windows(2).all(|w| w[0] < w[1]),
            "histogram bounds: at most {MAX_BOUNDS}, ascending"
        );
        Self { bounds, counts: std::array::from_fn(|_| AtomicU64::new(0)), sum_ns: AtomicU64::new(0) }
    }

    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        let i = self.bounds.partition_point(|b| *b < s);
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX), Ordering::Relaxed);
    }

    pub fn snapshot(&self) -> Snapshot {
        let mut acc = 0;
        let mut cumulative = Vec::with_capacity(self.bounds.len());
        for c in &self.counts[..self.bounds.len()] {
            acc += c.load(Ordering::Relaxed);
            cumulative.push(acc);
        }
        let count = acc + self.counts[self.bounds.len()].load(Ordering::Relaxed);
        Snapshot {
            bounds: self.bounds,
            cumulative,
            count,
            sum_seconds: self.sum_ns.load(Ordering::Relaxed) as f64 / 1e9,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observations_fall_in_the_bucket_of_their_upper_bound() {
        let h = Histogram::new(&[0.01, 0.03]);
        for ms in [5, 10, 11, 30, 31, 500] {
            h.observe(Duration::from_millis(ms));
        }
        let s = h.snapshot();
        // ≤ 10 ms: 5 and 10 (a bound is inclusive, as Prometheus' `le`); ≤ 30 ms: and 11, 30.
        assert_eq!(s.cumulative, [2, 4]);
        assert_eq!(s.count, 6);
        assert!((s.sum_seconds - 0.587).abs() < 1e-12, "{}", s.sum_seconds);
    }

    #[test]
    fn every_preset_is_valid_and_has_the_frame_periods_as_bounds() {
        for b in [buckets::STEP, buckets::INFERENCE, buckets::RPC, buckets::ROUND_TRIP] {
            let _ = Histogram::new(b);
        }
        assert!(buckets::STEP.contains(&0.01) && buckets::STEP.contains(&0.033_4));
    }
}
