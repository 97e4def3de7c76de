//! L2's arms: local offsets in grid steps on some knobs around L1's baseline (camera: {−1,0,+1}² on
//! ISO and exposure indices = 9 arms).

use serde::Deserialize;

use crate::envelope::Envelope;
use crate::error::SpecError;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    pub knobs: Vec<String>,
    pub offsets: Vec<i8>,
}

/// The Cartesian product of `offsets` over `knobs`, the first knob varying slowest.
#[derive(Debug, Clone, PartialEq)]
pub struct Arms {
    knob_names: Vec<String>,
    knobs: Vec<usize>,
    deltas: Vec<i8>,
    zero: u16,
    len: u16,
}

impl Arms {
    pub fn from_spec(file: &str, env: &Envelope, spec: &ArmSpec) -> Result<Self, SpecError> {
        if spec.knobs.is_empty() {
            return Err(SpecError::new(file, "calibration.arms.knobs", "needs at least one knob"));
        }
        let mut knobs = Vec::new();
        for (i, k) in spec.knobs.iter().enumerate() {
            let ki = env.knob_index(k).ok_or_else(|| {
                SpecError::new(file, format!("calibration.arms.knobs[{i}]"), format!("unknown knob `{k}`"))
            })?;
            if knobs.contains(&ki) {
                return Err(SpecError::new(
                    file,
                    format!("calibration.arms.knobs[{i}]"),
                    format!("knob `{k}` listed twice"),
                ));
            }
            knobs.push(ki);
        }
        let o = &spec.offsets;
        if o.is_empty() || o.windows(2).any(|w| w[1] <= w[0]) || !o.contains(&0) {
            return Err(SpecError::new(
                file,
                "calibration.arms.offsets",
                "offsets must be strictly increasing and include 0",
            ));
        }
        let len = o.len().pow(knobs.len() as u32);
        if len > 1024 {
            return Err(SpecError::new(file, "calibration.arms", format!("{len} arms; at most 1024")));
        }
        let mut deltas = Vec::with_capacity(len * knobs.len());
        for a in 0..len {
            let mut rest = a;
            let mut arm = vec![0i8; knobs.len()];
            for slot in arm.iter_mut().rev() {
                *slot = o[rest % o.len()];
                rest /= o.len();
            }
            deltas.extend_from_slice(&arm);
        }
        let zero =
            (0..len).find(|a| deltas[a * knobs.len()..(a + 1) * knobs.len()].iter().all(|d| *d == 0)).unwrap_or(0);
        Ok(Self { knob_names: spec.knobs.clone(), knobs, deltas, zero: zero as u16, len: len as u16 })
    }

    pub fn len(&self) -> usize {
        usize::from(self.len)
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The knobs the offsets apply to (indices into the envelope's knobs).
    #[inline]
    pub fn knobs(&self) -> &[usize] {
        &self.knobs
    }
    pub fn knob_names(&self) -> &[String] {
        &self.knob_names
    }
    /// The offsets of arm `a`, one per knob.
    #[inline]
    pub fn offsets(&self, a: u16) -> &[i8] {
        let n = self.knobs.len();
        let a = usize::from(a.min(self.len - 1));
        &self.deltas[a * n..(a + 1) * n]
    }
    /// The arm with exactly these offsets (one per knob), if there is one.
    pub fn arm_of(&self, offsets: &[i8]) -> Option<u16> {
        let n = self.knobs.len();
        if offsets.len() != n {
            return None;
        }
        self.deltas.chunks_exact(n).position(|d| d == offsets).map(|a| a as u16)
    }
    /// The arm that leaves L1's baseline unchanged.
    pub fn zero(&self) -> u16 {
        self.zero
    }
}
