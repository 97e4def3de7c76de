//! Device specs shipped with ATI, embedded so the daemon runs with no file.

/// The simulated phone camera (the daemon's default modality).
pub const SIM_CAMERA: &str = include_str!("../devices/sim-camera.toml");
/// The Galaxy S25 main camera with all Table 3 knobs (shutter, gain, HDR, ROI, gimbal).
pub const S25_CAMERA: &str = include_str!("../devices/s25-camera.toml");

/// An IMU feeding an orientation filter whose gain L2 tunes per motion state.
pub const IMU: &str = include_str!("../devices/imu.toml");

/// A 16 kHz microphone whose digital gain and noise suppression L1/L2 set (the smart cochlea).
pub const MIC: &str = include_str!("../devices/mic.toml");

/// `(name, spec)` of every embedded device.
pub const ALL: &[(&str, &str)] = &[("sim-camera", SIM_CAMERA), ("s25-camera", S25_CAMERA), ("imu", IMU), ("mic", MIC)];
