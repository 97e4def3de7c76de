//! Orientation filters. Each keeps a unit quaternion `q` (body → earth, z up) and updates it from one
//! sample and its own `dt`, so any (and a varying) sample rate works.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// One IMU sample in SI units: gyro rad/s, specific force m/s² (+g up at rest), magnetometer in
/// any unit (only its direction is used).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t_s: f64,
    pub gyro: Vector3<f64>,
    pub acc: Vector3<f64>,
    pub mag: Option<Vector3<f64>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FilterKind {
    /// Gyro integration with a tilt correction toward the accelerometer at `gain` per second.
    Complementary,
    /// Madgwick's gradient-descent filter, β = `gain`.
    Madgwick,
    /// Mahony's explicit complementary filter, Kp = 10·`gain`, Ki fixed.
    Mahony { ki: f64 },
}

impl FilterKind {
    pub fn name(self) -> &'static str {
        match self {
            FilterKind::Complementary => "complementary",
            FilterKind::Madgwick => "madgwick",
            FilterKind::Mahony { .. } => "mahony",
        }
    }
}

/// An orientation filter with one tunable correction gain.
#[derive(Debug, Clone)]
pub struct Filter {
    pub kind: FilterKind,
    gain: f64,
    /// Use the magnetometer when a sample has one (9-axis); Madgwick and Mahony only.
    pub use_mag: bool,
    q: Quaternion<f64>,
    /// Mahony's integral feedback (a gyro-bias estimate), rad/s.
    integral: Vector3<f64>,
    initialised: bool,
    /// The cosine of the last update's tilt innovation (NaN when the accelerometer was unusable);
    /// the angle is taken only when asked for ([`Filter::innovation`]).
    innovation_cos: f64,
}

/// The earth z axis in the body frame for `q` (body → earth): where the accelerometer should point at rest.
#[inline]
pub fn gravity_in_body(q: &Quaternion<f64>) -> Vector3<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Vector3::new(2.0 * (x * z - w * y), 2.0 * (w * x + y * z), w * w - x * x - y * y + z * z)
}

#[inline]
fn normalised(v: &Vector3<f64>) -> Option<Vector3<f64>> {
    let n = v.norm();
    (n.is_finite() && n > 1e-9).then(|| v / n)
}

/// Rotates vector `v` (body) into the earth frame with `q`.
#[inline]
fn to_earth(q: &Quaternion<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    (q * Quaternion::from_imag(*v) * q.conjugate()).imag()
}

impl Filter {
    pub fn new(kind: FilterKind, gain: f64) -> Self {
        Self {
            kind,
            gain,
            use_mag: true,
            q: Quaternion::identity(),
            integral: Vector3::zeros(),
            initialised: false,
            innovation_cos: f64::NAN,
        }
    }

    /// The last update's tilt innovation: the angle between the predicted gravity and the measured
    /// specific force before the correction, rad (NaN when the accelerometer was unusable).
    pub fn innovation(&self) -> f64 {
        self.innovation_cos.clamp(-1.0, 1.0).acos()
    }

    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// Sets the correction gain. Inside the daemon only [`crate::modality`] calls this, with a
    /// value L1 enforced.
    pub fn set_gain(&mut self, gain: f64) {
        if gain.is_finite() && gain >= 0.0 {
            self.gain = gain;
        }
    }

    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_quaternion(self.q)
    }

    /// Starts from the tilt of `acc` (and the heading of `mag`, if used), instead of identity.
    pub fn initialise(&mut self, acc: &Vector3<f64>, mag: Option<&Vector3<f64>>) {
        let Some(a) = normalised(acc) else { return };
        // The rotation taking the measured gravity direction (body) to earth z.
        let mut q = UnitQuaternion::rotation_between(&a, &Vector3::z())
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
        if let (true, Some(m)) = (self.use_mag && self.kind != FilterKind::Complementary, mag) {
            let h = q * m;
            // Heading so that the horizontal field points along earth x (north).
            let yaw = -h.y.atan2(h.x);
            q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * q;
        }
        self.q = *q.quaternion();
        self.initialised = true;
    }

    /// One update. Non-finite inputs leave the state unchanged (and return false).
    pub fn update(&mut self, s: &Sample, dt: f64) -> bool {
        if !(dt.is_finite() && dt > 0.0 && s.gyro.iter().all(|v| v.is_finite()) && s.acc.iter().all(|v| v.is_finite()))
        {
            return false;
        }
        if !self.initialised {
            self.initialise(&s.acc, s.mag.as_ref());
        }
        let a = normalised(&s.acc);
        let m = if self.use_mag {
            s.mag.as_ref().and_then(|m| m.iter().all(|v| v.is_finite()).then(|| normalised(m)).flatten())
        } else {
            None
        };
        let q = self.q;
        let v = gravity_in_body(&q);
        self.innovation_cos = a.map_or(f64::NAN, |a| a.dot(&v));
        let g = s.gyro;
        match self.kind {
            FilterKind::Madgwick => {
                let mut q_dot = 0.5 * q * Quaternion::from_imag(g);
                if let Some(a) = a {
                    let mut grad = madgwick_gravity_gradient(&q, &a);
                    if let Some(m) = m {
                        grad += madgwick_field_gradient(&q, &m);
                    }
                    let n = grad.norm();
                    if n > 1e-12 {
                        q_dot -= self.gain / n * grad;
                    }
                }
                self.q = (q + q_dot * dt).normalize();
            }
            FilterKind::Mahony { ki } => {
                let mut g = g;
                if let Some(a) = a {
                    let mut e = a.cross(&v);
                    if let Some(m) = m {
                        let h = to_earth(&q, &m);
                        let b = Vector3::new((h.x * h.x + h.y * h.y).sqrt(), 0.0, h.z);
                        let w = (q.conjugate() * Quaternion::from_imag(b) * q).imag();
                        e += m.cross(&w);
                    }
                    if ki > 0.0 {
                        self.integral += ki * e * dt;
                    }
                    g += 10.0 * self.gain * e + self.integral;
                }
                self.q = (q + 0.5 * q * Quaternion::from_imag(g) * dt).normalize();
            }
            FilterKind::Complementary => {
                let mut next = (q + 0.5 * q * Quaternion::from_imag(g) * dt).normalize();
                if let Some(a) = a {
                    let v = gravity_in_body(&next);
                    // Rotate the estimate so its gravity moves toward the measurement by 1 − e^(−gain·dt).
                    let axis = v.cross(&a);
                    let angle = a.dot(&v).clamp(-1.0, 1.0).acos() * (1.0 - (-self.gain * dt).exp());
                    if let Some(ax) = normalised(&axis) {
                        let dq = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(ax), -angle);
                        next = (next * dq.quaternion()).normalize();
                    }
                }
                self.q = next;
            }
        }
        true
    }
}

/// Madgwick's objective gradient Jᵀf for gravity: f = Rᵀe_z − a.
#[inline]
fn madgwick_gravity_gradient(q: &Quaternion<f64>, a: &Vector3<f64>) -> Quaternion<f64> {
    let (q0, q1, q2, q3) = (q.w, q.i, q.j, q.k);
    let f = [2.0 * (q1 * q3 - q0 * q2) - a.x, 2.0 * (q0 * q1 + q2 * q3) - a.y, 2.0 * (0.5 - q1 * q1 - q2 * q2) - a.z];
    Quaternion::new(
        -2.0 * q2 * f[0] + 2.0 * q1 * f[1],
        2.0 * q3 * f[0] + 2.0 * q0 * f[1] - 4.0 * q1 * f[2],
        -2.0 * q0 * f[0] + 2.0 * q3 * f[1] - 4.0 * q2 * f[2],
        2.0 * q1 * f[0] + 2.0 * q2 * f[1],
    )
}

/// Madgwick's gradient for the magnetic field, with the reference b = [bx, 0, bz] from the
/// field measured in the earth frame (so only heading, not dip, is corrected).
#[inline]
fn madgwick_field_gradient(q: &Quaternion<f64>, m: &Vector3<f64>) -> Quaternion<f64> {
    let (q0, q1, q2, q3) = (q.w, q.i, q.j, q.k);
    let h = to_earth(q, m);
    let bx = (h.x * h.x + h.y * h.y).sqrt();
    let bz = h.z;
    let f = [
        2.0 * bx * (0.5 - q2 * q2 - q3 * q3) + 2.0 * bz * (q1 * q3 - q0 * q2) - m.x,
        2.0 * bx * (q1 * q2 - q0 * q3) + 2.0 * bz * (q0 * q1 + q2 * q3) - m.y,
        2.0 * bx * (q0 * q2 + q1 * q3) + 2.0 * bz * (0.5 - q1 * q1 - q2 * q2) - m.z,
    ];
    Quaternion::new(
        -2.0 * bz * q2 * f[0] + (-2.0 * bx * q3 + 2.0 * bz * q1) * f[1] + 2.0 * bx * q2 * f[2],
        2.0 * bz * q3 * f[0] + (2.0 * bx * q2 + 2.0 * bz * q0) * f[1] + (2.0 * bx * q3 - 4.0 * bz * q1) * f[2],
        (-4.0 * bx * q2 - 2.0 * bz * q0) * f[0]
            + (2.0 * bx * q1 + 2.0 * bz * q3) * f[1]
            + (2.0 * bx * q0 - 4.0 * bz * q2) * f[2],
        (-4.0 * bx * q3 + 2.0 * bz * q1) * f[0] + (-2.0 * bx * q0 + 2.0 * bz * q2) * f[1] + 2.0 * bx * q1 * f[2],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_in_body_is_the_rotated_earth_z() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let want = q.inverse() * Vector3::z();
        let got = gravity_in_body(q.quaternion());
        assert!((want - got).norm() < 1e-12, "{want} vs {got}");
    }
}
