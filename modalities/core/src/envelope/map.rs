//! Piecewise-linear maps from one signal to a knob value (`T_safe(lux)`, `ISO_cap(lux)`, …), with a
//! declared monotonic trend that loading checks.

use serde::{Deserialize, Serialize};

/// The direction a map must follow, as declared in the spec.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trend {
    NonIncreasing,
    NonDecreasing,
}

/// Validated `(x, y)` breakpoints: x strictly increasing, y following the trend. Outside the
/// breakpoints the map holds its end values.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewiseLinear {
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// `slopes[i]` is the slope of the segment ending at breakpoint `i` (`slopes[0]` unused).
    slopes: Vec<f64>,
    trend: Trend,
}

impl PiecewiseLinear {
    /// Errors name the offending point index: `points[i]: reason`.
    pub fn new(points: &[[f64; 2]], trend: Trend) -> Result<Self, (String, String)> {
        if points.is_empty() {
            return Err(("points".into(), "a map needs at least one point".into()));
        }
        if points.len() > 64 {
            return Err(("points".into(), format!("at most 64 points, got {}", points.len())));
        }
        for (i, p) in points.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err((format!("points[{i}]"), format!("non-finite value ({}, {})", p[0], p[1])));
            }
        }
        for (i, w) in points.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            if b[0] <= a[0] {
                return Err((format!("points[{}]", i + 1), format!("x must be strictly increasing, but {} follows {}", b[0], a[0])));
            }
            let ok = match trend {
                Trend::NonIncreasing => b[1] <= a[1],
                Trend::NonDecreasing => b[1] >= a[1],
            };
            if !ok {
                let t = match trend {
                    Trend::NonIncreasing => "non_increasing",
                    Trend::NonDecreasing => "non_decreasing",
                };
                return Err((format!("points[{}]", i + 1), format!("map is declared {t} but y goes from {} to {}", a[1], b[1])));
            }
        }
        let mut m = Self { xs: points.iter().map(|p| p[0]).collect(), ys: points.iter().map(|p| p[1]).collect(), slopes: Vec::new(), trend };
        m.update_slopes();
        Ok(m)
    }

    fn update_slopes(&mut self) {
        self.slopes = (0..self.xs.len()).map(|i| if i == 0 { 0.0 } else { (self.ys[i] - self.ys[i - 1]) / (self.xs[i] - self.xs[i - 1]) }).collect();
    }

    pub fn trend(&self) -> Trend {
        self.trend
    }
    pub fn xs(&self) -> &[f64] {
        &self.xs
    }
    pub fn ys(&self) -> &[f64] {
        &self.ys
    }
    /// Scales every y (unit conversion).
    pub(crate) fn scale_y(&mut self, k: f64) {
        self.ys.iter_mut().for_each(|y| *y *= k);
        self.update_slopes();
    }
    pub(crate) fn scale_x(&mut self, k: f64) {
        self.xs.iter_mut().for_each(|x| *x *= k);
        self.update_slopes();
    }
    pub fn y_min(&self) -> f64 {
        self.ys.iter().copied().fold(f64::INFINITY, f64::min)
    }
    pub fn y_max(&self) -> f64 {
        self.ys.iter().copied().fold(f64::NEG_INFINITY, f64::max)
    }

    /// Evaluates the map at `x` (which the caller has checked is finite).
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        let n = self.xs.len();
        if x <= self.xs[0] {
            return self.ys[0];
        }
        if x >= self.xs[n - 1] {
            return self.ys[n - 1];
        }
        // Short tables: a linear scan beats a binary search.
        let mut i = 1;
        while self.xs[i] < x {
            i += 1;
        }
        self.ys[i - 1] + self.slopes[i] * (x - self.xs[i - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_and_holds_ends() {
        let m = PiecewiseLinear::new(&[[0.0, 10.0], [10.0, 0.0], [20.0, 0.0]], Trend::NonIncreasing).unwrap();
        assert_eq!(m.eval(-5.0), 10.0);
        assert_eq!(m.eval(2.5), 7.5);
        assert_eq!(m.eval(10.0), 0.0);
        assert_eq!(m.eval(99.0), 0.0);
    }

    #[test]
    fn rejects_a_map_against_its_trend_naming_the_point() {
        let e = PiecewiseLinear::new(&[[0.0, 1.0], [1.0, 2.0]], Trend::NonIncreasing).unwrap_err();
        assert_eq!(e.0, "points[1]");
        assert!(e.1.contains("non_increasing"));
        let e = PiecewiseLinear::new(&[[0.0, 1.0], [0.0, 1.0]], Trend::NonIncreasing).unwrap_err();
        assert!(e.1.contains("strictly increasing"));
        let e = PiecewiseLinear::new(&[[0.0, f64::NAN]], Trend::NonIncreasing).unwrap_err();
        assert_eq!(e.0, "points[0]");
    }
}
