//! Property: no proposal — from L2 or from any caller — ever leaves S_safe.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use ati_core::calibration::{Calibration, Strategy as L2Strategy};
use ati_core::devices::{S25_CAMERA, SIM_CAMERA};
use ati_core::{Proposal, Reflex, Setting};
use proptest::prelude::*;
use std::sync::LazyLock;

static SIM: LazyLock<Reflex> = LazyLock::new(|| ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).unwrap());
static S25: LazyLock<Reflex> = LazyLock::new(|| ati_camera::rule::reflex("s25-camera.toml", S25_CAMERA).unwrap());

fn reading_strategy() -> impl Strategy<Value = (f64, f64, f64)> {
    let lux =
        prop_oneof![0.0..200000.0f64, 0.0..200.0f64, Just(0.0), Just(15.0), Just(25.0), Just(150.0), Just(200000.0)];
    let acc = prop_oneof![0.0..160.0f64, 0.0..12.0f64, Just(0.0), Just(160.0)];
    let gyro = prop_oneof![0.0..35.0f64, 0.0..5.0f64, Just(0.0), Just(35.0)];
    (lux, acc, gyro)
}

fn index_strategy() -> impl Strategy<Value = i32> {
    prop_oneof![-3..40i32, any::<i32>(), Just(i32::MIN), Just(i32::MAX)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 100_000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn any_proposal_is_enforced_into_s_safe(
        (lux, acc, gyro) in reading_strategy(),
        idx in proptest::collection::vec(index_strategy(), 0..=6),
        prev in proptest::option::of(proptest::collection::vec(0u16..60, 6)),
        s25 in any::<bool>(),
    ) {
        let r: &Reflex = if s25 { &S25 } else { &SIM };
        let env = r.envelope();
        let rd = env.readings_named(&[("lux", lux), ("acc", acc), ("gyro", gyro)]).unwrap();
        let n = env.knobs().len();
        let idx: Vec<i32> = idx.into_iter().take(n).collect();
        let prev = prev.map(|p| Setting::from_indices(&p[..n]).unwrap());
        let e = env.enforce(&Proposal::new(&idx).unwrap(), &rd, prev.as_ref());
        prop_assert!(env.is_safe(&e.setting(), &rd), "unsafe {:?} for lux={lux} acc={acc} gyro={gyro}", e.setting());
        let exp = env.values(&e.setting())[0];
        let floor = env.min_bound(0).unwrap().map.eval(lux);
        prop_assert!(exp >= floor);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn l2_decisions_stay_in_s_safe_while_learning(
        seed in any::<u64>(),
        steps in proptest::collection::vec(((0.0..2000.0f64, 0.0..20.0f64, 0.0..5.0f64), 0.0..1.0f64), 1..12),
    ) {
        let r: &Reflex = &SIM;
        let mut l2 = Calibration::from_reflex("sim-camera.toml", r, L2Strategy::default(), seed).unwrap();
        let mut prev = None;
        for ((lux, acc, gyro), reward) in steps {
            let rd = r.envelope().readings_named(&[("lux", lux), ("acc", acc), ("gyro", gyro)]).unwrap();
            let d = l2.decide(r, &rd, prev.as_ref());
            prop_assert!(r.envelope().is_safe(&d.enforcement.setting(), &rd));
            l2.bandit.update(d.choice.context, d.choice.arm, reward).unwrap();
            prev = Some(d.enforcement.setting());
        }
    }
}

/// The rule's maps as the spec states them, loaded here and evaluated the plain way
/// (`PiecewiseLinear::eval`, its own logarithm), as a reference for the decision path.
struct PlainRule {
    exp_def: f64,
    t_safe_acc: ati_core::envelope::Bound,
    t_safe_gyro: ati_core::envelope::Bound,
    iso_def: ati_core::envelope::Bound,
}

fn plain_rule(r: &Reflex, file: &str) -> PlainRule {
    use ati_core::envelope::spec::MapSpec;
    #[derive(serde::Deserialize)]
    struct Spec {
        exp_def_s: f64,
        t_safe_acc: MapSpec,
        t_safe_gyro: MapSpec,
        iso_def: MapSpec,
    }
    let env = r.envelope();
    let s: Spec = env.section(file, "reflex").unwrap();
    let (time, iso) = (env.knobs()[0].unit, env.knobs()[1].unit);
    let load = |key: &str, m: &MapSpec, unit| ati_core::envelope::load_rule_map(env, file, key, m, unit).unwrap();
    PlainRule {
        exp_def: s.exp_def_s,
        t_safe_acc: load("reflex.t_safe_acc", &s.t_safe_acc, time),
        t_safe_gyro: load("reflex.t_safe_gyro", &s.t_safe_gyro, time),
        iso_def: load("reflex.iso_def", &s.iso_def, iso),
    }
}

static SIM_PLAIN: LazyLock<PlainRule> = LazyLock::new(|| plain_rule(&SIM, "sim-camera.toml"));
static S25_PLAIN: LazyLock<PlainRule> = LazyLock::new(|| plain_rule(&S25, "s25-camera.toml"));

proptest! {
    #![proptest_config(ProptestConfig { cases: 50_000, failure_persistence: None, ..ProptestConfig::default() })]

    /// The decision path evaluates each bound once (shared by the rule and the gate) and takes
    /// the logarithms the readings keep: every value is bit for bit the plain evaluation's.
    #[test]
    fn shared_bounds_and_kept_logarithms_change_no_value((lux, acc, gyro) in reading_strategy(), s25 in any::<bool>()) {
        let (r, plain): (&Reflex, &PlainRule) = if s25 { (&S25, &S25_PLAIN) } else { (&SIM, &SIM_PLAIN) };
        let env = r.envelope();
        let rd = env.readings_named(&[("lux", lux), ("acc", acc), ("gyro", gyro)]).unwrap();
        let b = env.bounds_at(&rd);
        let (t_safe_lux, iso_cap) = (env.min_bound(0).unwrap(), env.max_bound(1).unwrap());
        let plain_floor = t_safe_lux.map.eval(rd.get(t_safe_lux.signal));
        let plain_cap = iso_cap.map.eval(rd.get(iso_cap.signal));
        prop_assert_eq!(b.min(0).map(f64::to_bits), Some(plain_floor.to_bits()));
        prop_assert_eq!(b.max(1).map(f64::to_bits), Some(plain_cap.to_bits()));
        let at = |m: &ati_core::envelope::Bound| m.map.eval(rd.get(m.signal));
        let exposure = at(&plain.t_safe_acc).min(at(&plain.t_safe_gyro)).max(plain_floor);
        let iso = (at(&plain.iso_def) * plain.exp_def / exposure).min(plain_cap);
        let Some(c) = r.rule().get::<ati_camera::rule::CameraExposure>() else { panic!("camera rule expected") };
        let t = c.targets_within(&rd, &b);
        prop_assert_eq!((t.exposure_s.to_bits(), t.iso.to_bits()), (exposure.to_bits(), iso.to_bits()));
    }
}
