//! The daemon's shared state: one [`Modality`] per configured sensor, each holding its loop state
//! behind a mutex that the loop thread and the control plane take for microseconds at a time, a
//! broadcast channel of telemetry [`Event`]s, and a short QV history for the dashboard.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use ati_core::Timestamp;
use ati_core::qv::QualityVector;
use ati_core::router::frame::{Conditions, Route};
use tokio::sync::{broadcast, mpsc};

use crate::config::EscalationConfig;
use crate::runtime::ModalityRuntime;
use crate::source::{L3Answer, Source};
use crate::store::{LoggedDecision, RunId, Store};

/// QV points kept per modality for the dashboard's sparklines.
pub const HISTORY: usize = 300;

/// One frame as the loop saw it.
#[derive(Debug, Clone)]
pub struct Event {
    pub at: Timestamp,
    pub frame: u64,
    pub readings: Vec<f64>,
    /// Knob values of the enforced setting, in the envelope's knob order.
    pub setting: Vec<(u16, f64)>,
    pub clamped: bool,
    pub context: u16,
    pub arm: u16,
    pub qv: Option<QualityVector>,
    pub l3: Option<L3Answer>,
    pub route: Option<(Route, Conditions)>,
    /// An L4 answer merged since the last frame (label, confidence, origin frame time).
    pub l4: Option<ati_core::escalation::Advice>,
}

/// A point of the QV history.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HistoryPoint {
    pub at_ns: u64,
    pub frame: u64,
    pub qv: QualityVector,
    pub confidence: Option<f32>,
}


#[derive(Default)]
pub struct Counters {
    pub frames: AtomicU64,
    pub clamped: AtomicU64,
    pub reading_faults: AtomicU64,
    pub l3_runs: AtomicU64,
    pub l3_errors: AtomicU64,
    pub l3_micros: AtomicU64,
    pub route_local: AtomicU64,
    pub route_escalate: AtomicU64,
    pub route_resample: AtomicU64,
    pub episodes: AtomicU64,
    pub rpc_decisions: AtomicU64,
    pub violations: AtomicU64,
    pub l4_sent: AtomicU64,
    pub l4_merged: AtomicU64,
    pub l4_dropped: AtomicU64,
    pub l4_failed: AtomicU64,
    pub l4_infeasible: AtomicU64,
    pub l4_busy: AtomicU64,
}

pub struct Modality {
    pub name: String,
    /// L1/L2 state. Held for microseconds (one decision); never while waiting on `source`.
    rt: Mutex<ModalityRuntime>,
    /// The sensor backend (renders, L3). Held for a frame's work; lock order: source, then rt.
    source: Mutex<Source>,
    pub events: broadcast::Sender<Arc<Event>>,
    pub history: Mutex<VecDeque<HistoryPoint>>,
    pub counters: Counters,
    pub has_l3: bool,
    pub takes_frames: bool,
    /// In an e-stop (the last frame exceeded a kinematic limit).
    pub in_estop: std::sync::atomic::AtomicBool,
    /// One escalation in flight at a time per modality.
    pub l4_inflight: std::sync::atomic::AtomicBool,
    /// The current scene (episode), for dropping answers about an older one.
    pub scene: AtomicU64,
    /// L4's last merged answer, taken by the loop into the next telemetry event.
    pub advice: Mutex<Option<ati_core::escalation::Advice>>,
    /// Wall time of the last frames' loop steps, µs (for the step-latency quantiles in /metrics).
    pub step_us: Mutex<VecDeque<u32>>,
}

/// Frames whose step time is kept.
pub const STEP_WINDOW: usize = 4096;

impl Modality {
    pub fn new(name: String, rt: ModalityRuntime, source: Source) -> Self {
        let has_l3 = matches!(&source, Source::Camera(c) if c.classifier.is_some());
        let takes_frames = matches!(&source, Source::Camera(_));
        let (events, _) = broadcast::channel(1024);
        Self { name, rt: Mutex::new(rt), source: Mutex::new(source), events, history: Mutex::new(VecDeque::with_capacity(HISTORY)), counters: Counters::default(), has_l3, takes_frames, in_estop: Default::default(), l4_inflight: Default::default(), scene: AtomicU64::new(0), advice: Mutex::new(None), step_us: Mutex::new(VecDeque::with_capacity(STEP_WINDOW)) }
    }

    /// L1/L2 state. Every update under this lock is a whole step (no partial writes that a
    /// panic elsewhere could expose), so a poisoned lock is taken over rather than propagated.
    pub fn rt(&self) -> MutexGuard<'_, ModalityRuntime> {
        self.rt.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The sensor backend.
    pub fn source(&self) -> MutexGuard<'_, Source> {
        self.source.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn record_step(&self, d: std::time::Duration) {
        let mut w = self.step_us.lock().unwrap_or_else(|p| p.into_inner());
        if w.len() == STEP_WINDOW {
            w.pop_front();
        }
        w.push_back(u32::try_from(d.as_micros()).unwrap_or(u32::MAX));
    }

    /// (p50, p99, max) of the kept step times, seconds.
    pub fn step_quantiles(&self) -> Option<(f64, f64, f64)> {
        let mut v: Vec<u32> = self.step_us.lock().unwrap_or_else(|p| p.into_inner()).iter().copied().collect();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable();
        let q = |p: f64| f64::from(v[((v.len() - 1) as f64 * p).round() as usize]) / 1e6;
        Some((q(0.5), q(0.99), f64::from(v[v.len() - 1]) / 1e6))
    }

    pub fn record(&self, e: &Event) {
        if let Some(qv) = e.qv {
            let mut h = self.history.lock().unwrap_or_else(|p| p.into_inner());
            if h.len() == HISTORY {
                h.pop_front();
            }
            h.push_back(HistoryPoint { at_ns: e.at.0, frame: e.frame, qv, confidence: e.l3.as_ref().map(|a| a.confidence) });
        }
    }
}

/// A decision to log, from the loop or from an RPC.
#[derive(Debug, Clone)]
pub struct LogRow {
    pub modality: usize,
    pub row: LoggedDecision,
}

/// Everything the control plane serves.
pub struct Hub {
    pub modalities: Vec<Arc<Modality>>,
    pub store: Store,
    pub clock: Arc<dyn ati_core::Clock>,
    pub run: RunId,
    pub log: mpsc::Sender<LogRow>,
    pub escalation: EscalationConfig,
    pub tau_conf: f64,
    pub quality_gate: ati_core::router::frame::QualityGate,
    pub telemetry_dropped: AtomicU64,
    pub decisions_logged: AtomicU64,
    pub decisions_dropped: AtomicU64,
    pub rerun_rows: AtomicU64,
    pub started: std::time::Instant,
    /// Motion from the IMU modality to the camera it rides.
    pub motion: crate::source::MotionBus,
    /// Where escalations go, if anywhere.
    pub l4: Option<Arc<ati_l4::client::L4>>,
}

impl Hub {
    /// A hub over `modalities`, with the router and escalation settings of `cfg`.
    pub fn new(
        modalities: Vec<Arc<Modality>>,
        store: Store,
        clock: Arc<dyn ati_core::Clock>,
        run: RunId,
        log: mpsc::Sender<LogRow>,
        cfg: &crate::config::Config,
    ) -> Self {
        Self {
            modalities,
            store,
            clock,
            run,
            log,
            escalation: cfg.escalation.clone(),
            tau_conf: cfg.router.tau_conf,
            quality_gate: Default::default(),
            telemetry_dropped: AtomicU64::new(0),
            decisions_logged: AtomicU64::new(0),
            decisions_dropped: AtomicU64::new(0),
            rerun_rows: AtomicU64::new(0),
            started: std::time::Instant::now(),
            motion: Default::default(),
            l4: None,
        }
    }

    pub fn find(&self, name: &str) -> Option<(usize, &Arc<Modality>)> {
        self.modalities.iter().enumerate().find(|(_, m)| m.name == name)
    }

    /// Queues an RPC's decision for the store without blocking the caller; if the writer has
    /// fallen a whole queue behind, the row is dropped and counted (`atid_decisions_dropped_total`).
    pub fn log_decision(&self, modality: usize, row: LoggedDecision) {
        if self.log.try_send(LogRow { modality, row }).is_err() {
            self.decisions_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}
