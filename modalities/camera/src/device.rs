//! The camera as a sensor backend sees it: it accepts only [`Enforced`] settings, from the
//! envelopes it was built with, and exposes the capture they set. The simulated camera renders
//! with that capture; the phone backend (`ati-phone`) sends it to the phone.

use ati_core::{Enforced, Envelope, SensorControl};

use crate::sensor::Capture;

#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error("setting enforced by an unknown envelope {0:016x}")]
    UnknownEnvelope(u64),
    #[error("envelope `{0}` has no `exposure` or `iso` knob")]
    MissingKnob(String),
}

struct Accepted {
    id: u64,
    exposure: Vec<f64>,
    iso: Vec<f64>,
    exposure_knob: usize,
    iso_knob: usize,
}

pub struct SimCamera {
    accepted: Vec<Accepted>,
    current: Capture,
}

impl SimCamera {
    /// A camera that takes settings enforced by any of `envelopes`.
    pub fn new(envelopes: &[&Envelope]) -> Result<Self, DeviceError> {
        let mut accepted = Vec::new();
        for e in envelopes {
            let (Some(ek), Some(ik)) = (e.knob_index("exposure"), e.knob_index("iso")) else {
                return Err(DeviceError::MissingKnob(e.device().to_string()));
            };
            accepted.push(Accepted {
                id: e.id(),
                exposure: e.knobs()[ek].grid.values().to_vec(),
                iso: e.knobs()[ik].grid.values().to_vec(),
                exposure_knob: ek,
                iso_knob: ik,
            });
        }
        Ok(Self { accepted, current: Capture { exposure_s: 1.0 / 60.0, iso: 100.0 } })
    }

    pub fn capture(&self) -> Capture {
        self.current
    }
}

impl SensorControl for SimCamera {
    type Error = DeviceError;

    fn apply(&mut self, setting: Enforced) -> Result<(), DeviceError> {
        let a = self
            .accepted
            .iter()
            .find(|a| a.id == setting.envelope_id())
            .ok_or(DeviceError::UnknownEnvelope(setting.envelope_id()))?;
        let s = setting.setting();
        let pick = |v: &[f64], i: u16| v[usize::from(i).min(v.len() - 1)];
        self.current =
            Capture { exposure_s: pick(&a.exposure, s.get(a.exposure_knob)), iso: pick(&a.iso, s.get(a.iso_knob)) };
        Ok(())
    }
}
