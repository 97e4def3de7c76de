//! L2 on the camera's device spec: its contexts and arms, and arms L1 turns into another arm.

#![allow(clippy::unwrap_used)] // test code: a failed unwrap is a failed run

use ati_camera::rule::reflex;
use ati_core::calibration::{Calibration, Strategy};
use ati_core::devices::SIM_CAMERA;

#[test]
fn camera_l2_has_25_contexts_and_9_arms() {
    let r = reflex("sim-camera.toml", SIM_CAMERA).unwrap();
    let l2 = Calibration::from_reflex("sim-camera.toml", &r, Strategy::default(), 0).unwrap();
    assert_eq!(l2.contexts.len(), 25);
    assert_eq!(l2.arms.len(), 9);
    assert_eq!(l2.arms.offsets(l2.arms.zero()), &[0, 0]);
    assert_eq!(l2.arms.offsets(0), &[-1, -1]);
    let env = r.envelope();
    // Still, dark: motion 0, light 0. Strong gyro, bright: motion 4 (the stricter signal), light 4.
    let still_dark = env.readings_named(&[("lux", 2.0), ("acc", 0.0), ("gyro", 0.0)]).unwrap();
    let shaky_bright = env.readings_named(&[("lux", 500.0), ("acc", 0.5), ("gyro", 3.0)]).unwrap();
    assert_eq!(l2.contexts.decompose(l2.contexts.context(&still_dark)), vec![0, 0]);
    assert_eq!(l2.contexts.decompose(l2.contexts.context(&shaky_bright)), vec![4, 4]);
    // Edge values fall in the upper bin.
    let edge = env.readings_named(&[("lux", 20.0), ("acc", 0.3), ("gyro", 0.0)]).unwrap();
    assert_eq!(l2.contexts.decompose(l2.contexts.context(&edge)), vec![1, 2]);
}

/// Arms that L1 turns into another arm's setting are the same action. Still and dark, L1 sits at
/// the ISO cap, so ISO +1 is realised as ISO 0; very dark and moving, the exposure also sits on the
/// T_safe(lux) floor, so exposure −1 is realised as exposure 0 as well.
#[test]
fn arms_clamped_into_another_arm_are_realised_as_that_arm() {
    let r = reflex("sim-camera.toml", SIM_CAMERA).unwrap();
    let l2 = Calibration::from_reflex("sim-camera.toml", &r, Strategy::default(), 0).unwrap();
    let arm = |iso: i8, exp: i8| l2.arms.arm_of(&[iso, exp]).unwrap();
    let realised = |readings, a: u16| {
        let e = r.decide(l2.arms.knobs(), l2.arms.offsets(a), &readings, None);
        l2.realised_arm(&r, &readings, None, a, &e)
    };
    let env = r.envelope();
    let still_dark = env.readings_named(&[("lux", 5.0), ("acc", 0.0), ("gyro", 0.0)]).unwrap();
    assert_eq!(realised(still_dark, arm(1, 0)), l2.arms.zero());
    assert_eq!(realised(still_dark, arm(1, -1)), arm(0, -1));
    assert_eq!(realised(still_dark, arm(-1, 1)), arm(-1, 1));
    // 1 lux: T_safe(lux) = 11.9 ms is above the motion limit at 1 rad/s (3.0 ms).
    let floor_shaky = env.readings_named(&[("lux", 1.0), ("acc", 2.0), ("gyro", 1.0)]).unwrap();
    assert_eq!(realised(floor_shaky, arm(0, -1)), l2.arms.zero());
    assert_eq!(realised(floor_shaky, arm(1, -1)), l2.arms.zero());
    assert_eq!(realised(floor_shaky, arm(-1, -1)), arm(-1, 0));
    assert_eq!(realised(floor_shaky, arm(-1, 1)), arm(-1, 1));
    // In daylight nothing is at a bound, so every arm is itself.
    let day = env.readings_named(&[("lux", 300.0), ("acc", 0.0), ("gyro", 0.0)]).unwrap();
    for a in 0..l2.arms.len() as u16 {
        assert_eq!(realised(day, a), a, "arm {:?}", l2.arms.offsets(a));
    }
}
