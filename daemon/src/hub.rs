//! The daemon's shared state. [`Hub`]: the modalities, the store and the run, the clock, the
//! router's settings, L4 and the hand-off to it, the decision log — read through its methods. One
//! [`Modality`] per configured sensor: the runtime's modality (its loop state behind a mutex that
//! the loop thread and the control plane take for microseconds at a time, and its backend), and
//! what the loop thread publishes about it (counters, telemetry [`Event`]s, a short QV history and
//! the live view for the dashboard, health), written only through its methods.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use ati_core::qv::QualityVector;
use ati_core::router::frame::Route;
use tokio::sync::{broadcast, mpsc};

use ati_runtime::episode::{DecisionRow, EpisodeLoop};
use ati_runtime::histogram::buckets;
use ati_runtime::{Bus, Histogram, PayloadKind, RawTick, RouterConfig, Tick, WaitCounter};
use tracing::{info, warn};

use crate::admission::Refused;
use crate::config::EscalationConfig;
use crate::decisions::{DecisionLog, LogRow};
use crate::escalation::{Handoff, Lane};
use crate::event::{Event, RgbImage};
use crate::record::Tap;
use crate::store::{RunId, Store};
use crate::timing::RpcTimes;

/// QV points kept per modality for the dashboard's sparklines.
pub const HISTORY: usize = 300;

/// Points of a modality's live view: the last 300, about ten a second (30 s).
pub const LIVE_POINTS: usize = 300;
/// Detections and escalations kept for the live view.
pub const LIVE_EVENTS: usize = 20;
/// The loop copies its latest frame for the dashboard only while one was asked for this recently.
pub const FRAME_WATCH_MS: u64 = 5_000;

/// One tick of the live view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LivePoint {
    pub frame: u64,
    pub at_ns: u64,
    pub setting: Vec<f64>,
    pub baseline: Vec<f64>,
    pub arm: u16,
    pub context: u16,
    pub readings: Vec<f64>,
    pub estop: bool,
}

/// A detection (a keyword spotted) in the live view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveDetection {
    pub frame: u64,
    pub at_ns: u64,
    pub label: String,
    pub confidence: f32,
}

/// The latest measured frame, kept while the dashboard watches.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    pub frame: u64,
    pub at_ns: u64,
    pub image: Arc<RgbImage>,
    pub setting: Vec<f64>,
    pub qv: Option<QualityVector>,
    pub l3: Option<(String, f32)>,
}

/// What the dashboard's live view shows of one modality.
#[derive(Debug, Default)]
pub struct Live {
    pub points: VecDeque<LivePoint>,
    pub detections: VecDeque<LiveDetection>,
    /// Shared, so that a reader takes it out from under the lock without copying the pixels.
    pub frame: Option<Arc<LiveFrame>>,
}

/// Thinning to one per `every_ns` of clock time, on a fixed schedule: true when `now_ns` has
/// reached `next_ns` (0: the first one), which then moves on by `every_ns` (from now, after a
/// gap longer than that), so ticks that do not fall on the interval do not make it drift.
/// `every_ns` 0: never.
pub fn pace(next_ns: &mut u64, now_ns: u64, every_ns: u64) -> bool {
    if every_ns == 0 || now_ns < *next_ns {
        return false;
    }
    let n = next_ns.saturating_add(every_ns);
    *next_ns = if n > now_ns { n } else { now_ns.saturating_add(every_ns) };
    true
}

fn push_capped<T>(q: &mut VecDeque<T>, v: T, cap: usize) {
    if q.len() == cap {
        q.pop_front();
    }
    q.push_back(v);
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
    /// Health transitions ([`crate::health`]).
    pub health_to_serving: AtomicU64,
    pub health_to_not_serving: AtomicU64,
    pub clamped: AtomicU64,
    pub reading_faults: AtomicU64,
    pub l3_runs: AtomicU64,
    pub l3_errors: AtomicU64,
    pub route_local: AtomicU64,
    pub route_escalate: AtomicU64,
    pub route_resample: AtomicU64,
    pub episodes: AtomicU64,
    pub rpc_decisions: AtomicU64,
    pub violations: AtomicU64,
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
    pub log: WaitCounter,
    /// The recording's queue when full (`serve --record`).
    pub record: WaitCounter,
    /// The dashboard's live view (shared with its readers; escalations are kept by their lane).
    pub live: WaitCounter,
}

/// Each loop step's wall and thread CPU time, and each L3 inference's (lock-free histograms).
pub struct StepTimes {
    pub wall: Histogram,
    pub cpu: Histogram,
    pub l3: Histogram,
}

/// One configured sensor as the daemon serves it: the runtime's modality, and what the loop
/// thread tells the control plane about it (counters, telemetry, the live view, health).
pub struct Modality {
    pub name: String,
    /// The runtime's modality: L1/L2 state and the backend, each behind its own lock.
    pub runtime: ati_runtime::Modality,
    pub counters: Counters,
    /// Its side of the hand-off to L4: one escalation in flight, the answers, their outcomes.
    pub escalation: Arc<Lane>,
    pub waits: LoopWaits,
    times: StepTimes,
    events: broadcast::Sender<Arc<Event>>,
    history: Mutex<VecDeque<HistoryPoint>>,
    /// In an e-stop (the last tick exceeded a kinematic limit).
    in_estop: std::sync::atomic::AtomicBool,
    /// The recording's feed, when the run is recorded (`serve --record`).
    recorder: std::sync::OnceLock<Tap>,
    /// The dashboard's live view (thinned to about ten points a second).
    live: Mutex<Live>,
    live_every: u64,
    /// When the dashboard last asked for a frame, ms since the hub started (0: never).
    frame_wanted_ms: AtomicU64,
    /// Clock time between the frames copied for Rerun, ns (0: none; set when Rerun is on).
    trace_every_ns: AtomicU64,
    trace_next_ns: AtomicU64,
    /// When the loop last enforced a frame, ms since the hub started (`u64::MAX`: not yet).
    last_frame_ms: AtomicU64,
    /// L3 inferences that failed since the last one that did not.
    l3_failures_in_a_row: AtomicU64,
    /// Why the modality is not serving, or `None` while it is ([`crate::health::watch`]).
    health: Mutex<Option<String>>,
}

impl Modality {
    /// What one tick tells the counters, the e-stop state, L3's failure streak and the log (rate
    /// limited): every per-tick telemetry update of the loop thread, in one place. `since_start_ms`
    /// is the daemon's uptime at the tick (health's "no frame for N ms").
    pub fn observe(&self, t: &Tick, since_start_ms: u64) {
        let c = &self.counters;
        if t.ended.is_some() {
            c.episodes.fetch_add(1, Ordering::Relaxed);
        }
        let before = c.input_dropped.swap(t.dropped, Ordering::Relaxed);
        // Said on the first loss, then once per 100 frames lost.
        if t.dropped > before && (before == 0 || before / 100 != t.dropped / 100) {
            warn!(modality = %self.name, dropped = t.dropped, "input dropped: the loop fell behind its source \
                (atid_input_dropped_total)");
        }
        if let Some(e) = &t.error
            && c.backend_errors.fetch_add(1, Ordering::Relaxed).is_multiple_of(300)
        {
            warn!(modality = %self.name, error = %e, "backend failed on a tick");
        }
        let Some(s) = &t.step else { return };
        c.frames.fetch_add(1, Ordering::Relaxed);
        self.last_frame_ms.store(since_start_ms, Ordering::Relaxed);
        if self.escalation.in_flight() {
            c.frames_l4_outstanding.fetch_add(1, Ordering::Relaxed);
        }
        c.clamped.fetch_add(u64::from(s.view.clamped()), Ordering::Relaxed);
        let over = s.view.estop();
        c.violations.fetch_add(u64::from(over), Ordering::Relaxed);
        // L1's e-stop: raised on the first tick over a kinematic limit.
        if over && !self.in_estop.swap(true, Ordering::Relaxed) {
            let (tick, readings) = (t.tick, &s.readings);
            warn!(modality = %self.name, tick, ?readings, "e-stop: a kinematic limit was exceeded");
        } else if !over {
            self.in_estop.store(false, Ordering::Relaxed);
        }
        // Rate-limited: one warning per 300 faults.
        if let Some(e) = &s.fault
            && c.reading_faults.fetch_add(1, Ordering::Relaxed).is_multiple_of(300)
        {
            warn!(modality = %self.name, error = %e, "bad reading; holding the last good one");
        }
        let obs = &t.obs;
        if let Some(e) = &obs.l3_error {
            c.l3_errors.fetch_add(1, Ordering::Relaxed);
            self.l3_failures_in_a_row.fetch_add(1, Ordering::Relaxed);
            warn!(modality = %self.name, error = %e, "L3 failed on a tick");
        }
        if let Some(a) = &obs.l3 {
            c.l3_runs.fetch_add(1, Ordering::Relaxed);
            self.l3_failures_in_a_row.store(0, Ordering::Relaxed);
            self.times.l3.observe(a.latency);
        }
        for d in &obs.detections {
            c.detections.fetch_add(1, Ordering::Relaxed);
            info!(modality = %self.name, label = %d.label, score = format!("{:.2}", d.confidence), "detected");
        }
        if let Some((r, _)) = &t.route {
            match r {
                Route::Local => &c.route_local,
                Route::Escalate => &c.route_escalate,
                Route::Resample => &c.route_resample,
            }
            .fetch_add(1, Ordering::Relaxed);
        }
    }

    pub fn new(runtime: ati_runtime::Modality) -> Self {
        let period = runtime.caps.period;
        let (events, _) = broadcast::channel(1024);
        Self {
            name: runtime.name.clone(),
            escalation: Arc::new(Lane::new(&runtime.name)),
            runtime,
            events,
            history: Mutex::new(VecDeque::with_capacity(HISTORY)),
            counters: Counters::default(),
            in_estop: Default::default(),
            times: StepTimes {
                wall: Histogram::new(buckets::STEP),
                cpu: Histogram::new(buckets::STEP),
                l3: Histogram::new(buckets::INFERENCE),
            },
            waits: LoopWaits::default(),
            recorder: std::sync::OnceLock::new(),
            live: Mutex::new(Live::default()),
            live_every: (0.1 / period.as_secs_f64().max(1e-6)).round().max(1.0) as u64,
            frame_wanted_ms: AtomicU64::new(0),
            trace_every_ns: AtomicU64::new(0),
            trace_next_ns: AtomicU64::new(0),
            last_frame_ms: AtomicU64::new(u64::MAX),
            l3_failures_in_a_row: AtomicU64::new(0),
            health: Mutex::new(Some("starting".into())),
        }
    }

    /// The modality's L1/L2 state, locked (hold it for one decision, not across an await).
    pub fn episode_loop(&self) -> MutexGuard<'_, EpisodeLoop> {
        self.runtime.control()
    }

    pub fn has_l3(&self) -> bool {
        self.runtime.caps.l3.is_some()
    }

    /// What `Decide` accepts as a payload for this modality.
    pub fn payload(&self) -> PayloadKind {
        self.runtime.caps.payload
    }

    /// Keeps one step's wall and thread CPU time (called by the loop thread).
    pub fn record_step(&self, wall: std::time::Duration, cpu: std::time::Duration) {
        self.times.wall.observe(wall);
        self.times.cpu.observe(cpu);
    }

    pub fn times(&self) -> &StepTimes {
        &self.times
    }

    /// The decided ticks from now on, as the loop publishes them.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Event>> {
        self.events.subscribe()
    }

    /// The QV history, locked (hold it to copy).
    pub fn history(&self) -> MutexGuard<'_, VecDeque<HistoryPoint>> {
        self.history.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether the last tick was over a kinematic limit.
    pub fn in_estop(&self) -> bool {
        self.in_estop.load(Ordering::Relaxed)
    }

    /// Records the run from now on (set once; a second tap is refused and returned).
    pub fn set_recorder(&self, tap: Tap) -> Result<(), Tap> {
        self.recorder.set(tap)
    }

    /// Hands a recorded run's writer the tick's inputs: the episode that ended and the raw input
    /// (called by the loop thread; nothing when not recording).
    pub fn record_inputs(&self, tick: u64, ended: Option<&DecisionRow>, raw: Option<RawTick>) {
        let Some(tap) = self.recorder.get() else { return };
        if let Some(row) = ended {
            tap.episode_end(tick, row, &self.waits.record);
        }
        if let Some(raw) = raw {
            tap.raw(raw, &self.waits.record);
        }
    }

    /// Publishes a decided tick (called by the loop thread): the QV history, the live view, the
    /// recording's trace and every watcher (gRPC streams, Rerun) get it.
    pub fn publish(&self, e: Event) {
        self.record(&e);
        self.record_live(&e);
        if let Some(tap) = self.recorder.get() {
            tap.decision(&e, &self.waits.record);
        }
        // No subscriber is not an error.
        let _ = self.events.send(Arc::new(e));
    }

    /// A page asked for the frame (`now_ms`: since the hub started).
    pub fn want_frame(&self, now_ms: u64) {
        self.frame_wanted_ms.store(now_ms.max(1), Ordering::Relaxed);
    }

    /// Copies a frame for Rerun every `every_ns` of clock time (0: none).
    pub fn trace_frames_every(&self, every_ns: u64) {
        self.trace_every_ns.store(every_ns, Ordering::Relaxed);
    }

    /// When the loop last enforced a frame, ms since the hub started (`None`: not yet).
    pub fn last_frame_ms(&self) -> Option<u64> {
        let last = self.last_frame_ms.load(Ordering::Relaxed);
        (last != u64::MAX).then_some(last)
    }

    /// L3 inferences that failed since the last one that did not.
    pub fn l3_failures_in_a_row(&self) -> u64 {
        self.l3_failures_in_a_row.load(Ordering::Relaxed)
    }

    /// Why the modality is not serving, or `None` while it is.
    pub fn health(&self) -> Option<String> {
        self.health.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Sets health's verdict ([`crate::health::watch`]); true when it changed.
    pub fn judge_health(&self, verdict: Option<String>) -> bool {
        let mut h = self.health.lock().unwrap_or_else(|p| p.into_inner());
        let changed = *h != verdict;
        *h = verdict;
        changed
    }

    /// Whether a page asked for this modality's frame in the last [`FRAME_WATCH_MS`] (`now_ms`:
    /// since the hub started).
    pub fn frame_watched(&self, now_ms: u64) -> bool {
        let wanted = self.frame_wanted_ms.load(Ordering::Relaxed);
        wanted > 0 && now_ms.saturating_sub(wanted) < FRAME_WATCH_MS
    }

    /// Whether the loop should copy this tick's frame for a watcher: a page asked for one
    /// recently ([`Modality::frame_watched`]), or Rerun's next thinned frame is due (called by
    /// the loop thread only).
    pub fn image_wanted(&self, now_ms: u64, clock_ns: u64) -> bool {
        let mut next = self.trace_next_ns.load(Ordering::Relaxed);
        let due = pace(&mut next, clock_ns, self.trace_every_ns.load(Ordering::Relaxed));
        if due {
            self.trace_next_ns.store(next, Ordering::Relaxed);
        }
        due || self.frame_watched(now_ms)
    }

    /// Keeps the tick for the live view (called by the loop thread): every `live_every`-th tick,
    /// every e-stop and detection, and the frame, if the loop copied one.
    pub fn record_live(&self, e: &Event) {
        let point = e.frame.is_multiple_of(self.live_every) || e.view.estop();
        if !point && e.detections.is_empty() && e.image.is_none() {
            return;
        }
        let mut live = self.waits.live.lock(&self.live);
        if point {
            let p = LivePoint {
                frame: e.frame,
                at_ns: e.at.0,
                setting: e.view.knobs().iter().map(|k| k.value).collect(),
                baseline: e.view.knobs().iter().map(|k| k.asked_value).collect(),
                arm: e.arm,
                context: e.context,
                readings: e.readings.clone(),
                estop: e.view.estop(),
            };
            push_capped(&mut live.points, p, LIVE_POINTS);
        }
        for d in &e.detections {
            push_capped(
                &mut live.detections,
                LiveDetection { frame: e.frame, at_ns: e.at.0, label: d.label.clone(), confidence: d.confidence },
                LIVE_EVENTS,
            );
        }
        if let Some(image) = &e.image {
            live.frame = Some(Arc::new(LiveFrame {
                frame: e.frame,
                at_ns: e.at.0,
                image: image.clone(),
                setting: e.view.knobs().iter().map(|k| k.value).collect(),
                qv: e.qv,
                l3: e.l3.as_ref().map(|a| (a.label.clone(), a.confidence)),
            }));
        }
    }

    /// The live view's lock, for a reader (held to copy).
    pub fn live(&self) -> MutexGuard<'_, Live> {
        self.live.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Keeps the frame's QV for the dashboard (called by the loop thread).
    fn record(&self, e: &Event) {
        if let Some(qv) = e.qv {
            let mut h = self.waits.history.lock(&self.history);
            if h.len() == HISTORY {
                h.pop_front();
            }
            h.push_back(HistoryPoint {
                at_ns: e.at.0,
                frame: e.frame,
                qv,
                confidence: e.l3.as_ref().map(|a| a.confidence),
            });
        }
    }
}

/// What the servers count about themselves.
#[derive(Default)]
pub struct ServerCounters {
    /// Telemetry events a slow watcher missed (gRPC streams, Rerun).
    pub telemetry_dropped: AtomicU64,
    /// Rows sent to the Rerun sink.
    pub rerun_rows: AtomicU64,
    /// gRPC connections closed before they reached the server.
    pub grpc_refused: Arc<Refused>,
    /// Each gRPC method's latency.
    pub rpc_times: Arc<RpcTimes>,
}

/// Everything the control plane serves: the modalities, the store and the run, the clock, the
/// router's settings, L4 and the hand-off to it, the decision log and the servers' counters.
pub struct Hub {
    modalities: Vec<Arc<Modality>>,
    store: Store,
    clock: Arc<dyn ati_core::Clock>,
    run: RunId,
    decisions: DecisionLog,
    escalation: EscalationConfig,
    started: std::time::Instant,
    /// Values modalities publish for each other (readings, raw samples).
    bus: Arc<Bus>,
    /// The router's configured inputs (§3.4).
    router: RouterConfig,
    /// Where escalations go, if anywhere, and the loop's queue to it.
    l4: Option<Arc<dyn ati_l4::Escalator>>,
    handoff: Option<Handoff>,
    servers: ServerCounters,
}

/// The router's settings in `cfg` (τ_conf, the escalation's round trip, deadline and cost).
pub fn router_config(cfg: &crate::config::Config) -> RouterConfig {
    let e = &cfg.escalation;
    RouterConfig {
        tau_conf: cfg.router.tau_conf,
        gate: Default::default(),
        rtt_ms: e.rtt_ms,
        l4_inference_ms: e.l4_inference_ms,
        deadline_ms: e.deadline_ms,
        cost: e.cost,
    }
}

impl Hub {
    /// A hub over `modalities`, with the router and escalation settings of `cfg`, escalating to
    /// `l4` if given (its dispatcher starts on the current tokio runtime). Returns the decision
    /// log's queue for its writer ([`DecisionLog::write`]).
    pub fn new(
        modalities: Vec<Arc<Modality>>,
        store: Store,
        clock: Arc<dyn ati_core::Clock>,
        run: RunId,
        bus: Arc<Bus>,
        cfg: &crate::config::Config,
        l4: Option<Arc<dyn ati_l4::Escalator>>,
    ) -> (Self, mpsc::Receiver<LogRow>) {
        let (decisions, rx) = DecisionLog::new(crate::decisions::QUEUE);
        let handoff = l4.clone().map(|l4| Handoff::start(l4, clock.clone(), &cfg.escalation));
        let hub = Self {
            modalities,
            store,
            clock,
            run,
            decisions,
            escalation: cfg.escalation.clone(),
            router: router_config(cfg),
            started: std::time::Instant::now(),
            bus,
            l4,
            handoff,
            servers: ServerCounters::default(),
        };
        (hub, rx)
    }

    pub fn modalities(&self) -> &[Arc<Modality>] {
        &self.modalities
    }

    pub fn find(&self, name: &str) -> Option<(usize, &Arc<Modality>)> {
        self.modalities.iter().enumerate().find(|(_, m)| m.name == name)
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The loop's clock (simulated under `--sim-time`).
    pub fn clock(&self) -> &Arc<dyn ati_core::Clock> {
        &self.clock
    }

    /// This run's id in the store.
    pub fn run(&self) -> RunId {
        self.run
    }

    pub fn decisions(&self) -> &DecisionLog {
        &self.decisions
    }

    /// `[escalation]`: the budget and round trip an escalation gets.
    pub fn escalation(&self) -> &EscalationConfig {
        &self.escalation
    }

    pub fn router(&self) -> &RouterConfig {
        &self.router
    }

    pub fn bus(&self) -> &Arc<Bus> {
        &self.bus
    }

    pub fn l4(&self) -> Option<&Arc<dyn ati_l4::Escalator>> {
        self.l4.as_ref()
    }

    /// The escalation dispatcher's queue (lock-free; the loop never waits on it).
    pub fn handoff(&self) -> Option<&Handoff> {
        self.handoff.as_ref()
    }

    pub fn servers(&self) -> &ServerCounters {
        &self.servers
    }

    /// Time since the hub was made (the daemon's uptime), wall clock.
    pub fn uptime(&self) -> std::time::Duration {
        self.started.elapsed()
    }

    /// [`Hub::uptime`] in whole milliseconds.
    pub fn uptime_ms(&self) -> u64 {
        self.started.elapsed().as_millis() as u64
    }
}

#[cfg(test)]
mod live_tests {
    use super::*;
    use ati_core::Timestamp;
    use ati_core::calibration::{Consolidation, Mode, Strategy};
    use ati_core::envelope::KnobView;
    use ati_core::envelope::SettingView;
    use ati_core::{Reflex, devices};
    use ati_runtime::scripted::Scripted;
    use ati_runtime::{LoopConfig, ModalitySpec};

    fn modality() -> Modality {
        let (name, spec) = devices::ALL.iter().find(|(n, _)| *n == "sim-camera").unwrap();
        let reflex = Reflex::from_toml_str_with(name, spec, crate::backends::RULES).unwrap();
        let lc = LoopConfig {
            strategy: Strategy::default(),
            seed: 1,
            mode: Mode::Learn,
            consolidation: Consolidation::default(),
        };
        let control = EpisodeLoop::new(name.to_string(), reflex.clone(), &lc).unwrap();
        let backend = Box::new(Scripted::new(reflex.envelope().clone(), 3.0, 30.0, 1));
        Modality::new(ati_runtime::Modality::new(
            &ModalitySpec { name: "camera".into(), ..ModalitySpec::default() },
            control,
            backend,
        ))
    }

    fn event(frame: u64, estop: bool) -> Event {
        Event {
            at: Timestamp(frame * 33_333_333),
            frame,
            readings: vec![100.0, 1.0, 1.0],
            view: SettingView::new(
                &[
                    KnobView { index: 3, value: 0.01, asked_index: 3, asked_value: 0.01, clamped: 0 },
                    KnobView { index: 5, value: 400.0, asked_index: 4, asked_value: 200.0, clamped: 0 },
                ],
                u8::from(estop),
            ),
            context: 7,
            arm: 4,
            qv: None,
            l3: None,
            detections: Vec::new(),
            route: None,
            l4: None,
            image: None,
            trace: None,
        }
    }

    #[test]
    fn the_live_view_keeps_about_ten_ticks_a_second_and_every_estop() {
        let m = modality();
        for f in 0..300 {
            m.record_live(&event(f, f == 31));
        }
        let live = m.live();
        // 30 fps → every 3rd tick, plus the e-stop at tick 31.
        assert_eq!(live.points.len(), 101);
        assert!(live.points.iter().any(|p| p.frame == 31 && p.estop));
        assert_eq!(
            live.points.back().map(|p| (p.setting.clone(), p.baseline.clone())),
            Some((vec![0.01, 400.0], vec![0.01, 200.0]))
        );
    }

    #[test]
    fn a_frame_is_copied_only_while_a_page_watches() {
        let m = modality();
        assert!(!m.frame_watched(10_000), "never asked");
        m.frame_wanted_ms.store(10_000, Ordering::Relaxed);
        assert!(m.frame_watched(12_000));
        assert!(!m.frame_watched(10_000 + FRAME_WATCH_MS), "asked too long ago");
        let image = Some(Arc::new(RgbImage { width: 2, height: 1, rgb: vec![1, 2, 3, 4, 5, 6] }));
        m.record_live(&Event { image, ..event(1, false) });
        assert_eq!(m.live().frame.as_ref().map(|f| (f.frame, f.image.rgb.len())), Some((1, 6)));
    }

    #[test]
    fn rerun_gets_a_frame_at_its_rate_and_none_when_off() {
        let m = modality();
        let wanted = |m: &Modality| (0..10u64).filter(|f| m.image_wanted(0, f * 100_000_000)).count();
        assert_eq!(wanted(&m), 0, "Rerun off, no page watching");
        // 2 frames a second of a 10 fps camera: ticks 0 and 5 of the first second.
        m.trace_every_ns.store(500_000_000, Ordering::Relaxed);
        let due: Vec<u64> = (0..10u64).filter(|f| m.image_wanted(0, f * 100_000_000)).collect();
        assert_eq!(due, [0, 5]);
        // A page watching gets every frame.
        m.frame_wanted_ms.store(1, Ordering::Relaxed);
        assert!((10..20u64).all(|f| m.image_wanted(2, f * 100_000_000)));
    }

    #[test]
    fn pacing_keeps_its_schedule_when_ticks_miss_it() {
        // Frames every 3rd tick of 30 fps, from tick 2, paced to 2 a second: one per 15 ticks
        // over 10 s (20), not one per 18 (a schedule restarted at each frame would drift).
        let mut next = 0;
        let sent = (0..300u64).filter(|t| t % 3 == 2).filter(|t| pace(&mut next, t * 33_333_333, 500_000_000)).count();
        assert_eq!(sent, 20);
        // After a long gap the schedule restarts from now rather than firing to catch up.
        let mut next = 0;
        let sent: Vec<u64> = [0u64, 10, 11, 12, 20].into_iter().filter(|&t| pace(&mut next, t, 2)).collect();
        assert_eq!(sent, [0, 10, 12, 20]);
        assert!(!pace(&mut 0, 5, 0), "every 0: never");
    }
}
