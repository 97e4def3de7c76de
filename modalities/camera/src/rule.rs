//! §4.2's camera rule, the reflex the camera's device specs name (`[reflex] rule = "camera_exposure"`):
//! `Exp_t = max(min(T_safe(acc), T_safe(gyro)), T_safe(lux))`,
//! `ISO_t = min(ISO_def(lux)·Exp_def/Exp_t, ISO_cap(lux))`. A rule kind of this crate
//! ([`RULES`]); `ati-core` knows only the rules every modality shares.

use std::sync::Arc;

use ati_core::envelope::spec::MapSpec;
use ati_core::envelope::{Bound, BoundValues, Envelope, PiecewiseLinear, Proposal, Readings, Trend, load_rule_map};
use ati_core::knob::{MAX_KNOBS, Setting};
use ati_core::reflex::{ReflexRule, RuleKind};
use ati_core::{Reflex, SpecError};
use serde::Deserialize;

/// The camera's rule kinds, for [`Reflex::from_toml_str_with`] (the daemon registers them beside
/// its backends).
pub const RULES: &[RuleKind] = &[RuleKind { name: "camera_exposure", build }];

/// A camera device spec (`devices::SIM_CAMERA`, `devices::S25_CAMERA`, a file's text) with its rule.
pub fn reflex(file: &str, src: &str) -> Result<Reflex, SpecError> {
    Reflex::from_toml_str_with(file, src, RULES)
}

fn build(file: &str, env: &Envelope) -> Result<Arc<dyn ReflexRule>, SpecError> {
    let c: CameraExposureSpec = env.section(file, "reflex")?;
    Ok(Arc::new(camera_rule(file, env, &c)?))
}

impl ReflexRule for CameraExposure {
    #[inline]
    fn baseline(&self, env: &Envelope, r: &Readings, bounds: &BoundValues, rest: &Setting) -> Proposal {
        let t = self.targets_within(r, bounds);
        let knobs = env.knobs();
        let mut idx = [0i32; MAX_KNOBS];
        for (k, v) in idx.iter_mut().enumerate().take(knobs.len()) {
            *v = i32::from(rest.get(k));
        }
        idx[self.exposure] = i32::from(knobs[self.exposure].grid.nearest(t.exposure_s));
        idx[self.iso] = i32::from(knobs[self.iso].grid.nearest(t.iso));
        Proposal::new(&idx[..knobs.len()]).unwrap_or_else(|| Proposal::from_setting(rest))
    }
}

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
    /// The targets at `r`, evaluating every map.
    pub fn targets(&self, r: &Readings) -> CameraTargets {
        self.targets_from(r, self.t_safe_lux.eval(r), self.iso_cap.eval(r))
    }

    /// The targets at `r`, with `T_safe(lux)` and `ISO_cap(lux)` read from the envelope's bounds
    /// at `r` (the same maps: loading checks that the rule's are the envelope's).
    #[inline]
    pub fn targets_within(&self, r: &Readings, bounds: &BoundValues) -> CameraTargets {
        let t_safe_lux = bounds.min(self.exposure).unwrap_or_else(|| self.t_safe_lux.eval(r));
        let iso_cap = bounds.max(self.iso).unwrap_or_else(|| self.iso_cap.eval(r));
        self.targets_from(r, t_safe_lux, iso_cap)
    }

    #[inline]
    fn targets_from(&self, r: &Readings, t_safe_lux: f64, iso_cap: f64) -> CameraTargets {
        let motion = self.t_safe_acc.eval(r).min(self.t_safe_gyro.eval(r));
        let exposure_s = motion.max(t_safe_lux);
        let iso = (self.iso_def.eval_ln(r.get(self.lux), r.ln(self.lux)) * self.exp_def / exposure_s).min(iso_cap);
        CameraTargets { exposure_s, iso }
    }
    pub fn exposure_knob(&self) -> usize {
        self.exposure
    }
    pub fn iso_knob(&self) -> usize {
        self.iso
    }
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
    if env.knobs()[exposure].unit.dimension != ati_core::units::Dimension::Time {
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
    let t_safe_acc = load_rule_map(env, file, "reflex.t_safe_acc", &c.t_safe_acc, time)?;
    let t_safe_gyro = load_rule_map(env, file, "reflex.t_safe_gyro", &c.t_safe_gyro, time)?;
    let iso_unit = env.knobs()[iso].unit;
    let iso_def = load_rule_map(env, file, "reflex.iso_def", &c.iso_def, iso_unit)?;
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
