//! Discrete contexts for L2: each dimension bins one or more signals by thresholds (a reading equal
//! to an edge falls in the upper bin); a multi-signal dimension takes the largest bin (the camera's
//! motion state is the stricter of the acc and gyro states). Context id = row-major over dims.

use serde::Deserialize;

use crate::envelope::{Envelope, Readings};
use crate::error::SpecError;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DimSpec {
    pub name: String,
    pub signals: Vec<String>,
    /// One increasing edge list per signal; all lists have the same length (bins = edges + 1).
    pub edges: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Dim {
    pub name: String,
    signals: Vec<usize>,
    edges: Vec<Vec<f64>>,
    bins: u16,
}

impl Dim {
    pub fn bins(&self) -> u16 {
        self.bins
    }
    /// The envelope's signal indices this dim bins on.
    pub fn signals(&self) -> &[usize] {
        &self.signals
    }
    /// One increasing edge list per signal, in canonical units.
    pub fn edges(&self) -> &[Vec<f64>] {
        &self.edges
    }
    #[inline]
    fn bin(&self, r: &Readings) -> u16 {
        let mut best = 0u16;
        for (s, e) in self.signals.iter().zip(&self.edges) {
            let x = r.get(*s);
            let b = e.iter().map(|edge| u16::from(*edge <= x)).sum::<u16>();
            best = best.max(b);
        }
        best
    }
}

/// The context space of one device.
#[derive(Debug, Clone, PartialEq)]
pub struct ContextSpace {
    dims: Vec<Dim>,
    len: u16,
}

impl ContextSpace {
    pub fn from_spec(file: &str, env: &Envelope, dims: &[DimSpec]) -> Result<Self, SpecError> {
        if dims.is_empty() {
            return Err(SpecError::new(file, "calibration.dims", "needs at least one dimension"));
        }
        let mut out = Vec::new();
        let mut len: u32 = 1;
        for (d, spec) in dims.iter().enumerate() {
            let key = format!("calibration.dims[{d}]");
            if spec.signals.is_empty() || spec.signals.len() != spec.edges.len() {
                return Err(SpecError::new(
                    file,
                    format!("{key}.edges"),
                    format!(
                        "needs one edge list per signal: {} signals, {} lists",
                        spec.signals.len(),
                        spec.edges.len()
                    ),
                ));
            }
            let mut signals = Vec::new();
            let mut edges = Vec::new();
            for (j, (s, e)) in spec.signals.iter().zip(&spec.edges).enumerate() {
                let si = env.signal_index(s).ok_or_else(|| {
                    SpecError::new(file, format!("{key}.signals[{j}]"), format!("unknown signal `{s}`"))
                })?;
                if e.iter().any(|x| !x.is_finite()) || e.windows(2).any(|w| w[1] <= w[0]) {
                    return Err(SpecError::new(
                        file,
                        format!("{key}.edges[{j}]"),
                        "edges must be finite and strictly increasing",
                    ));
                }
                if e.len() != spec.edges[0].len() {
                    return Err(SpecError::new(
                        file,
                        format!("{key}.edges[{j}]"),
                        "every signal of a dimension needs the same number of edges",
                    ));
                }
                let scale = env.signals()[si].declared.scale;
                signals.push(si);
                edges.push(e.iter().map(|x| x * scale).collect());
            }
            let bins = spec.edges[0].len() as u16 + 1;
            len *= u32::from(bins);
            if len > 4096 {
                return Err(SpecError::new(file, "calibration.dims", "more than 4096 contexts"));
            }
            out.push(Dim { name: spec.name.clone(), signals, edges, bins });
        }
        Ok(Self { dims: out, len: len as u16 })
    }

    pub fn len(&self) -> usize {
        usize::from(self.len)
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn dims(&self) -> &[Dim] {
        &self.dims
    }

    /// The context of `r`.
    #[inline]
    pub fn context(&self, r: &Readings) -> u16 {
        let mut id = 0u16;
        for d in &self.dims {
            id = id * d.bins + d.bin(r);
        }
        id
    }

    /// The per-dimension bins of a context id.
    pub fn decompose(&self, mut id: u16) -> Vec<u16> {
        let mut out = vec![0; self.dims.len()];
        for (i, d) in self.dims.iter().enumerate().rev() {
            out[i] = id % d.bins;
            id /= d.bins;
        }
        out
    }
}
