//! L1, the reflex (brainstem): deterministic, configured rules that compute a baseline setting from
//! the current readings, and the envelope that clamps every proposal — the rule's own, L2's, or any
//! caller's — into the safe set. Configured, not learned.

use std::path::Path;
use std::sync::Arc;

use serde::Deserialize;

use crate::envelope::{Bound, BoundValues, Enforcement, Envelope, Proposal, Readings, spec::MapSpec};
use crate::error::SpecError;
use crate::knob::{MAX_KNOBS, Setting};

/// The rules every reflex knows, by `[reflex] rule = …`; a modality crate adds its own
/// ([`RuleKind`], the camera's §4.2 rule in `ati-camera`).
pub const BUILTIN_RULES: &[&str] = &["knob_maps", "hold"];

/// A reflex rule a modality crate defines: the baseline its device's readings call for.
pub trait ReflexRule: std::any::Any + std::fmt::Debug + Send + Sync {
    /// The rule's setting for `r`, as grid indices; knobs it does not govern stay at `rest`.
    /// `bounds` are the envelope's bounds at `r` ([`Envelope::bounds_at`]), for a rule that
    /// reads them.
    fn baseline(&self, env: &Envelope, r: &Readings, bounds: &BoundValues, rest: &Setting) -> Proposal;
}

/// Builds a rule from its device spec.
pub type BuildRule = fn(file: &str, envelope: &Envelope) -> Result<Arc<dyn ReflexRule>, SpecError>;

/// A rule kind: its name in `[reflex] rule` and how it is built from the device spec (its
/// `[reflex]` table through [`Envelope::section`], its maps through [`crate::envelope::load_rule_map`]).
#[derive(Clone, Copy)]
pub struct RuleKind {
    pub name: &'static str,
    pub build: BuildRule,
}

impl std::fmt::Debug for RuleKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RuleKind").field("name", &self.name).finish()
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
        self.maps.iter().map(|(k, b)| (*k, b.eval(r)))
    }
}

#[derive(Debug, Clone)]
pub enum Rule {
    KnobMaps(KnobMaps),
    Hold,
    /// A rule of a modality crate ([`RuleKind`]).
    Custom {
        name: &'static str,
        rule: Arc<dyn ReflexRule>,
    },
}

impl Rule {
    /// The modality crate's rule as its own type (`None`: another rule).
    pub fn get<T: ReflexRule>(&self) -> Option<&T> {
        match self {
            Rule::Custom { rule, .. } => (rule.as_ref() as &dyn std::any::Any).downcast_ref::<T>(),
            _ => None,
        }
    }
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

    /// [`Reflex::load`] with the rules of modality crates besides the built-in ones.
    pub fn load_with(path: &Path, rules: &[RuleKind]) -> Result<Self, SpecError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|e| SpecError::new(&file, "", format!("cannot read: {e}")))?;
        Self::from_toml_str_with(&file, &src, rules)
    }

    /// [`Reflex::from_toml_str`] with the rules of modality crates besides the built-in ones.
    pub fn from_toml_str_with(file: &str, src: &str, rules: &[RuleKind]) -> Result<Self, SpecError> {
        Self::with_rules(file, Envelope::from_toml_str(file, src)?, rules)
    }

    /// Builds the rule named in the envelope's `[reflex]` section (none: `hold`) from the built-in
    /// rules.
    pub fn new(file: &str, envelope: Envelope) -> Result<Self, SpecError> {
        Self::with_rules(file, envelope, &[])
    }

    /// Builds the rule named in the envelope's `[reflex]` section: a built-in one or one of `rules`.
    pub fn with_rules(file: &str, envelope: Envelope, rules: &[RuleKind]) -> Result<Self, SpecError> {
        let rule = match &envelope.spec.reflex {
            None => Rule::Hold,
            Some(t) => match t.get("rule").and_then(toml::Value::as_str) {
                Some("hold") => Rule::Hold,
                Some("knob_maps") => {
                    let c: KnobMapsSpec = envelope.section(file, "reflex")?;
                    Rule::KnobMaps(knob_maps_rule(file, &envelope, &c)?)
                }
                other => match rules.iter().find(|k| Some(k.name) == other) {
                    Some(k) => Rule::Custom { name: k.name, rule: (k.build)(file, &envelope)? },
                    None => {
                        let known: Vec<&str> =
                            BUILTIN_RULES.iter().copied().chain(rules.iter().map(|k| k.name)).collect();
                        return Err(SpecError::new(
                            file,
                            "reflex.rule",
                            format!("unknown rule {other:?} (known here: {})", known.join(", ")),
                        ));
                    }
                },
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
        self.baseline_within(r, &self.envelope.bounds_at(r), previous)
    }

    /// [`Reflex::baseline`] with the envelope's bounds at `r` already evaluated.
    #[inline]
    pub fn baseline_within(&self, r: &Readings, bounds: &BoundValues, previous: Option<&Setting>) -> Proposal {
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
            Rule::Custom { rule, .. } => rule.baseline(&self.envelope, r, bounds, &rest),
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
        self.decide_with_baseline(knobs, offsets, r, previous).1
    }

    /// [`Reflex::decide`], with the baseline it shifted: the bounds at `r` are evaluated once,
    /// for the rule and the gate.
    #[inline]
    pub fn decide_with_baseline(
        &self,
        knobs: &[usize],
        offsets: &[i8],
        r: &Readings,
        previous: Option<&Setting>,
    ) -> (Proposal, Enforcement) {
        let bounds = self.envelope.bounds_at(r);
        let baseline = self.baseline_within(r, &bounds, previous);
        let e = self.envelope.enforce_within(&baseline.offset(knobs, offsets), &bounds, r, previous);
        (baseline, e)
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
