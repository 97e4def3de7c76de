//! The sensor-control interface (L1/L2 → sensor). A backend implements [`SensorControl`], whose only
//! input is an [`Enforced`] setting: a value only [`crate::envelope::Envelope::enforce`] can build and
//! that the backend consumes. So nothing reaches hardware except through L1.
//!
//! ```compile_fail
//! // A setting cannot be forged outside L1: `Enforced` has private fields and no constructor.
//! let e = ati_core::Enforced { setting: ati_core::Setting::zeros(2), envelope: 0 };
//! ```
//!
//! ```compile_fail
//! // Nor can a caller hand the gate bounds of other readings: only `Envelope::enforce` is public.
//! fn f(env: &ati_core::Envelope, p: &ati_core::Proposal, r: &ati_core::Readings, other: &ati_core::Readings) {
//!     let _ = env.enforce_within(p, &env.bounds_at(other), r, None);
//! }
//! ```

use serde::{Deserialize, Serialize};

use crate::envelope::{Enforced, Envelope};

/// A sensor backend: a simulator, a phone over adb, a sound card, an IMU driver.
pub trait SensorControl {
    type Error: std::error::Error + Send + Sync + 'static;
    /// Applies an L1-enforced setting.
    fn apply(&mut self, setting: Enforced) -> Result<(), Self::Error>;
}

/// A centred region of interest, as fractions of the frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoiBox {
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

/// The camera primitives of the paper's Table 3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum CameraCommand {
    /// `set_shutter(step)`: exposure as a step of the shutter grid, with its duration.
    SetShutter { step: u16, seconds: f64 },
    /// `set_gain(dB)`: analog gain relative to the base ISO (the grid's lowest).
    SetGain { db: f64, iso: f64 },
    /// `set_hdr(mode)`: bracketing mode index.
    SetHdr { mode: u16 },
    /// `set_roi(box)`.
    SetRoi { roi: RoiBox },
    /// `slew_gimbal(Δp, Δt)`: pan and tilt rates, rad/s.
    SlewGimbal { pan: f64, tilt: f64 },
}

/// Translates an enforced camera setting into Table 3 commands, by knob name: `exposure`, `iso`,
/// `hdr`, `roi` (a centred crop fraction), `gimbal_pan`, `gimbal_tilt`. Unknown knobs are skipped.
pub fn camera_commands(env: &Envelope, e: &Enforced) -> Vec<CameraCommand> {
    let s = e.setting();
    let mut out = Vec::new();
    let (mut pan, mut tilt, mut gimbal) = (0.0, 0.0, false);
    for (k, knob) in env.knobs().iter().enumerate() {
        let step = s.get(k);
        let v = knob.grid.value(step);
        match knob.name.as_str() {
            "exposure" => out.push(CameraCommand::SetShutter { step, seconds: v }),
            "iso" => out.push(CameraCommand::SetGain { db: 20.0 * (v / knob.grid.min()).log10(), iso: v }),
            "hdr" => out.push(CameraCommand::SetHdr { mode: step }),
            "roi" => {
                let f = v.clamp(0.0, 1.0);
                out.push(CameraCommand::SetRoi { roi: RoiBox { x: (1.0 - f) / 2.0, y: (1.0 - f) / 2.0, w: f, h: f } });
            }
            "gimbal_pan" => (pan, gimbal) = (v, true),
            "gimbal_tilt" => (tilt, gimbal) = (v, true),
            _ => {}
        }
    }
    if gimbal {
        out.push(CameraCommand::SlewGimbal { pan, tilt });
    }
    out
}
