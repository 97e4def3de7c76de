//! The envelope spec as written in a device's TOML file, before validation.

use std::collections::BTreeMap;

use serde::Deserialize;

use super::map::{Interp, Trend};
use crate::knob::GridSpec;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceSpec {
    pub device: DeviceSection,
    #[serde(default)]
    pub signals: BTreeMap<String, SignalSpec>,
    pub knobs: BTreeMap<String, KnobSpec>,
    /// Declared order of knobs; a setting's indices follow it. Defaults to the knobs' names sorted.
    #[serde(default)]
    pub knob_order: Vec<String>,
    #[serde(default)]
    pub bounds: BTreeMap<String, BoundSpec>,
    #[serde(default)]
    pub limits: BTreeMap<String, LimitSpec>,
    #[serde(default)]
    pub reflex: Option<toml::Table>,
    #[serde(default)]
    pub calibration: Option<toml::Table>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceSection {
    pub name: String,
    pub modality: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalSpec {
    pub unit: String,
    /// Physically plausible range; readings outside it are rejected as sensor faults.
    pub range: [f64; 2],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnobSpec {
    pub unit: String,
    pub grid: GridSpec,
    /// Value a rule uses for this knob when it does not set it (nearest grid point; default: lowest).
    #[serde(default)]
    pub default: Option<f64>,
    #[serde(default)]
    pub labels: Vec<String>,
}

/// Context-dependent limits on one knob.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundSpec {
    pub min: Option<MapSpec>,
    pub max: Option<MapSpec>,
    pub slew: Option<SlewSpec>,
}

/// `y = f(signal)`, piecewise linear in (x, y), or in (ln x, ln y) with `interp = "log_log"`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSpec {
    pub signal: String,
    pub unit: String,
    pub trend: Trend,
    #[serde(default)]
    pub interp: Interp,
    pub points: Vec<[f64; 2]>,
}

/// Largest change per decision, in grid steps (attack/release limits).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlewSpec {
    pub up: u16,
    pub down: u16,
}

/// Kinematic or electrical bounds on a signal: exceeding one is a violation event (e-stop).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitSpec {
    pub max: Option<f64>,
    pub min: Option<f64>,
}
