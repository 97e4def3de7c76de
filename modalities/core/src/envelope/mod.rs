//! The L1 safety envelope: a declarative, machine-checkable spec per device, and [`Envelope::enforce`],
//! the only way to obtain an [`Enforced`] setting — the only type a [`crate::SensorControl`] accepts.
//!
//! A spec declares the device's signals (with units and plausible ranges), its knobs (grids), bounds
//! on knobs as monotonic piecewise-linear maps of one signal (`exposure.min = T_safe(lux)`,
//! `iso.max = ISO_cap(lux)`), slew limits in grid steps per decision (attack/release), and kinematic
//! limits on signals (e-stop).

pub mod map;
pub mod spec;
pub mod view;

use std::path::Path;

pub use map::{Interp, PiecewiseLinear, Trend};
pub use view::{KnobView, SettingView, clamp_names};

use crate::error::{ReadingError, SpecError};
use crate::knob::{Grid, Knob, MAX_KNOBS, Setting};
use crate::units::Unit;

/// Most signals a device may declare.
pub const MAX_SIGNALS: usize = 8;

/// A measured input of L1 (illuminance, motion magnitudes, peak level, …).
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    pub name: String,
    /// Canonical unit of the readings.
    pub unit: Unit,
    /// Unit the spec writes this signal's values in (map x-values, range, limits).
    pub declared: Unit,
    pub min: f64,
    pub max: f64,
}

/// A bound on a knob: `knob ≥ map(signal)` or `knob ≤ map(signal)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Bound {
    pub signal: usize,
    pub map: PiecewiseLinear,
}

impl Bound {
    /// The map at its signal's reading in `r` (with the reading's logarithm `r` keeps).
    #[inline]
    pub fn eval(&self, r: &Readings) -> f64 {
        self.map.eval_ln(r.get(self.signal), r.ln(self.signal))
    }
}

/// Every knob's bounds at one set of readings (`None`: unbounded on that side), evaluated once
/// for both the reflex rule and the gate ([`Envelope::bounds_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundValues {
    min: [Option<f64>; MAX_KNOBS],
    max: [Option<f64>; MAX_KNOBS],
}

impl BoundValues {
    /// Knob `k`'s lower bound (`T_safe(lux)` for the camera's exposure).
    #[inline]
    pub fn min(&self, k: usize) -> Option<f64> {
        self.min.get(k).copied().flatten()
    }
    /// Knob `k`'s upper bound (`ISO_cap(lux)` for the camera's ISO).
    #[inline]
    pub fn max(&self, k: usize) -> Option<f64> {
        self.max.get(k).copied().flatten()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slew {
    pub up: u16,
    pub down: u16,
}

#[derive(Debug, Clone, Default, PartialEq)]
struct KnobRules {
    min: Option<Bound>,
    max: Option<Bound>,
    slew: Option<Slew>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Limit {
    min: f64,
    max: f64,
}

/// A validated envelope. Build with [`Envelope::from_toml_str`] or [`Envelope::load`].
#[derive(Debug, Clone)]
pub struct Envelope {
    device: String,
    modality: String,
    id: u64,
    signals: Vec<Signal>,
    knobs: Vec<Knob>,
    rules: Vec<KnobRules>,
    limits: Vec<Option<Limit>>,
    pub(crate) spec: spec::DeviceSpec,
    /// The spec's text, when loaded from text (so sections can be re-read with line numbers).
    pub(crate) source: String,
}

/// Validated readings, one value per declared signal, in canonical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Readings {
    len: u8,
    v: [f64; MAX_SIGNALS],
    /// `ln v` where `v > 0` (−∞ elsewhere), for log-log maps: computed once, at validation.
    ln: [f64; MAX_SIGNALS],
}

impl Readings {
    #[inline]
    pub fn get(&self, signal: usize) -> f64 {
        self.v[signal]
    }
    /// The natural logarithm of reading `signal` (−∞ for a reading ≤ 0, which no log-log map
    /// takes the logarithm of: their breakpoints are positive and below the first one a map holds).
    #[inline]
    pub fn ln(&self, signal: usize) -> f64 {
        self.ln[signal]
    }
    #[inline]
    pub fn values(&self) -> &[f64] {
        &self.v[..usize::from(self.len)]
    }
}

/// What any caller — L2, a gRPC client, the dashboard — asks for: one signed grid index per knob.
/// Out-of-range indices are allowed here; [`Envelope::enforce`] clips them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Proposal {
    len: u8,
    idx: [i32; MAX_KNOBS],
}

impl Proposal {
    #[inline]
    pub fn new(indices: &[i32]) -> Option<Self> {
        if indices.len() > MAX_KNOBS {
            return None;
        }
        let mut idx = [0; MAX_KNOBS];
        idx[..indices.len()].copy_from_slice(indices);
        Some(Self { len: indices.len() as u8, idx })
    }
    #[inline]
    pub fn from_setting(s: &Setting) -> Self {
        let mut idx = [0; MAX_KNOBS];
        for (d, i) in idx.iter_mut().zip(s.indices()) {
            *d = i32::from(*i);
        }
        Self { len: s.len() as u8, idx }
    }
    #[inline]
    pub fn indices(&self) -> &[i32] {
        &self.idx[..usize::from(self.len)]
    }
    /// Adds `delta[k]` to knob `knob_ids[k]` (L2's local offsets).
    #[inline]
    pub fn offset(mut self, knob_ids: &[usize], delta: &[i8]) -> Self {
        for (k, d) in knob_ids.iter().zip(delta) {
            if let Some(v) = self.idx.get_mut(*k) {
                *v = v.saturating_add(i32::from(*d));
            }
        }
        self
    }
}

/// Why a knob was moved by L1, as bit flags.
pub mod clamp {
    pub const HARDWARE: u8 = 1;
    pub const SLEW: u8 = 2;
    pub const MIN: u8 = 4;
    pub const MAX: u8 = 8;
    pub const CONFLICT: u8 = 16;
}

/// The token that only L1 can make. It is neither `Clone` nor constructible outside this crate, and
/// a sensor consumes it: a setting reaches hardware only through [`Envelope::enforce`].
#[derive(Debug, PartialEq, Eq)]
pub struct Enforced {
    setting: Setting,
    envelope: u64,
}

impl Enforced {
    #[inline]
    pub fn setting(&self) -> &Setting {
        &self.setting
    }
    /// The fingerprint of the envelope that enforced it.
    pub fn envelope_id(&self) -> u64 {
        self.envelope
    }
}

/// The result of enforcing one proposal.
#[derive(Debug, PartialEq, Eq)]
pub struct Enforcement {
    pub enforced: Enforced,
    /// Per knob, the [`clamp`] flags that moved it (0 = taken as proposed).
    pub clamped: [u8; MAX_KNOBS],
    /// Signals over a kinematic limit (bit i = signal i): the modality must raise an e-stop.
    pub violations: u8,
}

impl Enforcement {
    #[inline]
    pub fn setting(&self) -> Setting {
        self.enforced.setting
    }
    #[inline]
    pub fn was_clamped(&self) -> bool {
        self.clamped.iter().any(|c| *c != 0)
    }
}

impl Envelope {
    /// Loads and validates a device spec file.
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|e| SpecError::new(&file, "", format!("cannot read: {e}")))?;
        Self::from_toml_str(&file, &src)
    }

    /// Parses and validates a spec; `file` names it in errors.
    pub fn from_toml_str(file: &str, src: &str) -> Result<Self, SpecError> {
        let spec: spec::DeviceSpec = toml::from_str(src).map_err(|e| SpecError::from_toml(file, src, &e))?;
        let mut env = Self::from_spec(file, spec)?;
        env.source = src.to_string();
        Ok(env)
    }

    /// Deserialises the `[reflex]` or `[calibration]` section, re-reading the spec's text when it
    /// is known so that a bad value is reported with its line and key.
    pub fn section<T: serde::de::DeserializeOwned>(&self, file: &str, name: &str) -> Result<T, SpecError> {
        #[derive(serde::Deserialize)]
        struct Reflex<T> {
            reflex: T,
        }
        #[derive(serde::Deserialize)]
        struct Calibration<T> {
            calibration: T,
        }
        let table = match name {
            "reflex" => self.spec.reflex.clone(),
            _ => self.spec.calibration.clone(),
        }
        .ok_or_else(|| SpecError::new(file, name, format!("the device spec has no [{name}] section")))?;
        if !self.source.is_empty() {
            let parsed = if name == "reflex" {
                toml::from_str::<Reflex<T>>(&self.source).map(|d| d.reflex)
            } else {
                toml::from_str::<Calibration<T>>(&self.source).map(|d| d.calibration)
            };
            return parsed.map_err(|e| {
                let mut err = SpecError::from_toml(file, &self.source, &e);
                err.key = if err.key.is_empty() { name.to_string() } else { format!("{name}.{}", err.key) };
                err
            });
        }
        toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| SpecError::new(file, name, e.message().to_string()))
    }

    pub fn from_spec(file: &str, spec: spec::DeviceSpec) -> Result<Self, SpecError> {
        let err = |key: String, reason: String| SpecError::new(file, key, reason);
        if spec.device.name.trim().is_empty() {
            return Err(err("device.name".into(), "must not be empty".into()));
        }
        if spec.signals.len() > MAX_SIGNALS {
            return Err(err("signals".into(), format!("at most {MAX_SIGNALS} signals, got {}", spec.signals.len())));
        }
        let mut signals = Vec::new();
        for (name, s) in &spec.signals {
            let key = format!("signals.{name}.unit");
            let unit = Unit::parse(&s.unit).map_err(|r| err(key, r))?;
            let [lo, hi] = s.range;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(err(format!("signals.{name}.range"), format!("needs finite min < max, got [{lo}, {hi}]")));
            }
            signals.push(Signal {
                name: name.clone(),
                unit: unit.canonical(),
                declared: unit,
                min: unit.to_canonical(lo),
                max: unit.to_canonical(hi),
            });
        }

        let order: Vec<String> =
            if spec.knob_order.is_empty() { spec.knobs.keys().cloned().collect() } else { spec.knob_order.clone() };
        if order.is_empty() {
            return Err(err("knobs".into(), "a device needs at least one knob".into()));
        }
        if order.len() > MAX_KNOBS {
            return Err(err("knobs".into(), format!("at most {MAX_KNOBS} knobs, got {}", order.len())));
        }
        for (i, name) in order.iter().enumerate() {
            if !spec.knobs.contains_key(name) {
                return Err(err(format!("knob_order[{i}]"), format!("names knob `{name}`, which is not declared")));
            }
            if order[..i].contains(name) {
                return Err(err(format!("knob_order[{i}]"), format!("knob `{name}` listed twice")));
            }
        }
        if order.len() != spec.knobs.len() {
            let missing: Vec<&String> = spec.knobs.keys().filter(|k| !order.contains(k)).collect();
            return Err(err("knob_order".into(), format!("does not list knobs {missing:?}")));
        }
        let mut knobs = Vec::new();
        for name in &order {
            let k = &spec.knobs[name];
            let unit = Unit::parse(&k.unit).map_err(|r| err(format!("knobs.{name}.unit"), r))?;
            let canon = match &k.grid {
                crate::knob::GridSpec::Geometric { min, max, steps_per_stop } => crate::knob::GridSpec::Geometric {
                    min: unit.to_canonical(*min),
                    max: unit.to_canonical(*max),
                    steps_per_stop: *steps_per_stop,
                },
                crate::knob::GridSpec::Linear { min, max, step } => crate::knob::GridSpec::Linear {
                    min: unit.to_canonical(*min),
                    max: unit.to_canonical(*max),
                    step: unit.to_canonical(*step),
                },
                crate::knob::GridSpec::Values(v) => {
                    crate::knob::GridSpec::Values(v.iter().map(|x| unit.to_canonical(*x)).collect())
                }
            };
            let grid = Grid::from_spec(&canon).map_err(|r| err(format!("knobs.{name}.grid"), r))?;
            if !k.labels.is_empty() && k.labels.len() != grid.len() {
                return Err(err(
                    format!("knobs.{name}.labels"),
                    format!("{} labels for a grid of {} values", k.labels.len(), grid.len()),
                ));
            }
            let default = k.default.map_or(0, |v| grid.nearest(unit.to_canonical(v)));
            knobs.push(Knob { name: name.clone(), unit: unit.canonical(), grid, default, labels: k.labels.clone() });
        }

        let signal_index = |key: &str, name: &str| -> Result<usize, SpecError> {
            signals.iter().position(|s| s.name == name).ok_or_else(|| {
                let known: Vec<&str> = signals.iter().map(|s| s.name.as_str()).collect();
                err(key.to_string(), format!("unknown signal `{name}` (declared: {known:?})"))
            })
        };

        let mut rules = vec![KnobRules::default(); knobs.len()];
        for (kname, b) in &spec.bounds {
            let Some(ki) = knobs.iter().position(|k| &k.name == kname) else {
                return Err(err(format!("bounds.{kname}"), format!("bounds a knob `{kname}` that is not declared")));
            };
            let knob = &knobs[ki];
            let build = |side: &str, m: &spec::MapSpec| -> Result<Bound, SpecError> {
                let base = format!("bounds.{kname}.{side}");
                let bound = load_map(file, &base, m, &signals, knob.unit, &signal_index)?;
                let (lo, hi) = (knob.grid.min(), knob.grid.max());
                let (ymin, ymax) = (bound.map.y_min(), bound.map.y_max());
                if ymin < lo * (1.0 - 1e-9) || ymax > hi * (1.0 + 1e-9) {
                    return Err(err(
                        format!("{base}.points"),
                        format!(
                            "values [{ymin}, {ymax}] {} leave the knob's hardware range [{lo}, {hi}] {}",
                            knob.unit, knob.unit
                        ),
                    ));
                }
                Ok(bound)
            };
            let min = b.min.as_ref().map(|m| build("min", m)).transpose()?;
            let max = b.max.as_ref().map(|m| build("max", m)).transpose()?;
            if let (Some(lo), Some(hi)) = (&min, &max) {
                check_min_below_max(file, kname, lo, hi, &knob.grid)?;
            }
            let slew = b.slew.as_ref().map(|s| {
                if s.up == 0 && s.down == 0 {
                    Err(err(format!("bounds.{kname}.slew"), "up and down are both 0: the knob could never move".into()))
                } else {
                    Ok(Slew { up: s.up, down: s.down })
                }
            });
            rules[ki] = KnobRules { min, max, slew: slew.transpose()? };
        }

        let mut limits = vec![None; signals.len()];
        for (sname, l) in &spec.limits {
            let si = signal_index(&format!("limits.{sname}"), sname)?;
            let unit = signals[si].declared;
            let lo = l.min.map_or(f64::NEG_INFINITY, |v| unit.to_canonical(v));
            let hi = l.max.map_or(f64::INFINITY, |v| unit.to_canonical(v));
            if l.min.is_none() && l.max.is_none() {
                return Err(err(format!("limits.{sname}"), "needs min or max".into()));
            }
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                return Err(err(format!("limits.{sname}"), format!("needs min < max, got [{lo}, {hi}] {unit}")));
            }
            limits[si] = Some(Limit { min: lo, max: hi });
        }

        let id = fingerprint(&format!("{spec:?}"));
        Ok(Self {
            device: spec.device.name.clone(),
            modality: spec.device.modality.clone(),
            id,
            signals,
            knobs,
            rules,
            limits,
            spec,
            source: String::new(),
        })
    }

    /// The same device with only its hardware limits: grids, no context bounds, slew or limits.
    /// What a vendor's own auto mode is held to (the baselines), still through `enforce`.
    pub fn hardware_only(&self) -> Envelope {
        let mut e = self.clone();
        e.rules = vec![KnobRules::default(); e.knobs.len()];
        e.limits = vec![None; e.signals.len()];
        e.id = fingerprint(&format!("hardware-only:{:016x}", self.id));
        e
    }

    pub fn device(&self) -> &str {
        &self.device
    }
    pub fn modality(&self) -> &str {
        &self.modality
    }
    pub fn id(&self) -> u64 {
        self.id
    }
    pub fn signals(&self) -> &[Signal] {
        &self.signals
    }
    pub fn knobs(&self) -> &[Knob] {
        &self.knobs
    }
    pub fn knob_index(&self, name: &str) -> Option<usize> {
        self.knobs.iter().position(|k| k.name == name)
    }
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }
    /// The bound `knob ≥ map(signal)`, if declared.
    pub fn min_bound(&self, knob: usize) -> Option<&Bound> {
        self.rules.get(knob).and_then(|r| r.min.as_ref())
    }
    /// The bound `knob ≤ map(signal)`, if declared.
    pub fn max_bound(&self, knob: usize) -> Option<&Bound> {
        self.rules.get(knob).and_then(|r| r.max.as_ref())
    }

    /// Validates one value per signal, in declaration order and canonical units.
    pub fn readings(&self, values: &[f64]) -> Result<Readings, ReadingError> {
        if values.len() != self.signals.len() {
            return Err(ReadingError::WrongCount { expected: self.signals.len(), got: values.len() });
        }
        let mut v = [0.0; MAX_SIGNALS];
        for (i, (s, x)) in self.signals.iter().zip(values).enumerate() {
            if !x.is_finite() {
                return Err(ReadingError::NotFinite { signal: s.name.clone(), value: *x });
            }
            if *x < s.min || *x > s.max {
                return Err(ReadingError::OutOfRange {
                    signal: s.name.clone(),
                    value: *x,
                    min: s.min,
                    max: s.max,
                    unit: s.unit.to_string(),
                });
            }
            v[i] = *x;
        }
        let mut ln = [f64::NEG_INFINITY; MAX_SIGNALS];
        for (l, x) in ln.iter_mut().zip(&v[..self.signals.len()]) {
            if *x > 0.0 {
                *l = x.ln();
            }
        }
        Ok(Readings { len: self.signals.len() as u8, v, ln })
    }

    /// Validates named readings; every declared signal must be present.
    pub fn readings_named(&self, values: &[(&str, f64)]) -> Result<Readings, ReadingError> {
        let mut v = [0.0; MAX_SIGNALS];
        for (name, _) in values {
            if self.signal_index(name).is_none() {
                return Err(ReadingError::UnknownSignal((*name).to_string()));
            }
        }
        for (i, s) in self.signals.iter().enumerate() {
            v[i] = values
                .iter()
                .find(|(n, _)| *n == s.name)
                .map(|(_, x)| *x)
                .ok_or_else(|| ReadingError::Missing(s.name.clone()))?;
        }
        self.readings(&v[..self.signals.len()])
    }

    /// Every knob at its default index.
    #[inline]
    pub fn defaults(&self) -> Setting {
        let mut s = Setting::zeros(self.knobs.len());
        for (k, knob) in self.knobs.iter().enumerate() {
            s.set(k, knob.default);
        }
        s
    }

    /// The proposal whose indices are the grid points nearest to `values` (canonical units).
    pub fn nearest(&self, values: &[f64]) -> Proposal {
        let mut idx = [0i32; MAX_KNOBS];
        for (k, (knob, v)) in self.knobs.iter().zip(values).enumerate() {
            idx[k] = i32::from(knob.grid.nearest(*v));
        }
        Proposal { len: self.knobs.len() as u8, idx }
    }

    /// The value of each knob of `s`, in canonical units.
    pub fn values(&self, s: &Setting) -> [f64; MAX_KNOBS] {
        let mut out = [0.0; MAX_KNOBS];
        for (k, knob) in self.knobs.iter().enumerate() {
            out[k] = knob.grid.value(s.get(k));
        }
        out
    }

    /// Whether `s` lies in the safe set for `r`: on every grid, and every bound satisfied.
    pub fn is_safe(&self, s: &Setting, r: &Readings) -> bool {
        s.len() == self.knobs.len()
            && self.knobs.iter().zip(&self.rules).enumerate().all(|(k, (knob, rule))| {
                let i = s.get(k);
                if usize::from(i) >= knob.grid.len() {
                    return false;
                }
                let v = knob.grid.value(i);
                rule.min.as_ref().is_none_or(|b| v >= b.eval(r)) && rule.max.as_ref().is_none_or(|b| v <= b.eval(r))
            })
    }

    /// L1's gate. Clips `p` to each knob's grid, limits its change from `previous` to the slew
    /// limits, then moves it into the safe set for `r` (bounds win over slew: safety first).
    /// The result always satisfies [`Envelope::is_safe`].
    #[inline]
    pub fn enforce(&self, p: &Proposal, r: &Readings, previous: Option<&Setting>) -> Enforcement {
        self.enforce_within(p, &self.bounds_at(r), r, previous)
    }

    /// Every knob's bounds at `r`, for the gate ([`Envelope::enforce`]) and a reflex rule that reads
    /// them (the camera's `T_safe(lux)` and `ISO_cap(lux)`).
    #[inline]
    pub fn bounds_at(&self, r: &Readings) -> BoundValues {
        let mut b = BoundValues { min: [None; MAX_KNOBS], max: [None; MAX_KNOBS] };
        for (k, rule) in self.rules.iter().enumerate().take(MAX_KNOBS) {
            b.min[k] = rule.min.as_ref().map(|m| m.eval(r));
            b.max[k] = rule.max.as_ref().map(|m| m.eval(r));
        }
        b
    }

    /// [`Envelope::enforce`] with the bounds at `r` already evaluated (`bounds` must be
    /// [`Envelope::bounds_at`] of the same `r`): crate-private, so that no caller outside L1 can
    /// hand the gate bounds of other readings ([`crate::Reflex::decide_with_baseline`] uses it).
    #[inline]
    pub(crate) fn enforce_within(
        &self,
        p: &Proposal,
        bounds: &BoundValues,
        r: &Readings,
        previous: Option<&Setting>,
    ) -> Enforcement {
        let n = self.knobs.len();
        let mut out = Setting::zeros(n);
        let mut clamped = [0u8; MAX_KNOBS];
        // Knob k's grid, rule, proposal, previous setting and clamp bits are read together.
        #[allow(clippy::needless_range_loop)]
        for k in 0..n {
            let grid = &self.knobs[k].grid;
            let rule = &self.rules[k];
            let want = p.idx.get(k).copied().unwrap_or(0);
            let mut i = grid.clip(want);
            if i32::from(i) != want || k >= usize::from(p.len) {
                clamped[k] |= clamp::HARDWARE;
            }
            if let (Some(s), Some(prev)) = (rule.slew, previous) {
                let pi = prev.get(k).min(grid.last_index());
                let lo = pi.saturating_sub(s.down);
                let hi = pi.saturating_add(s.up).min(grid.last_index());
                if i < lo || i > hi {
                    i = i.clamp(lo, hi);
                    clamped[k] |= clamp::SLEW;
                }
            }
            let (min, max) = (bounds.min(k), bounds.max(k));
            // Within both bounds already (the usual case): nothing to clamp, no conflict, and no
            // grid to search. `ceil_index(min) <= i <= floor_index(max)` whenever `min <= v <= max`.
            let v = grid.value(i);
            if min.is_none_or(|m| v >= m) && max.is_none_or(|m| v <= m) {
                out.set(k, i);
                continue;
            }
            let lo = min.map(|v| grid.ceil_index(v));
            let hi = max.map(|v| grid.floor_index(v));
            if let Some(hi) = hi
                && i > hi
            {
                i = hi;
                clamped[k] |= clamp::MAX;
            }
            if let Some(lo) = lo {
                if i < lo {
                    i = lo;
                    clamped[k] |= clamp::MIN;
                }
                if hi.is_some_and(|hi| lo > hi) {
                    clamped[k] |= clamp::CONFLICT;
                }
            }
            out.set(k, i);
        }
        let mut violations = 0u8;
        for (si, l) in self.limits.iter().enumerate() {
            if let Some(l) = l.as_ref() {
                let x = r.get(si);
                if x > l.max || x < l.min {
                    violations |= 1 << si;
                }
            }
        }
        Enforcement { enforced: Enforced { setting: out, envelope: self.id }, clamped, violations }
    }
}

fn load_map(
    file: &str,
    base: &str,
    m: &spec::MapSpec,
    signals: &[Signal],
    knob_unit: Unit,
    signal_index: &dyn Fn(&str, &str) -> Result<usize, SpecError>,
) -> Result<Bound, SpecError> {
    let si = signal_index(&format!("{base}.signal"), &m.signal)?;
    let unit = Unit::parse(&m.unit).map_err(|r| SpecError::new(file, format!("{base}.unit"), r))?;
    if unit.dimension != knob_unit.dimension {
        return Err(SpecError::new(
            file,
            format!("{base}.unit"),
            format!("unit `{unit}` does not measure the same quantity as the bounded value's unit `{knob_unit}`"),
        ));
    }
    let (k, reason) = match PiecewiseLinear::with_interp(&m.points, m.trend, m.interp) {
        Ok(mut map) => {
            map.scale_y(unit.scale);
            map.scale_x(signals[si].declared.scale);
            return Ok(Bound { signal: si, map });
        }
        Err(e) => e,
    };
    Err(SpecError::new(file, format!("{base}.{k}"), reason))
}

/// Validates a reflex map (a rule parameter, not a bound): same checks as a bound's map.
pub fn load_rule_map(
    env: &Envelope,
    file: &str,
    base: &str,
    m: &spec::MapSpec,
    unit_of_y: Unit,
) -> Result<Bound, SpecError> {
    let idx = |key: &str, name: &str| -> Result<usize, SpecError> {
        env.signal_index(name).ok_or_else(|| SpecError::new(file, key, format!("unknown signal `{name}`")))
    };
    load_map(file, base, m, &env.signals, unit_of_y, &idx)
}

/// A knob with both a min and a max bound must keep a grid point between them everywhere. When both
/// maps are straight in the same coordinates, checking every breakpoint of either suffices for
/// `min ≤ max`; otherwise 32 points between consecutive breakpoints are checked too. Snapping to
/// the grid is checked at the same points.
fn check_min_below_max(file: &str, knob: &str, lo: &Bound, hi: &Bound, grid: &Grid) -> Result<(), SpecError> {
    if lo.signal != hi.signal {
        return Ok(());
    }
    let mut xs: Vec<f64> = lo.map.xs().iter().chain(hi.map.xs()).copied().collect();
    xs.sort_by(f64::total_cmp);
    if lo.map.interp() != hi.map.interp() {
        let mut fine = Vec::with_capacity(xs.len() * 33);
        for w in xs.windows(2) {
            fine.extend((0..32).map(|i| w[0] + (w[1] - w[0]) * f64::from(i) / 32.0));
        }
        fine.extend(xs.last());
        xs = fine;
    }
    for x in &xs {
        let (a, b) = (lo.map.eval(*x), hi.map.eval(*x));
        if a > b || grid.ceil_index(a) > grid.floor_index(b) {
            return Err(SpecError::new(
                file,
                format!("bounds.{knob}"),
                format!("at signal = {x} the min bound {a} is above the max bound {b}: no safe grid value"),
            ));
        }
    }
    Ok(())
}

/// FNV-1a: a stable fingerprint that identifies an envelope in logs.
fn fingerprint(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}
