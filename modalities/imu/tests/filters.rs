//! Filters, bias estimation and L1 on synthetic inputs with known answers.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use ati_core::Reflex;
use ati_core::calibration::Strategy;
use ati_core::devices::IMU;
use ati_core::rng::Rng;
use ati_imu::error::tilt;
use ati_imu::modality::ImuLoop;
use ati_imu::{Filter, FilterKind, G, Sample};
use nalgebra::{UnitQuaternion, Vector3};

/// The accelerometer of a device held still at orientation `q` (body → earth).
fn still_acc(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    q.inverse() * Vector3::new(0.0, 0.0, G)
}

const KINDS: [FilterKind; 3] = [FilterKind::Complementary, FilterKind::Madgwick, FilterKind::Mahony { ki: 0.05 }];

#[test]
fn every_filter_converges_to_a_known_static_tilt() {
    // 25° of roll and -10° of pitch; the filter starts level (identity) and must find the tilt.
    let truth = UnitQuaternion::from_euler_angles(25f64.to_radians(), -10f64.to_radians(), 0.0);
    let mut rng = Rng::seed(3);
    // Gains for a few seconds' time constant (Madgwick's normalised step chatters at β·dt per sample).
    for (kind, gain) in KINDS.into_iter().zip([1.0, 0.1, 0.1]) {
        for rate in [50.0, 200.0, 1000.0] {
            let mut f = Filter::new(kind, gain);
            f.initialise(&Vector3::new(0.0, 0.0, G), None);
            assert!(tilt(&f.quaternion(), &truth).to_degrees() > 25.0);
            let dt = 1.0 / rate;
            for i in 0..(60.0 * rate) as usize {
                let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal());
                let s = Sample {
                    t_s: i as f64 * dt,
                    gyro: 0.002 * noise,
                    acc: still_acc(&truth) + 0.05 * noise,
                    mag: None,
                };
                assert!(f.update(&s, dt));
            }
            let e = tilt(&f.quaternion(), &truth).to_degrees();
            assert!(e < 0.5, "{} at {rate} Hz: tilt error {e:.3}°", kind.name());
        }
    }
}

#[test]
fn nine_axis_filters_find_the_heading_from_the_magnetometer() {
    let truth = UnitQuaternion::from_euler_angles(0.2, 0.1, 1.0);
    let field_earth = Vector3::new(20.0, 0.0, -40.0); // µT: north and down
    for kind in [FilterKind::Madgwick, FilterKind::Mahony { ki: 0.0 }] {
        let mut f = Filter::new(kind, 0.3);
        f.initialise(&Vector3::new(0.0, 0.0, G), Some(&Vector3::new(20.0, 0.0, -40.0)));
        for i in 0..4000 {
            let s = Sample {
                t_s: i as f64 * 0.005,
                gyro: Vector3::zeros(),
                acc: still_acc(&truth),
                mag: Some(truth.inverse() * field_earth),
            };
            f.update(&s, 0.005);
        }
        let err = f.quaternion().angle_to(&truth).to_degrees();
        assert!(err < 1.0, "{}: orientation error {err:.2}°", kind.name());
    }
}

#[test]
fn a_constant_gyro_bias_is_recovered_at_rest() {
    let bias = Vector3::new(0.012, -0.007, 0.02); // rad/s, 0.4–1.1 deg/s: a typical MEMS offset
    let mut b = ati_imu::bias::GyroBias::new(Default::default());
    let mut rng = Rng::seed(9);
    let dt = 1.0 / 200.0;
    for i in 0..(30.0 / dt) as usize {
        let g = bias + 0.003 * Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let a = Vector3::new(0.0, 0.0, G) + 0.02 * Vector3::new(rng.normal(), rng.normal(), rng.normal());
        b.observe(i as f64 * dt, &g, &a);
    }
    let err = (b.bias() - bias).norm();
    assert!(err < 5e-4, "bias error {err:.2e} rad/s (tolerance 5e-4 rad/s = 0.03 deg/s)");
    assert!(b.at_rest() && b.rest_blocks() > 100);
    // Motion is not taken for a bias: a turn at 1 rad/s leaves the estimate alone.
    let before = b.bias();
    for i in 0..400 {
        let t = 30.0 + i as f64 * dt;
        let g = Vector3::new(0.0, 0.0, 1.0 + 0.3 * (t * 7.0).sin());
        b.observe(t, &g, &Vector3::new(0.0, 0.0, G));
    }
    assert!((b.bias() - before).norm() < 1e-12, "moved to {}", b.bias());
}

fn imu_loop() -> ImuLoop {
    let r = Reflex::from_toml_str("imu.toml", IMU).unwrap();
    ImuLoop::new(
        "imu.toml",
        r,
        FilterKind::Madgwick,
        &ati_runtime::LoopConfig {
            strategy: Strategy::default(),
            seed: 1,
            mode: ati_core::calibration::Mode::Learn,
            consolidation: Default::default(),
        },
    )
    .unwrap()
}

#[test]
fn the_estop_fires_on_the_first_sample_over_a_kinematic_limit() {
    let mut l = imu_loop();
    let dt = 0.005;
    let mut estops = Vec::new();
    for i in 0..400u64 {
        // A crash at sample 250: 20 g of linear acceleration for 5 samples, then a 40 rad/s spin.
        let acc = if (250..255).contains(&i) { Vector3::new(20.0 * G, 0.0, G) } else { Vector3::new(0.0, 0.0, G) };
        let gyro = if (300..302).contains(&i) { Vector3::new(0.0, 0.0, 34.0) } else { Vector3::zeros() };
        let s = l.push(&Sample { t_s: i as f64 * dt, gyro, acc, mag: None });
        if let Some(e) = s.estop {
            estops.push(e);
        }
    }
    assert_eq!(estops.len(), 2, "{estops:?}");
    assert_eq!(estops[0].sample, 250);
    assert_eq!(estops[0].over[0].0, "acc");
    assert_eq!(estops[1].sample, 300);
    assert_eq!(estops[1].over[0].0, "gyro");
    // Just under the limits: no e-stop.
    let mut l = imu_loop();
    for i in 0..100u64 {
        let s = l.push(&Sample {
            t_s: i as f64 * dt,
            gyro: Vector3::new(0.0, 0.0, 33.0),
            acc: Vector3::new(0.0, 0.0, G + 146.0),
            mag: None,
        });
        assert!(s.estop.is_none());
    }
}

#[test]
fn bad_samples_are_counted_and_never_reach_the_filter() {
    let mut l = imu_loop();
    let level = Sample { t_s: 0.0, gyro: Vector3::zeros(), acc: Vector3::new(0.0, 0.0, G), mag: None };
    l.push(&level);
    let q0 = l.front.device.filter.quaternion();
    let s = l.push(&Sample { t_s: 0.005, gyro: Vector3::new(f64::NAN, 0.0, 0.0), ..level });
    assert!(s.fault.is_some());
    assert_eq!(l.reading_faults, 1);
    assert_eq!(l.front.device.filter.quaternion(), q0);
}

#[test]
fn l2_reports_the_motion_context_and_keeps_the_gain_in_the_envelope() {
    let mut l = imu_loop();
    let env_grid: Vec<f64> = l.control.reflex.envelope().knobs()[0].grid.values().to_vec();
    let mut rng = Rng::seed(4);
    let dt = 0.01;
    let mut episodes = 0;
    let mut motions = std::collections::BTreeSet::new();
    for i in 0..6000 {
        let t = i as f64 * dt;
        // Alternating still and shaking every 5 s.
        let shake = (t / 5.0) as u64 % 2 == 1;
        let amp = if shake { 4.0 } else { 0.02 };
        let acc = Vector3::new(amp * rng.normal(), amp * rng.normal(), G + amp * rng.normal());
        let gyro = if shake { Vector3::new(1.5 * rng.normal(), 1.5 * rng.normal(), 0.5) } else { Vector3::zeros() };
        let s = l.push(&Sample { t_s: t, gyro, acc, mag: None });
        motions.insert(s.motion);
        if let Some(e) = s.episode {
            episodes += 1;
            assert!(env_grid.contains(&e.gain), "gain {} is on the envelope's grid", e.gain);
            assert!(e.reward.is_none_or(|r| (0.0..=1.0).contains(&r)));
        }
    }
    assert!(episodes >= 55, "{episodes} one-second episodes");
    assert!(motions.contains(&0) && motions.iter().any(|m| *m >= 3), "{motions:?}");
}

/// A device held still while it sways sideways from rest (0.7 and 0.45 Hz, 1.5 m/s²: the magnitude stays
/// within 0.5 m/s² of 1 g, so every reading passes as gravity alone, tilted by up to ~9°), through
/// the loop's own front end at a fixed gain: (true tilt RMS, one-step innovation, hindcast), degrees.
fn swaying(gain: f64) -> (f64, f64, f64) {
    let r = Reflex::from_toml_str("imu.toml", IMU).unwrap();
    let mut front = ati_imu::modality::ImuFrontEnd::new("imu.toml", &r, FilterKind::Madgwick).unwrap();
    front.device.filter = Filter::new(FilterKind::Madgwick, gain);
    front.device.filter.use_mag = false;
    let mut rng = Rng::seed(9);
    let (rate, secs) = (200.0, 60.0);
    let (mut tilt2, mut n, mut inn, mut inn_n) = (0.0, 0u32, 0.0, 0u32);
    for i in 0..(rate * secs) as usize {
        let t = i as f64 / rate;
        let sway = Vector3::new(
            1.5 * (2.0 * std::f64::consts::PI * 0.7 * t).sin(),
            1.5 * (2.0 * std::f64::consts::PI * 0.45 * t).sin(),
            0.0,
        );
        let gyro = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.002;
        front.step(&Sample { t_s: t, gyro, acc: Vector3::new(0.0, 0.0, G) + sway, mag: None });
        if t > 5.0 {
            tilt2 += tilt(&front.device.filter.quaternion(), &UnitQuaternion::identity()).to_degrees().powi(2);
            n += 1;
            let x = front.device.filter.innovation();
            if x.is_finite() {
                inn += x.to_degrees();
                inn_n += 1;
            }
        }
    }
    let hindcast = front.hindcast.total_deg().unwrap();
    ((tilt2 / f64::from(n)).sqrt(), inn / f64::from(inn_n), hindcast)
}

#[test]
fn the_hindcast_ranks_gains_by_their_true_error_where_the_one_step_innovation_inverts_them() {
    // Still and swaying, the gyro is right and the accelerometer wrong: the lower the gain, the
    // smaller the true error. The one-step innovation rewards copying the accelerometer (high
    // gain); the hindcast must not.
    let runs: Vec<(f64, (f64, f64, f64))> = [0.005, 0.03, 0.3].into_iter().map(|g| (g, swaying(g))).collect();
    for w in runs.windows(2) {
        let ((g0, (e0, i0, h0)), (g1, (e1, i1, h1))) = (w[0], w[1]);
        assert!(e0 < e1, "true tilt error should grow with the gain: β {g0} {e0:.2}°, β {g1} {e1:.2}°");
        assert!(
            i0 > i1,
            "the one-step innovation should fall with the gain (why it was replaced): β {g0} {i0:.2}°, β {g1} {i1:.2}°"
        );
        assert!(h0 < h1, "the hindcast should grow with the true error: β {g0} {h0:.2}°, β {g1} {h1:.2}° ({runs:?})");
    }
}
