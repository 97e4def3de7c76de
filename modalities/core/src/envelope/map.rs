//! Piecewise maps from one signal to a knob value (`T_safe(lux)`, `ISO_cap(lux)`, …), with a
//! declared monotonic trend that loading checks. Segments are linear in (x, y), or in (ln x, ln y)
//! for power laws such as `T = k / E` (`interp = "log_log"`), which two points then give exactly.

use serde::{Deserialize, Serialize};

/// The direction a map must follow, as declared in the spec.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trend {
    NonIncreasing,
    NonDecreasing,
}

/// How a map joins its breakpoints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interp {
    /// Straight segments in (x, y).
    #[default]
    Linear,
    /// Straight segments in (ln x, ln y): y = y₀·(x/x₀)^p between breakpoints. Needs x, y > 0.
    LogLog,
}

/// Validated `(x, y)` breakpoints: x strictly increasing, y following the trend. Outside the
/// breakpoints the map holds its end values.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewiseLinear {
    xs: Vec<f64>,
    ys: Vec<f64>,
    interp: Interp,
    /// The coordinates segments are straight in: (x, y), or (ln x, ln y) for `LogLog`.
    us: Vec<f64>,
    vs: Vec<f64>,
    /// `slopes[i]` is the slope, in those coordinates, of the segment ending at breakpoint `i`
    /// (`slopes[0]` unused).
    slopes: Vec<f64>,
    trend: Trend,
}

impl PiecewiseLinear {
    /// A map with straight segments. Errors name the offending point index: `points[i]: reason`.
    pub fn new(points: &[[f64; 2]], trend: Trend) -> Result<Self, (String, String)> {
        Self::with_interp(points, trend, Interp::Linear)
    }

    /// A map whose segments are straight in `interp`'s coordinates.
    pub fn with_interp(points: &[[f64; 2]], trend: Trend, interp: Interp) -> Result<Self, (String, String)> {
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
            if interp == Interp::LogLog && !(p[0] > 0.0 && p[1] > 0.0) {
                return Err((
                    format!("points[{i}]"),
                    format!("a log_log map needs x > 0 and y > 0, got ({}, {})", p[0], p[1]),
                ));
            }
        }
        for (i, w) in points.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            if b[0] <= a[0] {
                return Err((
                    format!("points[{}]", i + 1),
                    format!("x must be strictly increasing, but {} follows {}", b[0], a[0]),
                ));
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
                return Err((
                    format!("points[{}]", i + 1),
                    format!("map is declared {t} but y goes from {} to {}", a[1], b[1]),
                ));
            }
        }
        let mut m = Self {
            xs: points.iter().map(|p| p[0]).collect(),
            ys: points.iter().map(|p| p[1]).collect(),
            interp,
            us: Vec::new(),
            vs: Vec::new(),
            slopes: Vec::new(),
            trend,
        };
        m.update_slopes();
        Ok(m)
    }

    fn update_slopes(&mut self) {
        let to = |v: &[f64]| -> Vec<f64> {
            match self.interp {
                Interp::Linear => v.to_vec(),
                Interp::LogLog => v.iter().map(|x| x.ln()).collect(),
            }
        };
        (self.us, self.vs) = (to(&self.xs), to(&self.ys));
        self.slopes = (0..self.xs.len())
            .map(|i| if i == 0 { 0.0 } else { (self.vs[i] - self.vs[i - 1]) / (self.us[i] - self.us[i - 1]) })
            .collect();
    }

    pub fn interp(&self) -> Interp {
        self.interp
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
        self.eval_with(x, f64::ln)
    }

    /// [`PiecewiseLinear::eval`] with `ln_x = x.ln()` already known (validated readings keep it):
    /// the same value, without computing the logarithm again.
    #[inline]
    pub fn eval_ln(&self, x: f64, ln_x: f64) -> f64 {
        self.eval_with(x, |_| ln_x)
    }

    #[inline(always)]
    fn eval_with(&self, x: f64, ln: impl FnOnce(f64) -> f64) -> f64 {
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
        match self.interp {
            Interp::Linear => self.ys[i - 1] + self.slopes[i] * (x - self.xs[i - 1]),
            Interp::LogLog => (self.vs[i - 1] + self.slopes[i] * (ln(x) - self.us[i - 1])).exp(),
        }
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
    fn log_log_segments_follow_a_power_law_exactly() {
        // T = 0.012 / E from two points: every value in between, and the ends held.
        let k = 0.012;
        let m =
            PiecewiseLinear::with_interp(&[[0.36, k / 0.36], [96.0, k / 96.0]], Trend::NonIncreasing, Interp::LogLog)
                .unwrap();
        for e in [0.5, 1.0, 3.7, 10.0, 50.0, 95.0] {
            assert!((m.eval(e) - k / e).abs() / (k / e) < 1e-12, "E = {e}: {}", m.eval(e));
        }
        assert_eq!(m.eval(0.1), k / 0.36);
        assert_eq!(m.eval(1e4), k / 96.0);
        // A linear map through the same points is off by far more between them.
        let lin = PiecewiseLinear::new(&[[0.36, k / 0.36], [96.0, k / 96.0]], Trend::NonIncreasing).unwrap();
        assert!(lin.eval(10.0) > 5.0 * k / 10.0);
        let mut scaled = m.clone();
        scaled.scale_y(1000.0);
        scaled.scale_x(2.0);
        assert!((scaled.eval(20.0) - 1000.0 * k / 10.0).abs() < 1e-9);
        let e =
            PiecewiseLinear::with_interp(&[[0.0, 1.0], [1.0, 0.5]], Trend::NonIncreasing, Interp::LogLog).unwrap_err();
        assert_eq!(e.0, "points[0]");
        assert!(e.1.contains("x > 0"), "{}", e.1);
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
