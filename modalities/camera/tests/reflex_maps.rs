//! Every point of the camera specs' L1 maps follows from its documented formula
//! (`ati_camera::reflex_maps`): the loaded rule's targets equal the formula's across light and
//! motion, between the breakpoints as well as on them.

use ati_camera::reflex_maps::MapConstants;
use ati_camera::rule::CameraExposure;
use ati_core::devices::{S25_CAMERA, SIM_CAMERA};

fn close(a: f64, b: f64, what: &str) {
    assert!((a / b - 1.0).abs() < 2e-5, "{what}: spec {a} vs formula {b}");
}

#[test]
fn camera_maps_follow_their_formulas() {
    let c = MapConstants::SIM_CAMERA;
    for (file, src) in [("sim-camera.toml", SIM_CAMERA), ("s25-camera.toml", S25_CAMERA)] {
        let reflex = ati_camera::rule::reflex(file, src).unwrap();
        let Some(rule) = reflex.rule().get::<CameraExposure>() else { panic!("{file}: not the camera rule") };
        let env = reflex.envelope();
        let mut n = 0;
        for lux in [0.1, 0.36, 1.0, 3.3, 10.0, 42.0, 95.0, 150.0, 600.0, 5000.0] {
            for gyro in [0.0, 0.05, 0.15, 0.6, 2.1, 7.0, 24.0, 30.0] {
                for acc in [0.0, 1.0, 2.4, 7.0, 20.0, 90.0, 159.0] {
                    let r = env.readings_named(&[("lux", lux), ("acc", acc), ("gyro", gyro)]).unwrap();
                    let t = rule.targets(&r);
                    let exposure =
                        c.t_safe_acc(acc.max(1e-9)).min(c.t_safe_gyro(gyro.max(1e-9))).max(c.t_safe_lux(lux));
                    let iso =
                        (c.iso_def(lux.max(0.1)).min(c.iso_def(0.1)) * c.exp_def_s / exposure).min(c.iso_cap(lux));
                    let at = format!("{file} at {lux} lux, {acc} m/s², {gyro} rad/s");
                    close(t.exposure_s, exposure, &format!("exposure {at}"));
                    close(t.iso, iso, &format!("ISO {at}"));
                    n += 1;
                }
            }
        }
        assert_eq!(n, 560);
    }
}

#[test]
fn the_derived_numbers_are_the_documented_ones() {
    let c = MapConstants::SIM_CAMERA;
    // The table in docs/design/l1-l2.md: N, f_px, the SNR floor, and the maps at the track's readings.
    assert!((c.model.pixels_per_output(320, 240, 1.0) - 162.5625).abs() < 1e-9);
    assert!((c.model.focal_px(320) - 212.327).abs() < 1e-3);
    assert!((c.snr_floor_electrons() - 1.9076).abs() < 1e-4);
    assert!((c.t_safe_gyro(2.1) * 1e3 - 1.442).abs() < 1e-3);
    assert!((c.t_safe_lux(10.0) * 1e3 - 1.190).abs() < 1e-3);
    assert_eq!(c.t_safe_acc(2.4), c.frame_s, "the track's acceleration never binds");
    assert!((c.iso_def(10.0) - 4860.0).abs() < 1e-9 && (c.iso_def(150.0) - 324.0).abs() < 1e-9);
    // The blur budget: mid-grey at 2.1 rad/s and ISO 3200 gets 1.442 ms, which smears the nearest
    // object over exactly one analysis pixel.
    let rate = 2.1 * c.model.focal_px(320) * (1.0 + 0.5 / 0.9);
    assert!((rate * c.t_safe_gyro(2.1) - 1.0).abs() < 1e-12);
}
