//! L2, calibration (cerebellum): a contextual bandit over discretised contexts whose arms are small
//! offsets around L1's baseline. It learns from L3's feedback (each modality's episode reward), consolidates
//! into a per-context [`table::LookupTable`], and logs every choice with its propensity so that
//! [`ope`] can score candidate tables offline. Its proposals still pass through L1.

pub mod arms;
pub mod bandit;
pub mod context;
pub mod identify;
pub mod ope;
pub mod table;

use serde::Deserialize;

pub use arms::Arms;
pub use bandit::{ArmStats, Bandit, Choice, Mode, Strategy};
pub use context::ContextSpace;
pub use identify::{Bound, Consolidation};

use crate::envelope::{Enforcement, Proposal, Readings, SettingView};
use crate::error::SpecError;
use crate::knob::Setting;
use crate::reflex::Reflex;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationSpec {
    arms: arms::ArmSpec,
    dims: Vec<context::DimSpec>,
}

/// A device's L2: its contexts, arms and bandit.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub contexts: ContextSpace,
    pub arms: Arms,
    pub bandit: Bandit,
}

/// One L1/L2 decision: the context, L2's choice, L1's baseline, and L1's enforcement of the
/// baseline shifted by the choice's offsets.
#[derive(Debug, PartialEq)]
pub struct Decision {
    pub choice: Choice,
    pub baseline: Proposal,
    pub enforcement: Enforcement,
}

impl Decision {
    /// The decision as it is reported: the enforced setting against L1's baseline.
    pub fn view(&self, reflex: &Reflex) -> SettingView {
        reflex.envelope().view(&self.baseline, &self.enforcement)
    }
}

impl Calibration {
    /// Builds L2 from the `[calibration]` section of the device spec behind `reflex`.
    pub fn from_reflex(file: &str, reflex: &Reflex, strategy: Strategy, seed: u64) -> Result<Self, SpecError> {
        let env = reflex.envelope();
        let spec: CalibrationSpec = env.section(file, "calibration")?;
        let contexts = ContextSpace::from_spec(file, env, &spec.dims)?;
        let arms = Arms::from_spec(file, env, &spec.arms)?;
        let bandit = Bandit::new(contexts.len() as u16, arms.len() as u16, arms.zero(), strategy, seed);
        Ok(Self { contexts, arms, bandit })
    }

    /// The arm that describes what L1 applied (`enforcement`) when L2 chose `chosen`: the offsets,
    /// on L2's knobs, between that setting and the zero arm's enforced setting for the same
    /// readings. That is `chosen` unless L1's envelope made it another arm's setting (at the ISO
    /// cap, ISO +1 is the zero arm), or when no arm has those offsets.
    pub fn realised_arm(
        &self,
        reflex: &Reflex,
        r: &Readings,
        previous: Option<&Setting>,
        chosen: u16,
        enforcement: &Enforcement,
    ) -> u16 {
        let zero = self.arms.zero();
        if chosen == zero {
            return zero;
        }
        let z = reflex.decide(self.arms.knobs(), self.arms.offsets(zero), r, previous).setting();
        let a = enforcement.setting();
        let mut off = [0i8; crate::knob::MAX_KNOBS];
        for (o, &k) in off.iter_mut().zip(self.arms.knobs()) {
            let (ai, zi) = (a.indices().get(k).copied().unwrap_or(0), z.indices().get(k).copied().unwrap_or(0));
            *o = (i32::from(ai) - i32::from(zi)).clamp(-128, 127) as i8;
        }
        self.arms.arm_of(&off[..self.arms.knobs().len()]).unwrap_or(chosen)
    }

    /// Context → L2 choice → [`Calibration::apply`].
    #[inline]
    pub fn decide(&mut self, reflex: &Reflex, r: &Readings, previous: Option<&Setting>) -> Decision {
        let context = self.contexts.context(r);
        let choice = self.bandit.select(context);
        self.apply(reflex, choice, r, previous)
    }

    /// L1 baseline + the offsets of `choice`'s arm → L1 enforcement: the one place readings and
    /// an arm become an enforced setting (the loop's tick applies its episode's choice here).
    #[inline]
    pub fn apply(&self, reflex: &Reflex, choice: Choice, r: &Readings, previous: Option<&Setting>) -> Decision {
        let (baseline, enforcement) =
            reflex.decide_with_baseline(self.arms.knobs(), self.arms.offsets(choice.arm), r, previous);
        Decision { choice, baseline, enforcement }
    }
}

/// Counts, over one episode, which arm each frame realised ([`Calibration::realised_arm`]); the
/// episode's reward belongs to the most frequent one.
#[derive(Debug, Clone, Default)]
pub struct RealisedTally {
    counts: Vec<u32>,
}

impl RealisedTally {
    pub fn add(&mut self, arm: u16) {
        let a = usize::from(arm);
        if self.counts.len() <= a {
            self.counts.resize(a + 1, 0);
        }
        self.counts[a] += 1;
    }
    /// The most frequent arm (the lowest on ties); `None` before any frame.
    pub fn mode(&self) -> Option<u16> {
        let (mut best, mut n) = (None, 0);
        for (a, &c) in self.counts.iter().enumerate() {
            if c > n {
                (best, n) = (Some(a as u16), c);
            }
        }
        best
    }
}
