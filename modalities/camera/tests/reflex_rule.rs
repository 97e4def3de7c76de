//! L1: the §4.2 formulas on hand-computed cases, spec validation, and the envelope's guarantee.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use ati_camera::rule::CameraExposure;
use ati_core::devices::{S25_CAMERA, SIM_CAMERA};
use ati_core::envelope::clamp;
use ati_core::sensor::{CameraCommand, camera_commands};
use ati_core::{Proposal, ReadingError, Reflex, Setting};

fn camera() -> Reflex {
    ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA).expect("embedded spec is valid")
}

fn targets(r: &Reflex, lux: f64, acc: f64, gyro: f64) -> (f64, f64) {
    let Some(c) = r.rule().get::<CameraExposure>() else { panic!("camera rule expected") };
    let rd = r.envelope().readings_named(&[("lux", lux), ("acc", acc), ("gyro", gyro)]).unwrap();
    let t = c.targets(&rd);
    (t.exposure_s, t.iso)
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs()
}

// The spec's maps are power laws through their two points (log–log): T_safe(lux) = 0.011903/E,
// T_safe(gyro) = 0.0030277/ω, T_safe(acc) = 0.092070/√a, each within [1/8000, 1/30] s, and
// ISO_def = 48600/E; ISO_cap = 3200 (derived in ati-camera's reflex_maps).
const K_LUX: f64 = 0.0333333 * 0.357097;
const K_GYRO: f64 = 0.0333333 * 0.09083;

#[test]
fn section_4_2_dark_the_lux_floor_wins() {
    // 1 lux, 1 rad/s: T_safe(gyro) = 3.03 ms, T_safe(acc = 2) = 65 ms → 1/30 s, T_safe(lux) = 11.9 ms.
    // Exp = max(min(0.0333, 0.00303), 0.011903) = 0.011903 s; ISO = min(48600 · (1/60) / Exp, 3200).
    let (exp, iso) = targets(&camera(), 1.0, 2.0, 1.0);
    assert!(close(exp, K_LUX, 1e-4), "exp {exp}");
    assert_eq!(iso, 3200.0);
}

#[test]
fn section_4_2_bright_motion_sets_exposure_and_iso_compensates() {
    // 300 lux, 1 rad/s: T_safe(gyro) = 3.028 ms; T_safe(lux) = 0.04 ms → the grid's 0.125 ms.
    // Exp = 3.028 ms; ISO = 162 · 0.0166667 / 0.0030277 = 891.8 (< ISO_cap = 3200).
    let (exp, iso) = targets(&camera(), 300.0, 0.0, 1.0);
    assert!(close(exp, K_GYRO, 1e-4), "exp {exp}");
    assert!(close(iso, 162.0 * 0.0166667 / K_GYRO, 1e-4), "iso {iso}");
    assert!(close(iso, 891.8, 1e-4), "iso {iso}");
}

#[test]
fn section_4_2_iso_is_capped() {
    // The track in the light: 150 lux, 2.1 rad/s: Exp = 1.442 ms; ISO_def = 324 → 324 · 11.56 = 3745 > 3200.
    let (exp, iso) = targets(&camera(), 150.0, 2.4, 2.1);
    assert!(close(exp, K_GYRO / 2.1, 1e-4));
    assert_eq!(iso, 3200.0);
}

#[test]
fn baseline_snaps_to_grid_and_enforcement_keeps_it_safe() {
    let r = camera();
    // 1.1336 lux: T_safe(lux) = 0.011903/1.1336 = 0.0105 s, above the motion limit. The nearest
    // nominal shutter speed is 1/100 s, below the floor, so L1 raises it to 1/80 s.
    let rd = r.envelope().readings_named(&[("lux", 1.1336), ("acc", 1.0), ("gyro", 1.0)]).unwrap();
    let p = r.baseline(&rd, None);
    assert_eq!(r.envelope().knobs()[0].grid.value(p.indices()[0] as u16), 0.01);
    let e = r.decide(&[], &[], &rd, None);
    let v = r.envelope().values(&e.setting());
    assert_eq!(v[0], 0.0125);
    assert_eq!(e.clamped[0], clamp::MIN);
    assert!(r.envelope().is_safe(&e.setting(), &rd));
    // ISO_t is capped by the rule itself (48600/1.1336 · (1/60)/0.0105 ≫ 3200): not clamped.
    assert_eq!(v[1], 3200.0);
    assert_eq!(e.clamped[1], 0);
}

#[test]
fn any_caller_is_clamped_and_the_reason_reported() {
    let r = camera();
    let env = r.envelope();
    let rd = env.readings_named(&[("lux", 5.0), ("acc", 0.0), ("gyro", 0.0)]).unwrap();
    // Shortest exposure, highest ISO index +100: exposure raised to T_safe(5 lux), ISO clipped to grid.
    let p = Proposal::new(&[0, 118]).unwrap();
    let e = env.enforce(&p, &rd, None);
    assert_eq!(e.clamped[0], clamp::MIN);
    assert_eq!(e.clamped[1], clamp::HARDWARE);
    assert!(env.is_safe(&e.setting(), &rd));
    // Proposals with too few indices are completed and flagged.
    let e = env.enforce(&Proposal::new(&[40]).unwrap(), &rd, None);
    assert_ne!(e.clamped[1] & clamp::HARDWARE, 0);
}

#[test]
fn readings_reject_nan_and_out_of_range_values() {
    let env = camera().envelope().clone();
    let e = env.readings_named(&[("lux", f64::NAN), ("acc", 0.0), ("gyro", 0.0)]).unwrap_err();
    assert!(matches!(e, ReadingError::NotFinite { ref signal, .. } if signal == "lux"), "{e}");
    let e = env.readings_named(&[("lux", -3.0), ("acc", 0.0), ("gyro", 0.0)]).unwrap_err();
    assert!(e.to_string().contains("outside its plausible range"), "{e}");
    let e = env.readings_named(&[("lux", 3.0), ("acc", 0.0)]).unwrap_err();
    assert_eq!(e, ReadingError::Missing("gyro".into()));
    let e = env.readings_named(&[("lux", 3.0), ("acc", 0.0), ("gyro", 0.0), ("temp", 1.0)]).unwrap_err();
    assert_eq!(e, ReadingError::UnknownSignal("temp".into()));
}

#[test]
fn table_3_commands_and_slew_limits_on_the_s25_spec() {
    let r = ati_camera::rule::reflex("s25-camera.toml", S25_CAMERA).unwrap();
    let env = r.envelope();
    let rd = env.readings_named(&[("lux", 150.0), ("acc", 0.2), ("gyro", 0.0)]).unwrap();
    let pan = env.knob_index("gimbal_pan").unwrap();
    let prev = Setting::from_indices(env.defaults().indices()).unwrap();
    // Ask the gimbal for full speed in one step: the slew limit allows 2 grid steps (20 deg/s).
    let mut want: Vec<i32> = prev.indices().iter().map(|i| i32::from(*i)).collect();
    want[pan] = 12;
    let e = env.enforce(&Proposal::new(&want).unwrap(), &rd, Some(&prev));
    assert_eq!(e.clamped[pan], clamp::SLEW);
    assert_eq!(e.setting().get(pan), prev.get(pan) + 2);
    let cmds = camera_commands(env, &e.enforced);
    assert!(matches!(cmds[0], CameraCommand::SetShutter { .. }));
    assert!(cmds.iter().any(|c| matches!(c, CameraCommand::SetGain { db, .. } if *db >= 0.0)));
    assert!(cmds.iter().any(|c| matches!(c, CameraCommand::SetHdr { mode: 0 })));
    assert!(cmds.iter().any(|c| matches!(c, CameraCommand::SetRoi { roi } if roi.w == 1.0)));
    let slew = cmds.iter().find_map(|c| match c {
        CameraCommand::SlewGimbal { pan, .. } => Some(*pan),
        _ => None,
    });
    assert!(close(slew.unwrap(), 20f64.to_radians(), 1e-9));
    // Mount shock over the kinematic limit is a violation (e-stop), reported per signal.
    let shock = env.readings_named(&[("lux", 150.0), ("acc", 130.0), ("gyro", 0.0)]).unwrap();
    let e = env.enforce(&Proposal::from_setting(&prev), &shock, Some(&prev));
    assert_eq!(e.violations, 1 << env.signal_index("acc").unwrap());
}

/// A spec edited by replacing one line, and the key its rejection must name.
fn rejected(from: &str, to: &str) -> ati_core::SpecError {
    assert!(SIM_CAMERA.contains(from), "fixture line not found: {from}");
    let src = SIM_CAMERA.replacen(from, to, 1);
    ati_camera::rule::reflex("bad.toml", &src).expect_err("spec must be rejected")
}

#[test]
fn bad_specs_are_rejected_with_file_and_key() {
    let cases = [
        // T_safe(lux) that rises with light: not monotonic as declared.
        (
            "points = [[0.357097, 0.0333333], [95.225742, 0.000125]]",
            "points = [[0.357097, 0.0333333], [95.225742, 0.04]]",
            "bounds.exposure.min.points[1]",
        ),
        // A log–log map through x = 0.
        (
            "points = [[0.1, 486000.0], [972.0, 50.0]]",
            "points = [[0.0, 486000.0], [972.0, 50.0]]",
            "reflex.iso_def.points[0]",
        ),
        ("interp = \"log_log\"", "interp = \"cubic\"", "interp"),
        ("[knobs.iso]\nunit = \"iso\"", "[knobs.iso]\nunit = \"asa\"", "knobs.iso.unit"),
        ("points = [[1.0, 3200.0]]", "points = [[1.0, 6400.0]]", "bounds.iso.max.points"),
        ("signal = \"lux\"\nunit = \"s\"", "signal = \"luks\"\nunit = \"s\"", "bounds.exposure.min.signal"),
        ("signal = \"lux\"\nunit = \"s\"", "signal = \"lux\"\nunit = \"lux\"", "bounds.exposure.min.unit"),
        (
            "signal = \"acc\"\nunit = \"s\"\ntrend = \"non_increasing\"",
            "signal = \"acc\"\nunit = \"s\"\ntrend = \"non_decreasing\"",
            "reflex.t_safe_acc.trend",
        ),
        ("range = [0.0, 200000.0]", "range = [0.0, -1.0]", "signals.lux.range"),
        ("exp_def_s = 0.0166667", "exp_def_s = -1.0", "reflex.exp_def_s"),
        ("0.0166667, 0.02, 0.025", "0.0166667, 0.025, 0.02", "knobs.exposure.grid"),
        ("knob_order = [\"exposure\", \"iso\"]", "knob_order = [\"exposure\", \"iso\", \"zoom\"]", "knob_order[2]"),
        ("exp_def_s = 0.0166667", "exp_def_s = \"fast\"", "exp_def_s"),
    ];
    for (from, to, key) in cases {
        let e = rejected(from, to);
        assert_eq!(e.file, "bad.toml");
        assert!(e.key.contains(key), "expected key `{key}`, got `{}`: {}", e.key, e.reason);
        assert!(e.to_string().starts_with("bad.toml: key `"), "{e}");
    }
}

#[test]
fn units_are_converted_on_load() {
    // The same floor written in milliseconds gives the same envelope decisions.
    let ms = SIM_CAMERA.replacen(
        "unit = \"s\"\ntrend = \"non_increasing\"\ninterp = \"log_log\"\npoints = [[0.357097, 0.0333333], [95.225742, \
            0.000125]]",
        "unit = \"ms\"\ntrend = \"non_increasing\"\ninterp = \"log_log\"\npoints = [[0.357097, 33.3333], [95.225742, \
            0.125]]",
        1,
    );
    assert_ne!(ms, SIM_CAMERA);
    let a = camera();
    let b = ati_camera::rule::reflex("ms.toml", &ms).unwrap();
    for lux in [0.5, 7.0, 20.0, 99.0, 400.0, 5000.0] {
        let rd = a.envelope().readings_named(&[("lux", lux), ("acc", 0.0), ("gyro", 0.0)]).unwrap();
        let p = Proposal::new(&[0, 0]).unwrap();
        assert_eq!(a.enforce(&p, &rd, None).setting(), b.enforce(&p, &rd, None).setting(), "lux {lux}");
    }
}

mod mic {
    use ati_core::devices::MIC;
    use ati_core::{Proposal, Reflex};

    fn reflex() -> Reflex {
        Reflex::from_toml_str("mic.toml", MIC).expect("mic spec loads")
    }

    fn gain_db(r: &Reflex, s: &ati_core::Setting) -> f64 {
        r.envelope().values(s)[0]
    }

    #[test]
    fn gain_follows_the_speech_level_toward_minus_18_dbfs() {
        let r = reflex();
        let env = r.envelope();
        for (speech, want) in [(-48.0, 30.0), (-18.0, 0.0), (-10.0, -8.0)] {
            let rd = env.readings_named(&[("peak", -40.0), ("noise", -70.0), ("speech", speech)]).expect("readings");
            let e = r.decide(&[], &[], &rd, None);
            assert_eq!(gain_db(&r, &e.setting()), want, "speech {speech} dBFS");
            assert_eq!(env.values(&e.setting())[1], 2.0, "suppression stays at its default");
        }
    }

    #[test]
    fn the_clipping_reflex_cuts_gain_on_the_frame_of_a_bang_and_releases_slowly() {
        let r = reflex();
        let env = r.envelope();
        let quiet = env.readings_named(&[("peak", -40.0), ("noise", -70.0), ("speech", -46.0)]).expect("readings");
        let mut s = r.decide(&[], &[], &quiet, None).setting();
        assert_eq!(gain_db(&r, &s), 28.0);
        // A bang at -3 dBFS: the very next decision keeps the peak under -1 dBFS (gain ≤ +2 dB),
        // although the slew limit alone would allow only a 24-step cut.
        let bang = env.readings_named(&[("peak", -3.0), ("noise", -70.0), ("speech", -46.0)]).expect("readings");
        let e = r.decide(&[], &[], &bang, Some(&s));
        assert!(gain_db(&r, &e.setting()) <= 2.0, "gain {}", gain_db(&r, &e.setting()));
        assert!(e.was_clamped());
        s = e.setting();
        // After the bang the gain climbs back one 2 dB step per decision.
        let e = r.decide(&[], &[], &quiet, Some(&s));
        assert_eq!(gain_db(&r, &e.setting()), gain_db(&r, &s) + 2.0);
        // Any proposal, not only the rule's, is held to the bound.
        let p = Proposal::new(&[24, 0]).expect("indices");
        let e = r.enforce(&p, &bang, Some(&s));
        assert!(gain_db(&r, &e.setting()) <= 2.0);
    }
}
