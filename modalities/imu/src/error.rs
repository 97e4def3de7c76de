//! Orientation error against a reference: tilt (the angle between the two gravity directions in
//! the body frame, independent of heading) and heading (yaw difference about earth z, after
//! removing a constant offset between the two earth frames).

use nalgebra::{UnitQuaternion, Vector3};

use crate::filter::gravity_in_body;

/// Tilt error between two body→earth orientations, rad.
pub fn tilt(est: &UnitQuaternion<f64>, reference: &UnitQuaternion<f64>) -> f64 {
    let a = gravity_in_body(est.quaternion());
    let b = gravity_in_body(reference.quaternion());
    (a.dot(&b) / (a.norm() * b.norm())).clamp(-1.0, 1.0).acos()
}

/// Heading of the body x axis projected on the earth's horizontal plane, rad.
pub fn heading(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

/// Wraps an angle to (−π, π].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI { w + t } else { w }
}

/// The circular mean of angles, rad.
pub fn circular_mean(angles: &[f64]) -> f64 {
    let (s, c) = angles.iter().fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    s.atan2(c)
}

/// Summary statistics of errors in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stats {
    pub rmse_deg: f64,
    pub mean_deg: f64,
    pub p95_deg: f64,
    pub n: usize,
}

pub fn stats(errors_rad: &[f64]) -> Stats {
    if errors_rad.is_empty() {
        return Stats::default();
    }
    let deg: Vec<f64> = errors_rad.iter().map(|e| e.to_degrees().abs()).collect();
    let n = deg.len();
    let mut sorted = deg.clone();
    sorted.sort_by(f64::total_cmp);
    Stats {
        rmse_deg: (deg.iter().map(|d| d * d).sum::<f64>() / n as f64).sqrt(),
        mean_deg: deg.iter().sum::<f64>() / n as f64,
        p95_deg: sorted[((n - 1) as f64 * 0.95).round() as usize],
        n,
    }
}
