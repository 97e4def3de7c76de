//! The IMU's no-ground-truth reward: how well the filter's attitude *now* explains gravity as the
//! accelerometer measured it a horizon ago.
//!
//! The one-step innovation (the angle between the gravity the filter predicts and the next
//! accelerometer reading) favours high gains: a filter that copies the accelerometer predicts the
//! next reading well because consecutive readings share the same linear-acceleration error. The
//! hindcast breaks that correlation: every `stride_s` it carries the current attitude back through
//! the bias-corrected gyro samples of the last `horizon_s` and compares the gravity direction it
//! implies then with that moment's accelerometer reading, if the accelerometer read gravity alone
//! (|a| within `trusted_acc` of 1 g). A filter that follows the accelerometer now carries today's
//! accelerometer error into the comparison with an older, independent one; a filter that follows
//! the gyro too long carries its drift. Both show; the score does not need a reference attitude.
//!
//! The horizon (1 s) was chosen from the physics, before any run: long against hand and walking
//! motion (0.5–2 Hz, whose accelerations are what the accelerometer gets wrong) and short against
//! a MEMS gyro's residual drift after bias correction (~0.1 °/s, so ~0.1° over the horizon).

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};

use crate::G;
use crate::filter::gravity_in_body;

/// Settings of the hindcast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HindcastConfig {
    /// How far back the attitude is carried, s.
    pub horizon_s: f64,
    /// How often a hindcast is scored, s.
    pub stride_s: f64,
    /// Accelerometer readings within this of 1 g count as gravity alone, m/s².
    pub trusted_acc: f64,
}

impl Default for HindcastConfig {
    fn default() -> Self {
        Self { horizon_s: 1.0, stride_s: 0.1, trusted_acc: 0.5 }
    }
}

/// One sample as the hindcast keeps it.
#[derive(Debug, Clone, Copy)]
struct Kept {
    t_s: f64,
    /// exp(−ω dt): undoes the step the (bias-corrected) gyro made from the previous sample to this
    /// one; computed once, though every hindcast within two horizons walks over it.
    back: UnitQuaternion<f64>,
    /// The accelerometer's unit direction, if it read gravity alone.
    gravity: Option<Vector3<f64>>,
}

/// The hindcast score, accumulated between [`Hindcast::take`]s.
#[derive(Debug, Clone)]
pub struct Hindcast {
    pub config: HindcastConfig,
    kept: VecDeque<Kept>,
    next_s: f64,
    sum_rad: f64,
    n: u32,
    /// Since [`Hindcast::new`] or [`Hindcast::reset_total`], untouched by [`Hindcast::take_deg`].
    total: (f64, u32),
}

impl Hindcast {
    pub fn new(config: HindcastConfig) -> Self {
        Self { config, kept: VecDeque::new(), next_s: f64::NEG_INFINITY, sum_rad: 0.0, n: 0, total: (0.0, 0) }
    }

    /// Forgets the samples kept (a new recording or a filter restart); the score so far stays.
    pub fn restart(&mut self) {
        self.kept.clear();
        self.next_s = f64::NEG_INFINITY;
    }

    /// One sample after the filter's update: `q` the filter's attitude at `t_s`, `gyro` the
    /// bias-corrected rate that carried it from the previous sample over `dt` (None: the filter
    /// was (re)initialised here, nothing before it connects).
    pub fn observe(
        &mut self,
        t_s: f64,
        q: &UnitQuaternion<f64>,
        gyro: &Vector3<f64>,
        dt: Option<f64>,
        acc: &Vector3<f64>,
    ) {
        let norm = acc.norm();
        let gravity = (norm.is_finite() && (norm - G).abs() < self.config.trusted_acc).then(|| acc / norm);
        match dt {
            Some(dt) if dt > 0.0 && dt.is_finite() && gyro.iter().all(|v| v.is_finite()) => {
                self.kept.push_back(Kept { t_s, back: UnitQuaternion::from_scaled_axis(-gyro * dt), gravity })
            }
            _ => {
                self.restart();
                self.kept.push_back(Kept { t_s, back: UnitQuaternion::identity(), gravity });
            }
        }
        // Keep what the longest walk back can reach: the horizon, and as much again to find a
        // sample where the accelerometer read gravity alone.
        while self.kept.front().is_some_and(|k| t_s - k.t_s > 2.0 * self.config.horizon_s) {
            self.kept.pop_front();
        }
        if t_s < self.next_s || self.kept.front().is_none_or(|k| t_s - k.t_s < self.config.horizon_s) {
            return;
        }
        self.next_s = t_s + self.config.stride_s;
        if let Some(angle) = self.hindcast(q) {
            self.sum_rad += angle;
            self.n += 1;
            self.total.0 += angle;
            self.total.1 += 1;
        }
    }

    /// Carries `q` back sample by sample to the first trusted reading at least a horizon old;
    /// the angle between the gravity it implies there and the reading.
    fn hindcast(&self, q: &UnitQuaternion<f64>) -> Option<f64> {
        let now = self.kept.back()?.t_s;
        let mut q = *q;
        // q(t − dt) = q(t) · exp(−ω dt): undo the step that sample's rate made.
        for k in self.kept.iter().rev() {
            if now - k.t_s >= self.config.horizon_s
                && let Some(a) = k.gravity
            {
                return Some(a.dot(&gravity_in_body(q.quaternion())).clamp(-1.0, 1.0).acos());
            }
            q *= k.back;
        }
        None
    }

    /// The mean hindcast error since the last call, degrees, if one was scored.
    pub fn take_deg(&mut self) -> Option<f64> {
        let r = (self.n > 0).then(|| (self.sum_rad / f64::from(self.n)).to_degrees());
        self.sum_rad = 0.0;
        self.n = 0;
        r
    }

    /// The mean hindcast error over everything observed since [`Hindcast::new`] or the last
    /// [`Hindcast::reset_total`], degrees (what a whole run scored).
    pub fn total_deg(&self) -> Option<f64> {
        (self.total.1 > 0).then(|| (self.total.0 / f64::from(self.total.1)).to_degrees())
    }

    pub fn reset_total(&mut self) {
        self.total = (0.0, 0);
    }
}

/// The reward for a mean hindcast error: 1 / (1 + degrees).
pub fn reward(error_deg: f64) -> f64 {
    1.0 / (1.0 + error_deg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gravity_reading(q: &UnitQuaternion<f64>) -> Vector3<f64> {
        gravity_in_body(q.quaternion()) * G
    }

    /// A body turning at a constant rate about x; the accelerometer reads gravity exactly.
    fn run(h: &mut Hindcast, tilt_error_deg: f64, seconds: f64) {
        let rate = Vector3::new(0.5, 0.0, 0.0);
        let dt = 0.01;
        let err = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_error_deg.to_radians());
        let mut truth = UnitQuaternion::identity();
        let steps = (seconds / dt) as usize;
        for i in 0..steps {
            let t = i as f64 * dt;
            if i > 0 {
                truth *= UnitQuaternion::from_scaled_axis(rate * dt);
            }
            // The filter's estimate is off by a fixed tilt about earth y.
            let est = err * truth;
            h.observe(t, &est, &rate, (i > 0).then_some(dt), &gravity_reading(&truth));
        }
    }

    #[test]
    fn a_true_attitude_scores_zero_and_a_tilted_one_its_tilt() {
        let mut h = Hindcast::new(HindcastConfig::default());
        run(&mut h, 0.0, 5.0);
        let zero = h.take_deg().unwrap();
        assert!(zero < 1e-4, "{zero}");
        run(&mut h, 3.0, 5.0);
        let three = h.take_deg().unwrap();
        assert!((three - 3.0).abs() < 1e-4, "{three}");
        // Taking the score resets it.
        assert!(h.take_deg().is_none());
    }

    #[test]
    fn the_walk_back_undoes_the_filters_own_gyro_steps() {
        // A filter with no correction integrates the gyro alone: carried back through the same
        // rates, its final attitude must return to where it started.
        let mut f = crate::Filter::new(crate::FilterKind::Madgwick, 0.0);
        f.use_mag = false;
        let start = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5);
        let acc = gravity_reading(&start);
        f.initialise(&acc, None);
        let q0 = f.quaternion();
        let mut h = Hindcast::new(HindcastConfig { horizon_s: 1.0, stride_s: 10.0, trusted_acc: 0.5 });
        h.observe(0.0, &q0, &Vector3::zeros(), None, &acc);
        let dt = 0.01;
        for i in 1..=100 {
            let t = i as f64 * dt;
            let gyro = Vector3::new(0.8 * t.sin(), -0.5, 1.2 * t.cos());
            let s = crate::Sample { t_s: t, acc: Vector3::new(0.0, 0.0, 3.0 * G), gyro, mag: None };
            assert!(f.update(&s, dt));
            h.observe(t, &f.quaternion(), &gyro, Some(dt), &s.acc);
        }
        // Only the first reading was trusted (the others read 3 g), one horizon back.
        let back = h.take_deg().expect("one hindcast");
        assert!(
            back < 0.05,
            "carried back {back}° off the start (the filter itself turned {:.1}°)",
            q0.angle_to(&f.quaternion()).to_degrees()
        );
    }

    #[test]
    fn nothing_is_scored_before_a_horizon_or_without_a_trusted_reading() {
        let mut h = Hindcast::new(HindcastConfig::default());
        run(&mut h, 0.0, 0.9);
        assert!(h.take_deg().is_none());
        let mut h = Hindcast::new(HindcastConfig::default());
        for i in 0..500 {
            let t = i as f64 * 0.01;
            h.observe(
                t,
                &UnitQuaternion::identity(),
                &Vector3::zeros(),
                (i > 0).then_some(0.01),
                &Vector3::new(0.0, 0.0, 2.0 * G),
            );
        }
        assert!(h.take_deg().is_none());
    }

    #[test]
    fn a_gap_or_a_non_finite_rate_restarts_the_walk() {
        let mut h = Hindcast::new(HindcastConfig::default());
        run(&mut h, 0.0, 2.0);
        assert!(h.take_deg().is_some());
        h.observe(
            10.0,
            &UnitQuaternion::identity(),
            &Vector3::new(f64::NAN, 0.0, 0.0),
            Some(0.01),
            &Vector3::new(0.0, 0.0, G),
        );
        h.observe(10.01, &UnitQuaternion::identity(), &Vector3::zeros(), Some(0.01), &Vector3::new(0.0, 0.0, G));
        assert!(h.take_deg().is_none(), "the walk back must not cross the restart");
    }
}
