//! A modality: its [`EpisodeLoop`] (L1/L2 state) and its [`Backend`], each behind its own lock,
//! and [`Modality::tick`], the one step that the daemon, the benches and the tests run.
//!
//! Lock order: backend, then loop. The loop lock is held for one decision (microseconds); the
//! backend lock for a tick's sensing (a render, L3). A control-plane call takes only the loop
//! lock, and a client's payload is analysed through the backend's [`Analyse`] without either.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use ati_core::envelope::SettingView;
use ati_core::router::frame::{Conditions, FrameInputs, QualityGate, Route, route};
use ati_core::{Readings, Timestamp};

use crate::backend::{Analyse, Backend, Capabilities, Gauges, Observation};
use crate::bus::Bus;
use crate::episode::{DecisionRow, EpisodeLoop};
use crate::raw::{RawStatus, RawTick, Replayable};
use crate::waits::WaitCounter;

/// The router's inputs that do not come from the frame (§3.4).
#[derive(Debug, Clone, Copy)]
pub struct RouterConfig {
    /// Accept L3 when its confidence exceeds this (τ_conf); u(x) = 1 − confidence.
    pub tau_conf: f64,
    pub gate: QualityGate,
    pub rtt_ms: f64,
    pub l4_inference_ms: f64,
    pub deadline_ms: f64,
    pub cost: f64,
}

impl RouterConfig {
    /// §3.4 on one observation; `deadline_ms`/`rtt_ms` > 0 override the configured ones.
    pub fn route(
        &self,
        now: Timestamp,
        qv: &ati_core::QualityVector,
        confidence: f64,
        deadline_ms: f64,
        rtt_ms: f64,
    ) -> (Route, Conditions) {
        let ns = |v: f64| (v.max(0.0) * 1e6) as u64;
        let deadline_ms = if deadline_ms > 0.0 { deadline_ms } else { self.deadline_ms };
        let rtt_ms = if rtt_ms > 0.0 { rtt_ms } else { self.rtt_ms };
        let uncertainty = 1.0 - confidence.clamp(0.0, 1.0);
        route(&FrameInputs {
            uncertainty,
            tau: 1.0 - self.tau_conf,
            blinded: self.gate.blinded(qv),
            now,
            rtt_ns: ns(rtt_ms),
            l4_inference_ns: ns(self.l4_inference_ms),
            deadline: Timestamp(now.0.saturating_add(ns(deadline_ms))),
            expected_benefit: uncertainty,
            cost: self.cost,
        })
    }
}

/// How a modality is wired.
#[derive(Debug, Clone, Default)]
pub struct ModalitySpec {
    pub name: String,
    /// Take the readings of the same names from this modality's published readings (the
    /// camera's acc/gyro from the IMU), one tick late.
    pub signals_from: Option<String>,
    /// Modalities its backend reads on the bus (from the registry's check of its source).
    pub links: Vec<String>,
}

/// What one tick did.
#[derive(Debug, Clone)]
pub struct Tick {
    pub tick: u64,
    pub at: Timestamp,
    /// The scene (episode number), for dropping L4 answers about an older one.
    pub scene: u64,
    /// The episode that ended before this tick, with its reward.
    pub ended: Option<DecisionRow>,
    /// `None`: nothing was decided (no sample due, or no good reading yet).
    pub step: Option<StepReport>,
    pub obs: Observation,
    pub route: Option<(Route, Conditions)>,
    /// The backend failed this tick (sampling or actuation); the loop goes on.
    pub error: Option<String>,
    /// Input the backend has dropped so far ([`Backend::dropped`]).
    pub dropped: u64,
    /// The tick's raw input, when the modality is being recorded ([`Modality::record`]).
    pub raw: Option<RawTick>,
}

/// The decision part of a tick.
#[derive(Debug, Clone)]
pub struct StepReport {
    pub readings: Vec<f64>,
    /// The enforced setting against L1's own baseline (before L2's offsets and the bounds), what
    /// L1 clamped, and the signals over a kinematic limit (L1's e-stop).
    pub view: SettingView,
    pub context: u16,
    pub arm: u16,
    pub fault: Option<String>,
}

pub struct Modality {
    pub name: String,
    pub caps: Capabilities,
    control: Mutex<EpisodeLoop>,
    backend: Mutex<Box<dyn Backend>>,
    analyser: Option<Arc<dyn Analyse>>,
    gauges: Option<Arc<dyn Gauges>>,
    /// (signal index, topic) of readings taken from another modality.
    borrowed: Vec<(usize, String)>,
    /// (signal index, topic) this modality's readings are published under.
    published: Vec<(usize, String)>,
    links: Vec<String>,
    /// Signals in the envelope (fixed at construction).
    signals: usize,
    /// Waits of [`Modality::tick`] on the control lock (held by the control plane for a decision
    /// or a table edit) and on the backend lock.
    pub waits: TickWaits,
    /// Set by [`Modality::record`]: every tick carries its raw input.
    recording: AtomicBool,
}

/// The loop's waits inside [`Modality::tick`], per lock.
#[derive(Debug, Default)]
pub struct TickWaits {
    pub control: WaitCounter,
    pub backend: WaitCounter,
}

impl Modality {
    pub fn new(spec: &ModalitySpec, control: EpisodeLoop, backend: Box<dyn Backend>) -> Self {
        let env = control.reflex.envelope();
        let published = env.signals().iter().enumerate().map(|(i, s)| (i, Bus::topic(&spec.name, &s.name))).collect();
        let borrowed = match &spec.signals_from {
            Some(from) => env.signals().iter().enumerate().map(|(i, s)| (i, Bus::topic(from, &s.name))).collect(),
            None => Vec::new(),
        };
        let caps = backend.capabilities();
        let analyser = backend.analyser();
        let gauges = backend.gauges();
        let links = spec.links.iter().chain(&spec.signals_from).cloned().collect();
        let signals = env.signals().len();
        Self {
            name: spec.name.clone(),
            caps,
            control: Mutex::new(control),
            backend: Mutex::new(backend),
            analyser,
            gauges,
            borrowed,
            published,
            links,
            signals,
            waits: TickWaits::default(),
            recording: AtomicBool::new(false),
        }
    }

    /// Starts recording: from the next tick on, [`Tick::raw`] holds what the backend consumed.
    /// `None` (and nothing recorded): the backend cannot be recorded.
    pub fn record(&self) -> Option<Replayable> {
        let r = self.backend().record();
        self.recording.store(r.is_some(), Ordering::Relaxed);
        r
    }

    /// L1/L2 state. Every update under this lock is a whole step, so a poisoned lock (a panic
    /// elsewhere) is taken over rather than propagated.
    pub fn control(&self) -> MutexGuard<'_, EpisodeLoop> {
        self.control.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The backend (held for a tick's sensing).
    pub fn backend(&self) -> MutexGuard<'_, Box<dyn Backend>> {
        self.backend.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The modalities this one reads from on the bus.
    pub fn links(&self) -> &[String] {
        &self.links
    }

    pub fn analyser(&self) -> Option<&Arc<dyn Analyse>> {
        self.analyser.as_ref()
    }

    /// The backend's gauges (read without its lock).
    pub fn gauges(&self) -> Option<&Arc<dyn Gauges>> {
        self.gauges.as_ref()
    }

    /// One tick: episode boundary (reward → L2, consolidation), readings, L1/L2, the sensor,
    /// the router on what L3 said.
    pub fn tick(&self, tick: u64, now: Timestamp, bus: &Bus, router: &RouterConfig) -> Tick {
        let tpe = self.caps.ticks_per_episode.max(1);
        let mut out = Tick {
            tick,
            at: now,
            scene: tick / tpe,
            ended: None,
            step: None,
            obs: Observation::default(),
            route: None,
            error: None,
            dropped: 0,
            raw: None,
        };
        let recording = self.recording.load(Ordering::Relaxed);
        let mut backend = self.waits.backend.lock(&self.backend);
        if tick > 0 && tick.is_multiple_of(tpe) {
            out.ended = self.end_with(&mut backend, now);
        }
        let mut values = vec![f64::NAN; self.signals];
        let sampled = backend.sample(tick, now, &mut values);
        out.dropped = backend.dropped();
        let raw = |backend: &mut Box<dyn Backend>, status: RawStatus, readings: &[f64]| {
            recording.then(|| RawTick { tick, at: now, status, readings: readings.to_vec(), input: backend.take_raw() })
        };
        match sampled {
            Ok(true) => {}
            Ok(false) => {
                out.raw = raw(&mut backend, RawStatus::Nothing, &[]);
                return out;
            }
            Err(e) => {
                out.raw = raw(&mut backend, RawStatus::Error(e.to_string()), &[]);
                out.error = Some(e.to_string());
                return out;
            }
        }
        let sampled_values = if recording { values.clone() } else { Vec::new() };
        for (i, topic) in &self.borrowed {
            if let Some(v) = bus.scalar(topic) {
                values[*i] = v;
            }
        }
        let (step, report) = {
            let mut control = self.waits.control.lock(&self.control);
            let Some(step) = control.tick(now, &values) else {
                drop(control);
                out.raw = raw(&mut backend, RawStatus::Sampled, &sampled_values);
                return out;
            };
            let report = StepReport {
                readings: values,
                view: control.reflex.envelope().view(&step.baseline, &step.enforcement),
                context: step.choice.context,
                arm: step.choice.arm,
                fault: step.fault.as_ref().map(|e| e.to_string()),
            };
            (step, report)
        };
        self.publish(bus, &step.readings);
        out.step = Some(report);
        match backend.actuate(tick, step.enforcement.enforced) {
            Ok(obs) => out.obs = obs,
            Err(e) => out.error = Some(e.to_string()),
        }
        out.raw = raw(&mut backend, RawStatus::Sampled, &sampled_values);
        drop(backend);
        if let (Some(qv), Some(a)) = (&out.obs.qv, &out.obs.l3) {
            out.route = Some(router.route(now, qv, f64::from(a.confidence), 0.0, 0.0));
        }
        out
    }

    fn publish(&self, bus: &Bus, r: &Readings) {
        for (i, topic) in &self.published {
            bus.publish(topic, &[r.get(*i)]);
        }
    }

    /// Ends the episode in progress without a reward (at shutdown).
    pub fn finish(&self, now: Timestamp) -> Option<DecisionRow> {
        self.control().end_episode(now, None)
    }

    /// Ends the episode in progress now, with the backend's reward, as the next episode
    /// boundary would (which then finds none to end): for a caller that changes L2 or the
    /// sensor's mode between episodes and wants the episode credited before it does.
    pub fn end_episode(&self, now: Timestamp) -> Option<DecisionRow> {
        let mut backend = self.waits.backend.lock(&self.backend);
        self.end_with(&mut backend, now)
    }

    fn end_with(&self, backend: &mut Box<dyn Backend>, now: Timestamp) -> Option<DecisionRow> {
        let reward = backend.end_episode();
        self.waits.control.lock(&self.control).end_episode(now, reward)
    }
}
