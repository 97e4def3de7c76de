//! The scripted backend: readings only, for a device without a simulator. The paper's closed
//! track as a deterministic function of time — laps of `lap_s` seconds, alternating bright and
//! dark light, cornering rotation and chassis vibration. There is no sensor behind it: the
//! enforced setting is only reported.

use std::time::Duration;

use ati_core::rng::Rng;
use ati_core::{Enforced, Envelope, Timestamp};
use serde::Deserialize;

use crate::backend::{Backend, BackendError, Capabilities, Observation, PayloadKind};
use crate::registry::{BackendKind, BuildContext};

/// `source = { kind = "scripted" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptedConfig {
    #[serde(default = "lap_s")]
    pub lap_s: f64,
    #[serde(default = "hz")]
    pub rate_hz: f64,
    /// Fault injection: panic on this tick (to test how the daemon handles a failing loop).
    #[serde(default)]
    pub panic_at_tick: Option<u64>,
}

fn lap_s() -> f64 {
    3.0
}
fn hz() -> f64 {
    30.0
}

pub struct Scripted {
    pub lap_s: f64,
    pub bright_lux: f64,
    pub dark_lux: f64,
    period: Duration,
    envelope: Envelope,
    rng: Rng,
    panic_at_tick: Option<u64>,
}

impl BackendKind for Scripted {
    const KIND: &'static str = "scripted";
    const ABOUT: &'static str =
        "scripted readings (the paper's track: alternating light, cornering, vibration), no sensor";
    type Config = ScriptedConfig;

    fn check(c: &ScriptedConfig) -> Result<(), (String, String)> {
        if !(c.lap_s.is_finite() && c.lap_s > 0.0) {
            return Err(("lap_s".into(), format!("must be > 0, got {}", c.lap_s)));
        }
        if !(c.rate_hz.is_finite() && (0.1..=10_000.0).contains(&c.rate_hz)) {
            return Err(("rate_hz".into(), format!("must be in 0.1..=10000, got {}", c.rate_hz)));
        }
        Ok(())
    }

    fn build(c: ScriptedConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let mut s = Scripted::new(ctx.reflex.envelope().clone(), c.lap_s, c.rate_hz, ctx.seed);
        s.panic_at_tick = c.panic_at_tick;
        Ok(Box::new(s))
    }
}

impl Scripted {
    pub fn new(envelope: Envelope, lap_s: f64, rate_hz: f64, seed: u64) -> Self {
        Self {
            lap_s,
            bright_lux: 150.0,
            dark_lux: 10.0,
            period: Duration::from_secs_f64(1.0 / rate_hz),
            envelope,
            rng: Rng::seed(seed),
            panic_at_tick: None,
        }
    }

    /// One reading per signal of the envelope, in its order and canonical units.
    pub fn readings_at(&mut self, t_s: f64, out: &mut [f64]) {
        let phase = (t_s / self.lap_s).fract() * std::f64::consts::TAU;
        let lap = (t_s / self.lap_s).max(0.0) as u64;
        for (s, o) in self.envelope.signals().iter().zip(out.iter_mut()) {
            let v = match s.name.as_str() {
                "lux" => {
                    let base = if lap.is_multiple_of(2) { self.bright_lux } else { self.dark_lux };
                    base * (1.0 + 0.05 * self.rng.normal())
                }
                "acc" => (1.2 + 0.8 * (2.0 * phase).sin().abs() + 0.3 * self.rng.normal()).abs(),
                "gyro" => (0.4 + 0.5 * phase.sin().max(0.0) + 0.05 * self.rng.normal()).abs(),
                _ => s.min,
            };
            *o = v.clamp(s.min, s.max);
        }
    }
}

impl Backend for Scripted {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: Self::KIND,
            period: self.period,
            ticks_per_episode: (self.lap_s / self.period.as_secs_f64()).round().max(1.0) as u64,
            payload: PayloadKind::None,
            l3: None,
            publishes: Vec::new(),
            trace: None,
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        #[allow(clippy::panic)] // the configured fault
        if self.panic_at_tick == Some(tick) {
            panic!("scripted fault: panic_at_tick = {tick}");
        }
        self.readings_at(tick as f64 * self.period.as_secs_f64(), out);
        Ok(true)
    }

    fn actuate(&mut self, _tick: u64, _setting: Enforced) -> Result<Observation, BackendError> {
        Ok(Observation::default())
    }

    fn end_episode(&mut self) -> Option<f64> {
        None
    }
}
