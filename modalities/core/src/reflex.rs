//! L1, the reflex (brainstem): deterministic, configured rules that compute a baseline setting from
//! the current readings, and the envelope that clamps every proposal — the rule's own, L2's, or any
//! caller's — into the safe set. Configured, not learned.

use std::path::Path;

use serde::Deserialize;

use crate::envelope::{Bound, Enforcement, Envelope, PiecewiseLinear, Proposal, Readings, Trend, spec::MapSpec};
use crate::error::SpecError;
use crate::knob::{MAX_KNOBS, Setting};

/// Rule names accepted in `[reflex] rule = …`.
pub const RULES: &[&str] = &["camera_exposure", "knob_maps", "hold"];

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraExposureSpec {
    #[allow(dead_code)]
    rule: String,
    #[serde(default = "exposure_name")]
    exposure_knob: String,
    #[serde(default = "iso_name")]
    iso_knob: String,
    #[serde(default = "lux_name")]
    lux_signal: String,
    /// Reference exposure `Exp_def`, seconds (§4.2: 1/60 s).
    exp_def_s: f64,
    t_safe_acc: MapSpec,
    t_safe_gyro: MapSpec,
    iso_def: MapSpec,
}

fn exposure_name() -> String {
    "exposure".into()
}
fn iso_name() -> String {
    "iso".into()
}
fn lux_name() -> String {
    "lux".into()
}

/// §4.2's camera rule:
/// `Exp_t = max(min(T_safe(acc), T_safe(gyro)), T_safe(lux))`,
/// `ISO_t = min(ISO_def(lux)·Exp_def/Exp_t, ISO_cap(lux))`, where `T_safe(lux)` and `ISO_cap(lux)`
/// are the envelope's `exposure.min` and `iso.max` bounds.
#[derive(Debug, Clone)]
pub struct CameraExposure {
    exposure: usize,
    iso: usize,
    lux: usize,
    t_safe_acc: Bound,
    t_safe_gyro: Bound,
    t_safe_lux: Bound,
    iso_cap: Bound,
    iso_def: PiecewiseLinear,
    exp_def: f64,
}

/// The continuous targets of the camera rule, before snapping to the grids.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraTargets {
    pub exposure_s: f64,
    pub iso: f64,
}

impl CameraExposure {
    #[inline]
    pub fn targets(&self, r: &Readings) -> CameraTargets {
        let motion = self
            .t_safe_acc
            .map
            .eval(r.get(self.t_safe_acc.signal))
            .min(self.t_safe_gyro.map.eval(r.get(self.t_safe_gyro.signal)));
        let lux = r.get(self.lux);
        let exposure_s = motion.max(self.t_safe_lux.map.eval(r.get(self.t_safe_lux.signal)));
        let iso =
            (self.iso_def.eval(lux) * self.exp_def / exposure_s).min(self.iso_cap.map.eval(r.get(self.iso_cap.signal)));
        CameraTargets { exposure_s, iso }
    }
    pub fn exposure_knob(&self) -> usize {
        self.exposure
    }
    pub fn iso_knob(&self) -> usize {
        self.iso
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct KnobMapsSpec {
    #[allow(dead_code)]
    rule: String,
    maps: std::collections::BTreeMap<String, MapSpec>,
}

/// `knob = f(signal)` for some knobs (each a configured piecewise-linear map, snapped to the
/// knob's grid); the other knobs keep their defaults. The microphone's rule: gain from the speech
/// level, so a quiet talker is brought up and a loud one down before the envelope's clipping bound.
#[derive(Debug, Clone)]
pub struct KnobMaps {
    maps: Vec<(usize, Bound)>,
}

impl KnobMaps {
    /// `(knob, value)` targets for `r`, before snapping.
    pub fn targets<'a>(&'a self, r: &'a Readings) -> impl Iterator<Item = (usize, f64)> + 'a {
        self.maps.iter().map(|(k, b)| (*k, b.map.eval(r.get(b.signal))))
    }
}

// Built once per device at load and never moved in a loop: the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Rule {
    CameraExposure(CameraExposure),
    KnobMaps(KnobMaps),
    Hold,
}

/// L1 for one device: its envelope and its rule.
#[derive(Debug, Clone)]
pub struct Reflex {
    envelope: Envelope,
    rule: Rule,
}

impl Reflex {
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|e| SpecError::new(&file, "", format!("cannot read: {e}")))?;
        Self::from_toml_str(&file, &src)
    }

    pub fn from_toml_str(file: &str, src: &str) -> Result<Self, SpecError> {
        Self::new(file, Envelope::from_toml_str(file, src)?)
    }

    /// Builds the rule named in the envelope's `[reflex]` section (none: `hold`).
    pub fn new(file: &str, envelope: Envelope) -> Result<Self, SpecError> {
        let rule = match &envelope.spec.reflex {
            None => Rule::Hold,
            Some(t) => match t.get("rule").and_then(toml::Value::as_str) {
                Some("hold") => Rule::Hold,
                Some("camera_exposure") => {
                    let c: CameraExposureSpec = envelope.section(file, "reflex")?;
                    Rule::CameraExposure(camera_rule(file, &envelope, &c)?)
                }
                Some("knob_maps") => {
                    let c: KnobMapsSpec = envelope.section(file, "reflex")?;
                    Rule::KnobMaps(knob_maps_rule(file, &envelope, &c)?)
                }
                other => {
                    return Err(SpecError::new(
                        file,
                        "reflex.rule",
                        format!("unknown rule {other:?} (known: {})", RULES.join(", ")),
                    ));
                }
            },
        };
        Ok(Self { envelope, rule })
    }

    pub fn envelope(&self) -> &Envelope {
        &self.envelope
    }
    pub fn rule(&self) -> &Rule {
        &self.rule
    }

    /// The rule's setting for `r`, snapped to the nearest grid points. Knobs the rule does not
    /// govern keep `previous` (or their defaults). `hold` is the configured default setting, not
    /// the previous one: L2's offsets then mean the same setting every time instead of adding up.
    #[inline]
    pub fn baseline(&self, r: &Readings, previous: Option<&Setting>) -> Proposal {
        let rest = previous.copied().unwrap_or_else(|| self.envelope.defaults());
        match &self.rule {
            Rule::Hold => Proposal::from_setting(&self.envelope.defaults()),
            Rule::KnobMaps(m) => {
                let defaults = self.envelope.defaults();
                let knobs = self.envelope.knobs();
                let mut idx = [0i32; MAX_KNOBS];
                for (k, v) in idx.iter_mut().enumerate().take(knobs.len()) {
                    *v = i32::from(defaults.get(k));
                }
                for (k, v) in m.targets(r) {
                    idx[k] = i32::from(knobs[k].grid.nearest(v));
                }
                Proposal::new(&idx[..knobs.len()]).unwrap_or_else(|| Proposal::from_setting(&defaults))
            }
            Rule::CameraExposure(c) => {
                let t = c.targets(r);
                let knobs = self.envelope.knobs();
                let mut idx = [0i32; MAX_KNOBS];
                for (k, v) in idx.iter_mut().enumerate().take(knobs.len()) {
                    *v = i32::from(rest.get(k));
                }
                idx[c.exposure] = i32::from(knobs[c.exposure].grid.nearest(t.exposure_s));
                idx[c.iso] = i32::from(knobs[c.iso].grid.nearest(t.iso));
                Proposal::new(&idx[..knobs.len()]).unwrap_or_else(|| Proposal::from_setting(&rest))
            }
        }
    }

    /// Clamps any proposal into the safe set (see [`Envelope::enforce`]).
    #[inline]
    pub fn enforce(&self, p: &Proposal, r: &Readings, previous: Option<&Setting>) -> Enforcement {
        self.envelope.enforce(p, r, previous)
    }

    /// Baseline, shifted by L2's offsets on `knobs`, then enforced: one L1 decision.
    #[inline]
    pub fn decide(&self, knobs: &[usize], offsets: &[i8], r: &Readings, previous: Option<&Setting>) -> Enforcement {
        let p = self.baseline(r, previous).offset(knobs, offsets);
        self.envelope.enforce(&p, r, previous)
    }
}

fn knob_maps_rule(file: &str, env: &Envelope, c: &KnobMapsSpec) -> Result<KnobMaps, SpecError> {
    if c.maps.is_empty() {
        return Err(SpecError::new(file, "reflex.maps", "knob_maps needs at least one map"));
    }
    let mut maps = Vec::new();
    for (name, m) in &c.maps {
        let key = format!("reflex.maps.{name}");
        let k = env
            .knob_index(name)
            .ok_or_else(|| SpecError::new(file, &key, format!("no knob `{name}` in this device")))?;
        maps.push((k, crate::envelope::load_rule_map(env, file, &key, m, env.knobs()[k].unit)?));
    }
    Ok(KnobMaps { maps })
}

fn camera_rule(file: &str, env: &Envelope, c: &CameraExposureSpec) -> Result<CameraExposure, SpecError> {
    let knob = |key: &str, name: &str| {
        env.knob_index(name).ok_or_else(|| SpecError::new(file, key, format!("no knob `{name}` in this device")))
    };
    let exposure = knob("reflex.exposure_knob", &c.exposure_knob)?;
    let iso = knob("reflex.iso_knob", &c.iso_knob)?;
    let lux = env
        .signal_index(&c.lux_signal)
        .ok_or_else(|| SpecError::new(file, "reflex.lux_signal", format!("no signal `{}`", c.lux_signal)))?;
    if env.knobs()[exposure].unit.dimension != crate::units::Dimension::Time {
        return Err(SpecError::new(file, "reflex.exposure_knob", "the exposure knob must be a time"));
    }
    if !(c.exp_def_s.is_finite() && c.exp_def_s > 0.0) {
        return Err(SpecError::new(file, "reflex.exp_def_s", format!("must be a positive time, got {}", c.exp_def_s)));
    }
    let need = |key: &str, m: &MapSpec, trend: Trend, why: &str| {
        if m.trend != trend {
            Err(SpecError::new(file, format!("{key}.trend"), format!("must be {trend:?}: {why}")))
        } else {
            Ok(())
        }
    };
    need("reflex.t_safe_acc", &c.t_safe_acc, Trend::NonIncreasing, "larger motion maps to a shorter exposure")?;
    need("reflex.t_safe_gyro", &c.t_safe_gyro, Trend::NonIncreasing, "larger motion maps to a shorter exposure")?;
    need("reflex.iso_def", &c.iso_def, Trend::NonIncreasing, "more light needs less gain")?;
    let time = env.knobs()[exposure].unit;
    let t_safe_acc = crate::envelope::load_rule_map(env, file, "reflex.t_safe_acc", &c.t_safe_acc, time)?;
    let t_safe_gyro = crate::envelope::load_rule_map(env, file, "reflex.t_safe_gyro", &c.t_safe_gyro, time)?;
    let iso_unit = env.knobs()[iso].unit;
    let iso_def = crate::envelope::load_rule_map(env, file, "reflex.iso_def", &c.iso_def, iso_unit)?;
    if iso_def.signal != lux {
        return Err(SpecError::new(file, "reflex.iso_def.signal", "ISO_def is a function of illuminance"));
    }
    let t_safe_lux = env.min_bound(exposure).cloned().ok_or_else(|| {
        SpecError::new(
            file,
            format!("bounds.{}.min", c.exposure_knob),
            "the camera rule needs T_safe(lux) as the exposure's min bound",
        )
    })?;
    if t_safe_lux.signal != lux || t_safe_lux.map.trend() != Trend::NonIncreasing {
        return Err(SpecError::new(
            file,
            format!("bounds.{}.min", c.exposure_knob),
            "T_safe(lux) must be a non_increasing map of the lux signal (darker needs a longer floor)",
        ));
    }
    let iso_cap = env.max_bound(iso).cloned().ok_or_else(|| {
        SpecError::new(
            file,
            format!("bounds.{}.max", c.iso_knob),
            "the camera rule needs ISO_cap(lux) as the ISO's max bound",
        )
    })?;
    if iso_cap.signal != lux {
        return Err(SpecError::new(
            file,
            format!("bounds.{}.max.signal", c.iso_knob),
            "ISO_cap is a function of illuminance",
        ));
    }
    Ok(CameraExposure {
        exposure,
        iso,
        lux,
        t_safe_acc,
        t_safe_gyro,
        t_safe_lux,
        iso_cap,
        iso_def: iso_def.map,
        exp_def: c.exp_def_s,
    })
}
