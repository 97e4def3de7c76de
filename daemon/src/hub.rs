//! The daemon's shared state: one [`Modality`] per configured sensor — the runtime's modality (its
//! loop state behind a mutex that the loop thread and the control plane take for microseconds at
//! a time, and its backend), a broadcast channel of telemetry [`Event`]s, counters, and a short QV
//! history for the dashboard.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use ati_core::Timestamp;
use ati_core::escalation::Advice;
use ati_core::qv::QualityVector;
use ati_core::router::frame::{Conditions, Route};
use tokio::sync::{broadcast, mpsc};

use ati_runtime::episode::EpisodeLoop;
use ati_runtime::{Bus, L3Answer, PayloadKind, RouterConfig, WaitCounter};

use crate::config::EscalationConfig;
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
    /// Discrete detections this tick (a keyword spotted).
    pub detections: Vec<L3Answer>,
    pub route: Option<(Route, Conditions)>,
    /// An L4 answer merged since the last frame (label, confidence, origin frame time).
    pub l4: Option<Advice>,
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
    pub detections: AtomicU64,
    /// Ticks skipped because the loop fell behind the modality's period.
    pub skipped_ticks: AtomicU64,
    /// Input the backend dropped (cumulative, as the backend reports it).
    pub input_dropped: AtomicU64,
    pub backend_errors: AtomicU64,
    /// Steps that ended after their frame's deadline (the next tick's due time), wall clock only.
    pub deadline_misses: AtomicU64,
    /// Frames the loop finished while an escalation of this modality was outstanding.
    pub frames_l4_outstanding: AtomicU64,
}

/// The loop's waits outside the runtime's tick (those inside are [`ati_runtime::TickWaits`]):
/// on the QV history and the step window, which the control plane reads, and on the decision
/// log's queue when the writer is a whole queue behind.
#[derive(Debug, Default)]
pub struct LoopWaits {
    pub history: WaitCounter,
    pub steps: WaitCounter,
    pub log: WaitCounter,
    /// The recording's queue when full (`serve --record`).
    pub record: WaitCounter,
}

pub struct Modality {
    pub name: String,
    /// The runtime's modality: L1/L2 state and the backend, each behind its own lock.
    pub core: ati_runtime::Modality,
    pub events: broadcast::Sender<Arc<Event>>,
    pub history: Mutex<VecDeque<HistoryPoint>>,
    pub counters: Counters,
    /// In an e-stop (the last tick exceeded a kinematic limit).
    pub in_estop: std::sync::atomic::AtomicBool,
    /// One escalation in flight at a time per modality.
    pub l4_inflight: std::sync::atomic::AtomicBool,
    /// The current scene (episode), for dropping answers about an older one.
    pub scene: AtomicU64,
    /// L4's merged answers, sent by the escalation task; the loop drains them with `try_recv`
    /// into the next telemetry event and never waits on them.
    pub advice_tx: mpsc::UnboundedSender<Advice>,
    /// The receiving end, taken once by the loop thread that runs this modality.
    pub advice_rx: Mutex<Option<mpsc::UnboundedReceiver<Advice>>>,
    /// (wall, thread CPU) time of the last ticks' loop steps, µs (the step quantiles in /metrics).
    pub step_us: Mutex<VecDeque<(u32, u32)>>,
    pub waits: LoopWaits,
    /// The recording's feed, when the run is recorded (`serve --record`).
    pub recorder: std::sync::OnceLock<crate::record::Tap>,
}

/// Quantiles of the kept step times, seconds.
#[derive(Debug, Clone, Copy)]
pub struct StepQuantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Ticks whose step time is kept.
pub const STEP_WINDOW: usize = 4096;

impl Modality {
    pub fn new(core: ati_runtime::Modality) -> Self {
        let (events, _) = broadcast::channel(1024);
        let (advice_tx, advice_rx) = mpsc::unbounded_channel();
        Self {
            name: core.name.clone(),
            core,
            events,
            history: Mutex::new(VecDeque::with_capacity(HISTORY)),
            counters: Counters::default(),
            in_estop: Default::default(),
            l4_inflight: Default::default(),
            scene: AtomicU64::new(0),
            advice_tx,
            advice_rx: Mutex::new(Some(advice_rx)),
            step_us: Mutex::new(VecDeque::with_capacity(STEP_WINDOW)),
            waits: LoopWaits::default(),
            recorder: std::sync::OnceLock::new(),
        }
    }

    /// L1/L2 state (held for one decision).
    pub fn rt(&self) -> MutexGuard<'_, EpisodeLoop> {
        self.core.control()
    }

    pub fn has_l3(&self) -> bool {
        self.core.caps.l3.is_some()
    }

    /// What `Decide` accepts as a payload for this modality.
    pub fn payload(&self) -> PayloadKind {
        self.core.caps.payload
    }

    /// Keeps one step's wall and thread CPU time (called by the loop thread).
    pub fn record_step(&self, wall: std::time::Duration, cpu: std::time::Duration) {
        let us = |d: std::time::Duration| u32::try_from(d.as_micros()).unwrap_or(u32::MAX);
        let mut w = self.waits.steps.lock(&self.step_us);
        if w.len() == STEP_WINDOW {
            w.pop_front();
        }
        w.push_back((us(wall), us(cpu)));
    }

    /// Quantiles of the kept steps' (wall, thread CPU) times.
    pub fn step_quantiles(&self) -> Option<(StepQuantiles, StepQuantiles)> {
        let (mut wall, mut cpu): (Vec<u32>, Vec<u32>) = self.step_us.lock().unwrap_or_else(|p| p.into_inner()).iter().copied().unzip();
        if wall.is_empty() {
            return None;
        }
        let q = |v: &mut Vec<u32>| {
            v.sort_unstable();
            let at = |p: f64| f64::from(v[((v.len() - 1) as f64 * p).round() as usize]) / 1e6;
            StepQuantiles { p50: at(0.5), p99: at(0.99), max: at(1.0) }
        };
        Some((q(&mut wall), q(&mut cpu)))
    }

    /// Keeps the frame's QV for the dashboard (called by the loop thread).
    pub fn record(&self, e: &Event) {
        if let Some(qv) = e.qv {
            let mut h = self.waits.history.lock(&self.history);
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
    pub telemetry_dropped: AtomicU64,
    pub decisions_logged: AtomicU64,
    pub decisions_dropped: AtomicU64,
    /// The store's write side: false while decision batches fail (they are held and retried).
    pub store_writable: std::sync::atomic::AtomicBool,
    pub store_write_errors: AtomicU64,
    /// Decisions accepted but not yet written.
    pub decisions_pending: AtomicU64,
    pub rerun_rows: AtomicU64,
    pub started: std::time::Instant,
    /// Values modalities publish for each other (readings, raw samples).
    pub bus: Arc<Bus>,
    /// The router's configured inputs (§3.4).
    pub router: RouterConfig,
    /// Where escalations go, if anywhere.
    pub l4: Option<Arc<dyn ati_l4::Escalator>>,
    /// gRPC connections closed before they reached the server.
    pub grpc_refused: Arc<crate::admission::Refused>,
    /// The escalation dispatcher's queue (lock-free; the loop never waits on it).
    pub l4_jobs: Option<mpsc::UnboundedSender<crate::escalation::Job>>,
}

impl Hub {
    /// A hub over `modalities`, with the router and escalation settings of `cfg`.
    pub fn new(
        modalities: Vec<Arc<Modality>>,
        store: Store,
        clock: Arc<dyn ati_core::Clock>,
        run: RunId,
        log: mpsc::Sender<LogRow>,
        bus: Arc<Bus>,
        cfg: &crate::config::Config,
    ) -> Self {
        let e = &cfg.escalation;
        let router = RouterConfig {
            tau_conf: cfg.router.tau_conf,
            gate: Default::default(),
            rtt_ms: e.rtt_ms,
            l4_inference_ms: e.l4_inference_ms,
            deadline_ms: e.deadline_ms,
            cost: e.cost,
        };
        Self {
            modalities,
            store,
            clock,
            run,
            log,
            escalation: cfg.escalation.clone(),
            router,
            telemetry_dropped: AtomicU64::new(0),
            decisions_logged: AtomicU64::new(0),
            decisions_dropped: AtomicU64::new(0),
            store_writable: std::sync::atomic::AtomicBool::new(true),
            store_write_errors: AtomicU64::new(0),
            decisions_pending: AtomicU64::new(0),
            rerun_rows: AtomicU64::new(0),
            started: std::time::Instant::now(),
            bus,
            l4: None,
            l4_jobs: None,
            grpc_refused: Default::default(),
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
