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

#[cfg(test)]
mod tests {
    use super::*;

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
