//! Knobs and settings: every actuator a modality exposes is a discrete, sorted grid of values
//! (shutter steps, ISO steps, gain in dB, suppression levels, filter gains). A [`Setting`] holds one
//! grid index per knob; index arithmetic clips to the hardware range.

use serde::{Deserialize, Serialize};

use crate::units::Unit;

/// Most knobs a modality may declare. A fixed bound keeps [`Setting`] `Copy` and allocation-free.
pub const MAX_KNOBS: usize = 8;

/// How a grid's values are laid out, as written in an envelope spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum GridSpec {
    /// `min · 2^(k / steps_per_stop)` up to `max` (third-stop grids: `steps_per_stop = 3`).
    Geometric { min: f64, max: f64, steps_per_stop: u32 },
    /// `min + k · step` up to `max`.
    Linear { min: f64, max: f64, step: f64 },
    /// Explicit values, strictly increasing (modes, presets, levels).
    Values(Vec<f64>),
}

/// A validated grid: strictly increasing, finite, at least one value.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    values: Vec<f64>,
}

impl Grid {
    /// Builds the grid. Errors are a reason string; the caller adds file and key.
    pub fn from_spec(spec: &GridSpec) -> Result<Self, String> {
        let values = match spec {
            GridSpec::Geometric { min, max, steps_per_stop } => {
                if !(min.is_finite() && max.is_finite() && *min > 0.0 && max >= min) {
                    return Err(format!("geometric grid needs 0 < min <= max, got min={min}, max={max}"));
                }
                if *steps_per_stop == 0 || *steps_per_stop > 12 {
                    return Err(format!("steps_per_stop must be 1..=12, got {steps_per_stop}"));
                }
                let stops = (max / min).log2();
                let n = (stops * f64::from(*steps_per_stop) + 1e-6).floor() as usize;
                if n >= u16::MAX as usize {
                    return Err("grid has too many steps".into());
                }
                let mut v: Vec<f64> = (0..=n).map(|k| min * 2f64.powf(k as f64 / f64::from(*steps_per_stop))).collect();
                // The top of a nominal grid (e.g. ISO 3200) is exact, not 3199.99.
                if let Some(last) = v.last_mut()
                    && (*last - max).abs() / max < 1e-6
                {
                    *last = *max;
                }
                v
            }
            GridSpec::Linear { min, max, step } => {
                if !(min.is_finite() && max.is_finite() && step.is_finite() && *step > 0.0 && max >= min) {
                    return Err(format!(
                        "linear grid needs min <= max and step > 0, got min={min}, max={max}, step={step}"
                    ));
                }
                let n = ((max - min) / step + 1e-9).floor() as usize;
                if n >= u16::MAX as usize {
                    return Err("grid has too many steps".into());
                }
                (0..=n).map(|k| min + k as f64 * step).collect()
            }
            GridSpec::Values(v) => {
                if v.is_empty() {
                    return Err("values grid is empty".into());
                }
                if v.len() >= u16::MAX as usize {
                    return Err("grid has too many values".into());
                }
                if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
                    return Err(format!("values grid holds a non-finite value {bad}"));
                }
                if let Some(w) = v.windows(2).find(|w| w[1] <= w[0]) {
                    return Err(format!("values must be strictly increasing, but {} is followed by {}", w[0], w[1]));
                }
                v.clone()
            }
        };
        Ok(Self { values })
    }

    #[inline]
    pub fn len(&self) -> usize {
        self.values.len()
    }
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
    pub fn values(&self) -> &[f64] {
        &self.values
    }
    #[inline]
    pub fn min(&self) -> f64 {
        self.values[0]
    }
    #[inline]
    pub fn max(&self) -> f64 {
        self.values[self.values.len() - 1]
    }
    #[inline]
    pub fn last_index(&self) -> u16 {
        (self.values.len() - 1) as u16
    }
    /// The value at `idx`, clipped to the grid.
    #[inline]
    pub fn value(&self, idx: u16) -> f64 {
        self.values[usize::from(idx).min(self.values.len() - 1)]
    }
    /// Clips any signed index into the grid.
    #[inline]
    pub fn clip(&self, idx: i32) -> u16 {
        idx.clamp(0, i32::from(self.last_index())) as u16
    }
    /// `idx + delta`, clipped to the hardware range.
    #[inline]
    pub fn offset(&self, idx: u16, delta: i32) -> u16 {
        self.clip(i32::from(idx).saturating_add(delta))
    }
    /// The grid index nearest to `v` (ties go to the lower index; comparison in log space for
    /// geometric-looking positive grids would differ only at exact midpoints).
    #[inline]
    pub fn nearest(&self, v: f64) -> u16 {
        let i = self.ceil_index(v);
        if i == 0 {
            return 0;
        }
        let lo = self.values[usize::from(i) - 1];
        let hi = self.values[usize::from(i)];
        if v - lo <= hi - v { i - 1 } else { i }
    }
    /// Smallest index whose value is `>= v` (the last index if none is).
    #[inline]
    pub fn ceil_index(&self, v: f64) -> u16 {
        let i = count_where(&self.values, |x| x < v);
        i.min(self.values.len() - 1) as u16
    }
    /// Largest index whose value is `<= v` (index 0 if none is).
    #[inline]
    pub fn floor_index(&self, v: f64) -> u16 {
        let i = count_where(&self.values, |x| x <= v);
        i.saturating_sub(1) as u16
    }
}

/// How many of the sorted `xs` satisfy a prefix predicate. Grids are short: a branch-free count
/// (which vectorises) beats a binary search whose branches the predictor cannot learn.
#[inline]
fn count_where(xs: &[f64], pred: impl Fn(f64) -> bool) -> usize {
    if xs.len() <= 64 { xs.iter().map(|x| usize::from(pred(*x))).sum() } else { xs.partition_point(|x| pred(*x)) }
}

/// One knob of a device: a name, a unit and its grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Knob {
    pub name: String,
    pub unit: Unit,
    pub grid: Grid,
    /// Index used when no rule or caller sets this knob.
    pub default: u16,
    /// Display names of the grid's values (modes, presets), empty if numeric.
    pub labels: Vec<String>,
}

/// One grid index per knob of a device, in the order the envelope declares the knobs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Setting {
    len: u8,
    idx: [u16; MAX_KNOBS],
}

impl Setting {
    /// A setting from raw indices. Indices are not yet checked against any grid.
    pub fn from_indices(indices: &[u16]) -> Option<Self> {
        if indices.len() > MAX_KNOBS {
            return None;
        }
        let mut idx = [0u16; MAX_KNOBS];
        idx[..indices.len()].copy_from_slice(indices);
        Some(Self { len: indices.len() as u8, idx })
    }
    #[inline]
    pub fn zeros(len: usize) -> Self {
        Self { len: len.min(MAX_KNOBS) as u8, idx: [0; MAX_KNOBS] }
    }
    #[inline]
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    #[inline]
    pub fn indices(&self) -> &[u16] {
        &self.idx[..usize::from(self.len)]
    }
    #[inline]
    pub fn get(&self, knob: usize) -> u16 {
        self.idx[knob]
    }
    #[inline]
    pub(crate) fn set(&mut self, knob: usize, v: u16) {
        self.idx[knob] = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn third_stop_iso() -> Grid {
        Grid::from_spec(&GridSpec::Geometric { min: 50.0, max: 3200.0, steps_per_stop: 3 }).unwrap()
    }

    #[test]
    fn third_stop_iso_grid_has_19_steps_and_exact_ends() {
        let g = third_stop_iso();
        assert_eq!(g.len(), 19);
        assert_eq!(g.min(), 50.0);
        assert_eq!(g.max(), 3200.0);
        assert!((g.value(3) - 100.0).abs() < 1e-9);
    }

    #[test]
    fn index_arithmetic_clips_to_hardware_range() {
        let g = third_stop_iso();
        assert_eq!(g.offset(0, -1), 0);
        assert_eq!(g.offset(18, 5), 18);
        assert_eq!(g.offset(4, -2), 2);
        assert_eq!(g.clip(-70_000), 0);
        assert_eq!(g.value(400), 3200.0);
    }

    #[test]
    fn nearest_ceil_floor() {
        let g = Grid::from_spec(&GridSpec::Values(vec![1.0, 2.0, 4.0])).unwrap();
        assert_eq!(g.nearest(2.9), 1);
        assert_eq!(g.nearest(3.1), 2);
        assert_eq!(g.nearest(-5.0), 0);
        assert_eq!(g.nearest(50.0), 2);
        assert_eq!(g.ceil_index(2.0), 1);
        assert_eq!(g.ceil_index(2.1), 2);
        assert_eq!(g.ceil_index(9.0), 2);
        assert_eq!(g.floor_index(2.0), 1);
        assert_eq!(g.floor_index(1.9), 0);
        assert_eq!(g.floor_index(0.5), 0);
    }

    #[test]
    fn bad_grids_are_rejected_with_a_reason() {
        assert!(Grid::from_spec(&GridSpec::Values(vec![1.0, 1.0])).unwrap_err().contains("strictly increasing"));
        assert!(Grid::from_spec(&GridSpec::Values(vec![])).is_err());
        assert!(Grid::from_spec(&GridSpec::Linear { min: 0.0, max: 1.0, step: 0.0 }).is_err());
        assert!(Grid::from_spec(&GridSpec::Geometric { min: 0.0, max: 1.0, steps_per_stop: 3 }).is_err());
        let lin = Grid::from_spec(&GridSpec::Linear { min: -12.0, max: 30.0, step: 3.0 }).unwrap();
        assert_eq!(lin.len(), 15);
    }

    #[test]
    fn setting_holds_at_most_max_knobs() {
        assert!(Setting::from_indices(&[0; MAX_KNOBS + 1]).is_none());
        let s = Setting::from_indices(&[3, 4]).unwrap();
        assert_eq!(s.indices(), &[3, 4]);
    }
}
