//! Raw inputs: what a backend consumed on one tick, kept for `atid serve --record` and played
//! back by a replay backend through the same loop.
//!
//! A backend that can be recorded keeps its input when [`Backend::record`](crate::Backend::record)
//! has been called and hands it over in [`Backend::take_raw`](crate::Backend::take_raw); the loop
//! ([`Modality::tick`](crate::Modality::tick)) adds the readings and what the tick did, so every
//! backend is recorded by the same code. The file format is `ati-record`'s.

use ati_core::Timestamp;

/// One tick's input as the backend consumed it.
#[derive(Debug, Clone, PartialEq)]
pub enum RawInput {
    /// A camera frame as captured (8-bit RGB, row-major) and the knob values it was captured
    /// with, in the envelope's knob order.
    Image { width: u32, height: u32, rgb: Vec<u8>, applied: Vec<f64> },
    /// One audio frame before gain and suppression, in [-1, 1]; ground truth where the source
    /// has it.
    Audio { sample_rate: u32, frame: Vec<f32>, truth: Option<AudioTruth> },
    /// Numeric samples (an IMU's t_s, gyro x y z, acc x y z).
    Samples(Vec<f64>),
}

/// A scenario's ground truth for one audio frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AudioTruth {
    /// The frame's speech and noise tracks.
    pub speech: Vec<f32>,
    pub noise: Vec<f32>,
    /// The utterance's target class.
    pub target: Option<u32>,
    /// The keyword's span in the utterance, samples from its start.
    pub span: (u32, u32),
}

/// What sampling gave on a recorded tick.
#[derive(Debug, Clone, PartialEq)]
pub enum RawStatus {
    Sampled,
    /// Nothing was due (`Backend::sample` returned `Ok(false)`).
    Nothing,
    /// Sampling failed with this message.
    Error(String),
}

/// One recorded tick.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTick {
    pub tick: u64,
    pub at: Timestamp,
    pub status: RawStatus,
    /// The readings the backend gave (before any were taken from another modality).
    pub readings: Vec<f64>,
    pub input: Option<RawInput>,
}

/// How a recorded backend is replayed: the replay backend's kind, and the keys of the recorded
/// source table it shares (its L3 model, its filter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Replayable {
    pub kind: &'static str,
    pub keep: &'static [&'static str],
}
