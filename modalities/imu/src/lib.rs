//! # ati-imu — the proprioceptive modality (§6.1)
//!
//! - [`filter`]: orientation filters on `nalgebra` quaternions — Madgwick (β), Mahony (Kp, Ki) and a
//!   complementary filter as the plain baseline; 6-axis, and 9-axis where a magnetometer exists;
//!   any sample rate (each update takes its own `dt`).
//! - [`bias`]: rest detection and online gyro-bias estimation.
//! - [`modality`]: the closed loop — L1's kinematic-limit e-stop on the first sample over a bound,
//!   the motion context the camera's L1/L2 consume, and L2 choosing the filter gain per motion
//!   context from a reward that needs no ground truth. The gain reaches the filter only as an
//!   L1-[`Enforced`](ati_core::Enforced) setting.
//! - [`reward`]: that reward — the current attitude carried back a horizon by the gyro and compared
//!   with the accelerometer then (a hindcast), which, unlike the one-step innovation, does not
//!   favour a filter for copying the accelerometer.
//! - [`recording`]: loaders for real recordings (x-IMU, NGIMU, EuRoC), each format's units, axis
//!   order and quaternion convention handled explicitly; malformed rows are rejected with the line.
//! - [`error`]: tilt and heading error against reference quaternions.
//!
//! Conventions: a quaternion maps body to earth (`v_earth = q · v_body · q⁻¹`), earth z is up, and
//! the accelerometer reads specific force (+g along earth z at rest), in m/s²; gyro in rad/s.

pub mod backend;
pub mod bias;
pub mod error;
pub mod filter;
pub mod modality;
pub mod recording;
pub mod reward;

pub use filter::{Filter, FilterKind, Sample};

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;
