//! One L1 decision as it is reported: per knob the enforced setting and what it was enforced
//! against (L1's baseline, or a client's proposal), each as a grid index and a value, and what L1
//! clamped; the signals over a kinematic limit. Every report of a decision — the loop's tick, gRPC
//! `Decide`, `atid enforce`, the dashboard — is built from [`Envelope::view`]. Fixed size and
//! `Copy`: the loop builds one per frame without allocating; names, units and reasons come from the
//! envelope when a view is rendered.

use super::{Enforcement, Envelope, Proposal, clamp};
use crate::knob::MAX_KNOBS;

/// One knob of a [`SettingView`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KnobView {
    /// The enforced grid index and its value (canonical units).
    pub index: u16,
    pub value: f64,
    /// What it was enforced against, clipped to the grid.
    pub asked_index: u16,
    pub asked_value: f64,
    /// The [`clamp`] flags that moved it (0: taken as asked).
    pub clamped: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettingView {
    len: u8,
    knobs: [KnobView; MAX_KNOBS],
    /// Signals over a kinematic limit (bit i = signal i): the e-stop.
    pub violations: u8,
}

impl SettingView {
    /// A view from its parts (a test's or a bench's event; the loop's come from [`Envelope::view`]).
    pub fn new(knobs: &[KnobView], violations: u8) -> Self {
        let mut k = [KnobView::default(); MAX_KNOBS];
        let n = knobs.len().min(MAX_KNOBS);
        k[..n].copy_from_slice(&knobs[..n]);
        Self { len: n as u8, knobs: k, violations }
    }

    pub fn knobs(&self) -> &[KnobView] {
        &self.knobs[..usize::from(self.len)]
    }

    /// Whether L1 moved any knob from what was asked.
    pub fn clamped(&self) -> bool {
        self.knobs().iter().any(|k| k.clamped != 0)
    }

    /// The clamp flags of every knob together.
    pub fn clamp_bits(&self) -> u8 {
        self.knobs().iter().fold(0, |a, k| a | k.clamped)
    }

    /// Over a kinematic limit: L1's e-stop.
    pub fn estop(&self) -> bool {
        self.violations != 0
    }

    /// The names of the signals over their kinematic limit.
    pub fn violated<'e>(&self, env: &'e Envelope) -> impl Iterator<Item = &'e str> + use<'e> {
        let v = self.violations;
        env.signals().iter().enumerate().filter(move |(i, _)| v & (1 << i) != 0).map(|(_, s)| s.name.as_str())
    }
}

/// The names of the [`clamp`] flags set in `bits`, in a fixed order.
pub fn clamp_names(bits: u8) -> Vec<&'static str> {
    [
        (clamp::HARDWARE, "hardware"),
        (clamp::SLEW, "slew"),
        (clamp::MIN, "min"),
        (clamp::MAX, "max"),
        (clamp::CONFLICT, "conflict"),
    ]
    .into_iter()
    .filter(|(b, _)| bits & b != 0)
    .map(|(_, n)| n)
    .collect()
}

impl Envelope {
    /// `e` reported against `asked` (the proposal or baseline it was enforced from).
    pub fn view(&self, asked: &Proposal, e: &Enforcement) -> SettingView {
        let s = e.setting();
        let mut knobs = [KnobView::default(); MAX_KNOBS];
        for (k, (v, knob)) in knobs.iter_mut().zip(&self.knobs).enumerate() {
            let i = s.get(k);
            let a = asked.indices().get(k).map_or(i, |&a| a.clamp(0, knob.grid.len() as i32 - 1) as u16);
            *v = KnobView {
                index: i,
                value: knob.grid.value(i),
                asked_index: a,
                asked_value: knob.grid.value(a),
                clamped: e.clamped[k],
            };
        }
        SettingView { len: self.knobs.len() as u8, knobs, violations: e.violations }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Reflex, devices};

    #[test]
    fn a_view_reports_the_enforced_setting_against_what_was_asked() {
        let (name, spec) = devices::ALL.iter().find(|(n, _)| *n == "mic").expect("the embedded microphone");
        let reflex = Reflex::from_toml_str(name, spec).expect("it loads");
        let env = reflex.envelope();
        let values: Vec<f64> = env.signals().iter().map(|s| (s.min + s.max) / 2.0).collect();
        let r = env.readings(&values).expect("readings");
        // Far past every grid: L1 clamps each knob, and the view says so against the proposal.
        let asked = Proposal::new(&vec![10_000; env.knobs().len()]).expect("a proposal");
        let e = env.enforce(&asked, &r, None);
        let v = env.view(&asked, &e);
        assert_eq!(v.knobs().len(), env.knobs().len());
        for (k, (kv, knob)) in v.knobs().iter().zip(env.knobs()).enumerate() {
            assert_eq!((kv.index, kv.value), (e.setting().get(k), knob.grid.value(e.setting().get(k))));
            assert_eq!(kv.asked_index as usize, knob.grid.len() - 1, "asked, clipped to the grid");
            assert_eq!(kv.clamped, e.clamped[k]);
        }
        assert!(v.clamped() && v.clamp_bits() != 0 && !clamp_names(v.clamp_bits()).is_empty());
        assert_eq!(v.estop(), e.violations != 0);
        assert_eq!(v.violated(env).count(), e.violations.count_ones() as usize);
        // What L1's baseline asks is taken as it is when it is safe.
        let base = reflex.baseline(&r, None);
        let v = env.view(&base, &env.enforce(&base, &r, None));
        assert!(v.knobs().iter().all(|k| k.clamped != 0 || k.index == k.asked_index));
    }

    #[test]
    fn clamp_names_are_in_a_fixed_order() {
        assert_eq!(clamp_names(clamp::MAX | clamp::HARDWARE | clamp::CONFLICT), ["hardware", "max", "conflict"]);
        assert!(clamp_names(0).is_empty());
    }
}
