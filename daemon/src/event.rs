//! One tick as the loop saw it: what the loop thread hands its watchers (the dashboard's live
//! view, the QV history, the recording, Rerun, gRPC's telemetry stream).

use std::sync::Arc;

use ati_core::Timestamp;
use ati_core::envelope::SettingView;
use ati_core::escalation::Advice;
use ati_core::qv::QualityVector;
use ati_core::router::frame::{Conditions, Route};
use ati_runtime::L3Answer;

/// One frame as the loop saw it.
#[derive(Debug, Clone)]
pub struct Event {
    pub at: Timestamp,
    pub frame: u64,
    pub readings: Vec<f64>,
    /// The enforced setting against L1's own baseline, what L1 clamped, the e-stop.
    pub view: SettingView,
    pub context: u16,
    pub arm: u16,
    pub qv: Option<QualityVector>,
    pub l3: Option<L3Answer>,
    /// Discrete detections this tick (a keyword spotted).
    pub detections: Vec<L3Answer>,
    pub route: Option<(Route, Conditions)>,
    /// An L4 answer merged since the last frame (label, confidence, origin frame time).
    pub l4: Option<Advice>,
    /// The frame as measured, copied only on the ticks a watcher wants one (the dashboard's
    /// frame view, Rerun's thinned frames).
    pub image: Option<Arc<RgbImage>>,
    /// The backend's trace for a watcher (an orientation, a spectrogram).
    pub trace: Option<ati_runtime::Trace>,
}

/// Interleaved 8-bit RGB, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}
