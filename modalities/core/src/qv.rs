//! The quality vector (QV): per-frame signal-quality metrics that L2 attaches for L3 and the router.
//! The schema is stable: each [`Metric`] has a fixed id, name and unit; new metrics get new ids and
//! old ids are never reused. A metric a modality does not measure is absent (not zero).

use std::fmt;

use serde::ser::SerializeMap;
use serde::{Deserialize, Serialize, Serializer};

macro_rules! metrics {
    ($( $v:ident = $id:literal, $name:literal, $unit:literal, $doc:literal; )*) => {
        /// One quality metric.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u8)]
        pub enum Metric { $( #[doc = $doc] $v = $id, )* }

        impl Metric {
            pub const ALL: &'static [Metric] = &[$(Metric::$v,)*];
            pub fn name(self) -> &'static str { match self { $(Metric::$v => $name,)* } }
            pub fn unit(self) -> &'static str { match self { $(Metric::$v => $unit,)* } }
            pub fn description(self) -> &'static str { match self { $(Metric::$v => $doc,)* } }
            pub fn id(self) -> u8 { self as u8 }
            pub fn from_id(id: u8) -> Option<Metric> { Metric::ALL.iter().copied().find(|m| m.id() == id) }
            pub fn from_name(n: &str) -> Option<Metric> { Metric::ALL.iter().copied().find(|m| m.name() == n) }
        }
    };
}

metrics! {
    LaplacianVar = 0, "laplacian_var", "1", "variance of the Laplacian of the downsampled grayscale frame (8-bit \
        scale)";
    Sharpness = 1, "sharpness", "1", "Laplacian variance less its sensor-noise part, normalised to [0, 1]";
    SaturationRatio = 2, "saturation_ratio", "ratio", "fraction of pixels at the top code";
    MeanLuminance = 3, "mean_luminance", "ratio", "mean luma in [0, 1]";
    EstimatedLux = 4, "estimated_lux", "lux", "illuminance estimated from the frame and its exposure";
    SnrDb = 5, "snr", "dB", "estimated signal-to-noise ratio";
    ClippingRatio = 6, "clipping_ratio", "ratio", "fraction of samples at full scale";
    RmsDbfs = 7, "rms", "dBFS", "RMS level";
    NoiseFloorDbfs = 8, "noise_floor", "dBFS", "tracked noise floor";
    DarkRatio = 9, "dark_ratio", "ratio", "fraction of pixels at the bottom code";
    TiltResidual = 10, "tilt_residual", "rad", "angle between estimated and accelerometer gravity while quasi-static";
}

const N: usize = 11;

/// A quality vector. `Copy`, fixed size, no allocation.
#[derive(Clone, Copy)]
pub struct QualityVector {
    v: [f64; N],
}

impl Default for QualityVector {
    fn default() -> Self {
        Self { v: [f64::NAN; N] }
    }
}

impl QualityVector {
    pub fn new() -> Self {
        Self::default()
    }
    /// Sets a metric; a non-finite value marks it absent.
    pub fn set(&mut self, m: Metric, value: f64) -> &mut Self {
        self.v[usize::from(m.id())] = if value.is_finite() { value } else { f64::NAN };
        self
    }
    pub fn with(mut self, m: Metric, value: f64) -> Self {
        self.set(m, value);
        self
    }
    #[inline]
    pub fn get(&self, m: Metric) -> Option<f64> {
        let x = self.v[usize::from(m.id())];
        (!x.is_nan()).then_some(x)
    }
    /// The metrics present, in id order.
    pub fn iter(&self) -> impl Iterator<Item = (Metric, f64)> + '_ {
        Metric::ALL.iter().filter_map(|m| self.get(*m).map(|v| (*m, v)))
    }
}

/// Equal when the same metrics are present with the same values.
impl PartialEq for QualityVector {
    fn eq(&self, other: &Self) -> bool {
        self.v.iter().zip(&other.v).all(|(a, b)| (a.is_nan() && b.is_nan()) || a == b)
    }
}

impl fmt::Debug for QualityVector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_map().entries(self.iter().map(|(m, v)| (m.name(), v))).finish()
    }
}

impl Serialize for QualityVector {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(None)?;
        for (m, v) in self.iter() {
            map.serialize_entry(m.name(), &v)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for QualityVector {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = std::collections::BTreeMap::<String, f64>::deserialize(d)?;
        let mut qv = QualityVector::new();
        for (k, v) in raw {
            let m =
                Metric::from_name(&k).ok_or_else(|| serde::de::Error::custom(format!("unknown QV metric `{k}`")))?;
            qv.set(m, v);
        }
        Ok(qv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_is_stable_and_complete() {
        assert_eq!(Metric::ALL.len(), N);
        for (i, m) in Metric::ALL.iter().enumerate() {
            assert_eq!(usize::from(m.id()), i, "ids are dense and in order");
            assert_eq!(Metric::from_name(m.name()), Some(*m));
        }
        assert_eq!(Metric::LaplacianVar.name(), "laplacian_var");
        assert_eq!(Metric::EstimatedLux.unit(), "lux");
    }

    #[test]
    fn absent_metrics_stay_absent_through_json() {
        let qv = QualityVector::new().with(Metric::Sharpness, 0.4).with(Metric::SnrDb, f64::NAN);
        assert_eq!(qv.get(Metric::SnrDb), None);
        let j = serde_json::to_string(&qv).unwrap();
        assert_eq!(j, r#"{"sharpness":0.4}"#);
        let back: QualityVector = serde_json::from_str(&j).unwrap();
        assert_eq!(back, qv);
        assert!(serde_json::from_str::<QualityVector>(r#"{"bogus":1}"#).unwrap_err().to_string().contains("bogus"));
    }
}
