//! The contract a modality's backend implements: read the sensor, take an L1-enforced setting,
//! report what it observed, score an episode.

use std::sync::Arc;
use std::time::Duration;

use ati_core::escalation::Payload;
use ati_core::qv::QualityVector;
use ati_core::{Enforced, Timestamp};

use crate::raw::{RawInput, Replayable};

/// A backend failure. The loop logs it, counts it and goes on with the next tick.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// A bad backend configuration: `key` names the field.
    #[error("source.{key}: {reason}")]
    Config { key: String, reason: String },
    /// The sensor (or the model behind it) failed.
    #[error("{0}")]
    Device(String),
    /// A payload the backend cannot analyse (wrong kind or shape).
    #[error("{0}")]
    Payload(String),
}

impl BackendError {
    pub fn config(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Config { key: key.into(), reason: reason.into() }
    }
    pub fn device(e: impl std::fmt::Display) -> Self {
        Self::Device(e.to_string())
    }
}

/// What a backend observes (and what a client may send to `Decide` for it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PayloadKind {
    /// Readings only.
    None,
    /// RGB frames.
    Image,
    /// Mono 16-bit PCM.
    Audio,
}

impl PayloadKind {
    pub fn name(self) -> &'static str {
        match self {
            PayloadKind::None => "none",
            PayloadKind::Image => "image",
            PayloadKind::Audio => "audio",
        }
    }
    pub fn of(p: &Payload) -> Self {
        match p {
            Payload::Image { .. } => PayloadKind::Image,
            Payload::Audio { .. } => PayloadKind::Audio,
            Payload::Tensor { .. } => PayloadKind::None,
        }
    }
}

/// What a backend is, fixed when it is built.
#[derive(Debug, Clone, PartialEq)]
pub struct Capabilities {
    /// The registry kind it was built from (`sim_camera`, `cpal`, …).
    pub kind: &'static str,
    /// Its own tick period (30 fps camera, 10 ms audio frames, …).
    pub period: Duration,
    /// Ticks per L2 episode (a lap, an utterance, a second of motion).
    pub ticks_per_episode: u64,
    /// What it observes; `Decide` accepts this payload kind for it.
    pub payload: PayloadKind,
    /// The L3 model it runs, if any.
    pub l3: Option<String>,
    /// Bus topics it publishes, relative to its modality (`imu_sample` → `camera/imu_sample`).
    pub publishes: Vec<&'static str>,
    /// The trace it attaches to its observations for a person watching, if any.
    pub trace: Option<TraceKind>,
}

/// Which [`Trace`] a backend attaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TraceKind {
    Orientation,
    Spectrogram,
}

/// What a person watching the loop looks at beside the numbers and the payload (the Rerun
/// viewer); the loop itself never reads it.
#[derive(Debug, Clone, PartialEq)]
pub enum Trace {
    /// The orientation filter's estimate, a unit quaternion `[x, y, z, w]`, sensor to world.
    Orientation([f32; 4]),
    /// The features L3 reads, `frames × bands`, oldest frame first, one byte each (0: the
    /// floor), on the ticks L3 ran.
    Spectrogram { frames: u32, bands: u32, data: Vec<u8> },
}

impl Trace {
    pub fn kind(&self) -> TraceKind {
        match self {
            Trace::Orientation(_) => TraceKind::Orientation,
            Trace::Spectrogram { .. } => TraceKind::Spectrogram,
        }
    }
}

/// L3's answer on one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct L3Answer {
    pub class: usize,
    pub label: String,
    pub confidence: f32,
    pub latency: Duration,
}

/// What one actuated tick produced (empty on ticks where nothing was measured).
#[derive(Debug, Clone, Default)]
pub struct Observation {
    pub qv: Option<QualityVector>,
    /// L3's current answer (what the router judges).
    pub l3: Option<L3Answer>,
    /// L3's error, if inference failed (the loop goes on without L3 for this tick).
    pub l3_error: Option<String>,
    /// Discrete detections this tick (a keyword spotted).
    pub detections: Vec<L3Answer>,
    /// What L4 would get on escalation.
    pub payload: Option<Payload>,
    /// For a person watching (Rerun), of the kind [`Capabilities::trace`] declares.
    pub trace: Option<Trace>,
}

/// One modality's sensor side. Every setting reaches it as [`Enforced`], which only L1's
/// envelope can make; it is driven by one thread at a time (the loop, behind a lock).
pub trait Backend: Send {
    fn capabilities(&self) -> Capabilities;

    /// The readings for `tick`, one per signal of the envelope, in its order, into `out`
    /// (pre-filled with NaN: a signal left NaN is a bad reading and the loop holds the last
    /// good one). `Ok(false)`: nothing to do this tick (no audio frame has arrived yet).
    fn sample(&mut self, tick: u64, now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError>;

    /// Applies L1's setting and measures what the tick is due to measure.
    fn actuate(&mut self, tick: u64, setting: Enforced) -> Result<Observation, BackendError>;

    /// The episode's L2 reward, if the backend saw enough to give one; resets its tally.
    fn end_episode(&mut self) -> Option<f64>;

    /// Input the backend has dropped since it started because the loop fell behind (audio frames
    /// a capture queue overran), so that a loss is counted, never silent.
    fn dropped(&self) -> u64 {
        0
    }

    /// Analysis of a client's payload for `Decide` (QV and L3), usable without the backend's
    /// lock so that an RPC never waits for the loop's sensing. `None`: takes no payload.
    fn analyser(&self) -> Option<Arc<dyn Analyse>> {
        None
    }

    /// The backend's own gauges and counters (a link's state, a device's latency), read without
    /// its lock for `/metrics`. `None`: it has none beyond the loop's.
    fn gauges(&self) -> Option<Arc<dyn Gauges>> {
        None
    }

    /// Starts keeping each tick's raw input for [`Backend::take_raw`] (`atid serve --record`).
    /// `None`: this backend cannot be recorded.
    fn record(&mut self) -> Option<Replayable> {
        None
    }

    /// The raw input consumed since the last call (taken after `actuate`, or after `sample` on a
    /// tick that actuated nothing).
    fn take_raw(&mut self) -> Option<RawInput> {
        None
    }

    /// Hands the sensor to its own automatic control (a phone camera's AE) until called with
    /// `false`: the baseline a bench compares L1 and L1/L2 against. Meanwhile L1 still decides
    /// every tick and its settings are not sent. `false`: the sensor has no such mode.
    fn sensor_auto(&mut self, _on: bool) -> bool {
        false
    }
}

/// One value a backend reports; `/metrics` exposes it as `atid_backend_{name}{modality="…"}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gauge {
    /// snake_case; counters end in `_total` (or `_sum`/`_count`).
    pub name: &'static str,
    pub counter: bool,
    pub help: &'static str,
    pub value: f64,
}

/// Gauge names with one meaning in every backend that reports them, for tools that read any
/// backend's gauges (the device bench).
pub mod gauge {
    /// A camera's exposure time of the last frame the loop measured, as the sensor reported
    /// applying it, s.
    pub const APPLIED_EXPOSURE_SECONDS: &str = "applied_exposure_seconds";
    /// The sensitivity (ISO) of that frame, as the sensor reported it.
    pub const APPLIED_ISO: &str = "applied_iso";
}

/// A backend's gauges, read from any thread (atomics or a short lock: never the backend's).
pub trait Gauges: Send + Sync {
    fn read(&self) -> Vec<Gauge>;

    /// Its histograms (a device's round trip), read the same way.
    fn histograms(&self) -> Vec<NamedHistogram> {
        Vec::new()
    }

    /// Whether the link to the device is up, for a backend that has one (a phone over adb);
    /// `None`: no link to speak of. The daemon's health follows it.
    fn link_up(&self) -> Option<bool> {
        None
    }

    /// How long ago the device last sent a reading, for a backend whose loop goes on with held
    /// readings when the device falls silent (a phone whose agent stalls); `None`: not known.
    /// The daemon's health calls the readings stale past its limit.
    fn readings_age(&self) -> Option<std::time::Duration> {
        None
    }
}

/// One histogram of a backend, `name` in base units (`…_seconds`).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedHistogram {
    pub name: &'static str,
    pub help: &'static str,
    pub snapshot: crate::histogram::Snapshot,
}

/// QV and L3 on a payload a client sent, captured with the given knob values (the envelope's
/// knob order).
pub trait Analyse: Send + Sync {
    fn analyse(&self, payload: &Payload, knobs: &[f64]) -> Result<Observation, BackendError>;
}
