//! A backend added in one file, outside the daemon: a heater whose power L1 caps by temperature
//! and L2 tunes for comfort. It goes through the registry and the runtime's one loop on a
//! simulated clock, like every modality of `atid serve`.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ati_core::calibration::{Consolidation, Mode, Strategy};
use ati_core::{Enforced, Envelope, Reflex, SimClock, Timestamp};
use ati_runtime::schedule::{self, Time};
use ati_runtime::{
    Backend, BackendError, BackendKind, BuildContext, Bus, Capabilities, EpisodeLoop, LoopConfig, Modality,
    ModalitySpec, Observation, PayloadKind, Registry, RouterConfig,
};
use serde::Deserialize;

const HEATER: &str = r#"
knob_order = ["power"]

[device]
name = "toy-heater"
modality = "heater"
description = "A heater: L1 caps its power as the room warms; L2 learns the comfortable setting."

[signals.temp]
unit = "1"
range = [-20.0, 60.0]

[knobs.power]
unit = "1"
grid = { linear = { min = 0.0, max = 10.0, step = 1.0 } }
default = 5.0

[bounds.power.max]     # hot room: less power allowed
signal = "temp"
unit = "1"
trend = "non_increasing"
points = [[0.0, 10.0], [30.0, 4.0]]

[reflex]
rule = "hold"

[calibration]
arms = { knobs = ["power"], offsets = [-2, -1, 0, 1, 2] }

[[calibration.dims]]
name = "temp"
signals = ["temp"]
edges = [[15.0]]
"#;

/// `source = { kind = "heater", room = 10.0 }`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HeaterConfig {
    room: f64,
}

struct Heater {
    envelope: Envelope,
    room: f64,
    power: f64,
    /// The reading given this tick (NaN when the sensor broke).
    reading: f64,
    comfort: Vec<f64>,
    /// Every power the heater was given, with the temperature it was given at.
    applied: Applied,
}

/// (reading, power) per tick.
type Applied = Arc<Mutex<Vec<(f64, f64)>>>;
static APPLIED: Mutex<Option<Applied>> = Mutex::new(None);

impl BackendKind for Heater {
    const KIND: &'static str = "heater";
    const ABOUT: &'static str = "a toy heater";
    type Config = HeaterConfig;

    fn build(c: HeaterConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let applied = Arc::new(Mutex::new(Vec::new()));
        *APPLIED.lock().unwrap() = Some(applied.clone());
        Ok(Box::new(Heater {
            envelope: ctx.reflex.envelope().clone(),
            room: c.room,
            power: 5.0,
            reading: f64::NAN,
            comfort: Vec::new(),
            applied,
        }))
    }
}

impl Backend for Heater {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: Self::KIND,
            period: Duration::from_millis(100),
            ticks_per_episode: 10,
            payload: PayloadKind::None,
            l3: None,
            publishes: Vec::new(),
            trace: None,
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        // The room warms with the power, and every 50th reading is a broken sensor.
        self.reading = if tick % 50 == 49 { f64::NAN } else { self.room + 2.0 * self.power };
        out[0] = self.reading;
        Ok(true)
    }

    fn actuate(&mut self, _tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
        let v = self.envelope.values(setting.setting())[0];
        self.applied.lock().unwrap().push((self.reading, v));
        self.power = v;
        // Comfort peaks at 21 degrees.
        self.comfort.push(1.0 - ((self.room + 2.0 * v) - 21.0).abs() / 20.0);
        Ok(Observation::default())
    }

    fn end_episode(&mut self) -> Option<f64> {
        let n = self.comfort.len();
        (n > 0).then(|| std::mem::take(&mut self.comfort).iter().sum::<f64>() / n as f64)
    }
}

#[test]
fn a_toy_backend_runs_through_the_one_loop() {
    let mut registry = Registry::new();
    registry.add::<Heater>();
    let source: toml::Table = toml::from_str("kind = \"heater\"\nroom = 10.0").unwrap();
    let bad: toml::Table = toml::from_str("kind = \"heater\"\nroom = \"warm\"").unwrap();
    assert!(
        registry.check(&bad).unwrap_err().to_string().starts_with("source.heater:"),
        "a bad config names the backend"
    );
    let unknown: toml::Table = toml::from_str("kind = \"oven\"").unwrap();
    assert!(registry.check(&unknown).unwrap_err().to_string().contains("have: heater"));

    let reflex = Reflex::from_toml_str("heater.toml", HEATER).unwrap();
    let lc = LoopConfig {
        strategy: Strategy::Ucb1 { c: 0.2 },
        seed: 1,
        mode: Mode::Learn,
        consolidation: Consolidation::default(),
    };
    let control = EpisodeLoop::new("heater.toml".into(), reflex.clone(), &lc).unwrap();
    let bus = Arc::new(Bus::default());
    let resolve = |p: &std::path::Path| Ok(p.to_path_buf());
    let ctx = BuildContext {
        name: "heater",
        reflex: &reflex,
        seed: 1,
        reward_alpha: 0.9,
        bus: bus.clone(),
        resolve: &resolve,
    };
    let backend = registry.build(&source, &ctx).unwrap();
    let m = Modality::new(&ModalitySpec { name: "heater".into(), ..ModalitySpec::default() }, control, backend);
    let router = RouterConfig {
        tau_conf: 0.5,
        gate: Default::default(),
        rtt_ms: 0.0,
        l4_inference_ms: 0.0,
        deadline_ms: 0.0,
        cost: 0.0,
    };

    let clock = SimClock::new(Timestamp::ZERO);
    let stop = AtomicBool::new(false);
    let (mut rows, mut faults, mut ticks) = (Vec::new(), 0, 0);
    schedule::run(&[m.caps.period], Time::Sim(&clock), &stop, Some(Timestamp::from_secs_f64(200.0)), |slot| {
        let t = m.tick(slot.tick, slot.due, &bus, &router);
        ticks += 1;
        if let Some(s) = &t.step {
            faults += usize::from(s.fault.is_some());
        }
        rows.extend(t.ended);
    });
    assert_eq!(ticks, 2000, "10 Hz for 200 s on the simulated clock");
    assert_eq!(rows.len(), 199, "one decision per finished 10-tick episode (the last is in progress)");
    assert!(faults >= 39, "broken readings were held, not fatal: {faults}");
    assert!(rows.iter().all(|r| r.reward.is_some_and(|x| x.is_finite())));
    // Nothing reached the heater outside L1's envelope: power ≤ the cap at the temperature.
    let applied = APPLIED.lock().unwrap().clone().unwrap();
    let applied = applied.lock().unwrap();
    assert_eq!(applied.len(), ticks, "every tick actuated (held readings included)");
    for &(temp, p) in applied.iter().filter(|a| a.0.is_finite()) {
        let cap = (10.0 - 0.2 * temp).clamp(4.0, 10.0);
        assert!(p <= cap + 1e-9, "power {p} at {temp} degrees exceeds the cap {cap}");
    }
    // L2 learned: it settled on settings near comfort (21 degrees at room 10: power ≈ 5.5).
    let late: Vec<f64> = applied[1500..].iter().map(|a| a.1).collect();
    let mean = late.iter().sum::<f64>() / late.len() as f64;
    assert!((4.0..=7.0).contains(&mean), "late mean power {mean}");
    let control = m.control();
    let pulls: u32 =
        (0..control.l2.bandit.contexts()).flat_map(|c| control.l2.bandit.stats(c).iter().map(|s| s.pulls)).sum();
    assert_eq!(pulls as usize, 199, "every episode's reward was credited to an arm");
}
