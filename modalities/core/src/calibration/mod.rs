//! L2, calibration (cerebellum): a contextual bandit over discretised contexts whose arms are small
//! offsets around L1's baseline. It learns from L3's feedback (a [`reward::Reward`]), consolidates
//! into a per-context [`table::LookupTable`], and logs every choice with its propensity so that
//! [`ope`] can score candidate tables offline. Its proposals still pass through L1.

pub mod arms;
pub mod bandit;
pub mod context;
pub mod ope;
pub mod reward;
pub mod table;

use serde::Deserialize;

pub use arms::Arms;
pub use bandit::{ArmStats, Bandit, Choice, Consolidation, Mode, Strategy};
pub use context::ContextSpace;

use crate::envelope::{Enforcement, Readings};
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

/// One L1/L2 decision: the context, L2's choice, and L1's enforcement of it.
#[derive(Debug, PartialEq)]
pub struct Decision {
    pub choice: Choice,
    pub enforcement: Enforcement,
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

    /// Context → L2 choice → L1 baseline + offsets → L1 enforcement.
    #[inline]
    pub fn decide(&mut self, reflex: &Reflex, r: &Readings, previous: Option<&Setting>) -> Decision {
        let context = self.contexts.context(r);
        let choice = self.bandit.select(context);
        let enforcement = reflex.decide(self.arms.knobs(), self.arms.offsets(choice.arm), r, previous);
        Decision { choice, enforcement }
    }
}
