//! Paired comparisons for the benches: two strategies scored on the same episodes, reported as
//! the mean per-episode difference with a 95 % confidence interval (Student-t on the differences).

use ati_core::calibration::identify::student_t_quantile;
use serde::Serialize;

/// The mean of aᵢ − bᵢ over n paired episodes and its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Paired {
    pub n: usize,
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
}

impl Paired {
    /// `None` for fewer than two pairs or pairs of different lengths.
    pub fn of(a: &[f64], b: &[f64]) -> Option<Self> {
        if a.len() != b.len() || a.len() < 2 {
            return None;
        }
        let n = a.len() as f64;
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        let mean = d.iter().sum::<f64>() / n;
        let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        let half = student_t_quantile(0.975, n - 1.0) * (var / n).sqrt();
        Some(Self { n: a.len(), mean, lo: mean - half, hi: mean + half })
    }

    /// The same, scaled (×100 for percentage points).
    pub fn scaled(self, k: f64) -> Self {
        Self { mean: self.mean * k, lo: self.lo * k, hi: self.hi * k, ..self }
    }

    /// "+2.5 [−1.0, +6.0]".
    pub fn text(&self, decimals: usize) -> String {
        format!("{:+.d$} [{:+.d$}, {:+.d$}]", self.mean, self.lo, self.hi, d = decimals)
    }
}

/// The probability that a random positive scores above a random negative (ties count half): how
/// well `score` separates the two classes (0.5 = not at all). `None` without both classes.
pub fn auc(scored: &[(f64, bool)]) -> Option<f64> {
    let mut v: Vec<(f64, bool)> = scored.iter().copied().filter(|(s, _)| s.is_finite()).collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let pos = v.iter().filter(|(_, p)| *p).count() as f64;
    let neg = v.len() as f64 - pos;
    if pos == 0.0 || neg == 0.0 {
        return None;
    }
    // Mann–Whitney U from average ranks.
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1].0 == v[i].0 {
            j += 1;
        }
        let r = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += r * v[i..=j].iter().filter(|(_, p)| *p).count() as f64;
        i = j + 1;
    }
    Some((rank_sum - pos * (pos + 1.0) / 2.0) / (pos * neg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auc_counts_ordered_pairs() {
        assert_eq!(auc(&[(0.1, false), (0.2, false), (0.8, true), (0.9, true)]), Some(1.0));
        assert_eq!(auc(&[(0.5, false), (0.5, true)]), Some(0.5));
        // One of the six (positive, negative) pairs is out of order.
        assert_eq!(
            auc(&[(0.1, false), (0.3, true), (0.2, false), (0.9, true), (0.4, false)]).map(|a| (a * 6.0).round()),
            Some(5.0)
        );
        assert_eq!(auc(&[(0.1, true)]), None);
    }

    #[test]
    fn the_interval_is_the_t_interval_of_the_differences() {
        // Differences 1, 2, 3, 4, 5: mean 3, sd √2.5, t(0.975, 4) = 2.776.
        let a = [2.0, 4.0, 6.0, 8.0, 10.0];
        let b = [1.0, 2.0, 3.0, 4.0, 5.0];
        let p = Paired::of(&a, &b).unwrap();
        let half = 2.776 * (2.5f64 / 5.0).sqrt();
        assert!((p.mean - 3.0).abs() < 1e-12 && (p.hi - 3.0 - half).abs() < 1e-3 && (3.0 - p.lo - half).abs() < 1e-3);
        assert_eq!(p.scaled(100.0).text(0), "+300 [+104, +496]");
        assert!(Paired::of(&a, &b[..4]).is_none());
        assert!(Paired::of(&a[..1], &b[..1]).is_none());
    }
}
