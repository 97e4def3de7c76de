//! The IMU as a runtime backend.
//!
//! `source = { kind = "sim_imu", of = "camera" }`: an IMU riding a simulated camera's track. Each
//! tick it takes the 3-axis sample the camera's track published on the bus
//! (`camera/imu_sample`), gives L1 its readings (|linear acceleration|, |angular rate|: the
//! kinematic limits and the motion context), and after L1 has enforced the filter's gain it
//! bias-corrects the gyro and updates the filter. Its episode reward is the front end's
//! no-ground-truth innovation score.

use std::time::Duration;

use ati_core::{Enforced, SensorControl, Timestamp};
use ati_runtime::bus::IMU_SAMPLE;
use ati_runtime::{Backend, BackendError, BackendKind, BuildContext, Bus, Capabilities, Observation, PayloadKind};
use nalgebra::Vector3;
use serde::Deserialize;
use std::sync::Arc;

use crate::filter::{FilterKind, Sample};
use crate::modality::ImuFrontEnd;

/// `source = { kind = "sim_imu", of = "camera" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimImuConfig {
    /// The modality whose track it rides (it must publish `imu_sample`, as `sim_camera` does).
    pub of: String,
    /// The rate at which that modality publishes samples.
    #[serde(default = "thirty")]
    pub rate_hz: f64,
    /// madgwick | mahony | complementary.
    #[serde(default = "madgwick")]
    pub filter: String,
    /// Ticks per L2 episode (one second at 30 Hz).
    #[serde(default = "thirty_ticks")]
    pub episode_ticks: u64,
}

fn thirty() -> f64 {
    30.0
}
fn thirty_ticks() -> u64 {
    30
}
fn madgwick() -> String {
    "madgwick".into()
}

fn filter_kind(name: &str) -> Option<FilterKind> {
    match name {
        "madgwick" => Some(FilterKind::Madgwick),
        "mahony" => Some(FilterKind::Mahony { ki: 0.05 }),
        "complementary" => Some(FilterKind::Complementary),
        _ => None,
    }
}

pub struct SimImuBackend {
    pub front: ImuFrontEnd,
    period: Duration,
    episode_ticks: u64,
    bus: Arc<Bus>,
    topic: String,
    /// The sample read this tick, filtered once L1 has set the gain.
    current: Option<Sample>,
    signals: Vec<String>,
}

impl BackendKind for SimImuBackend {
    const KIND: &'static str = "sim_imu";
    const ABOUT: &'static str = "an IMU riding a simulated camera's track (orientation filter; L2 tunes its gain)";
    type Config = SimImuConfig;

    fn check(c: &SimImuConfig) -> Result<(), (String, String)> {
        if filter_kind(&c.filter).is_none() {
            return Err(("filter".into(), format!("`{}`: expected madgwick, mahony or complementary", c.filter)));
        }
        if !(c.rate_hz.is_finite() && (1.0..=10_000.0).contains(&c.rate_hz)) {
            return Err(("rate_hz".into(), format!("must be in 1..=10000, got {}", c.rate_hz)));
        }
        if c.episode_ticks == 0 {
            return Err(("episode_ticks".into(), "must be at least 1".into()));
        }
        Ok(())
    }

    fn links(c: &SimImuConfig) -> Vec<(String, &'static str)> {
        vec![(c.of.clone(), IMU_SAMPLE)]
    }

    fn build(c: SimImuConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let kind = filter_kind(&c.filter).ok_or_else(|| BackendError::config("filter", c.filter.clone()))?;
        let env = ctx.reflex.envelope();
        let front = ImuFrontEnd::new(env.device(), ctx.reflex, kind).map_err(|e| BackendError::config("device", e.to_string()))?;
        Ok(Box::new(Self {
            front,
            period: Duration::from_secs_f64(1.0 / c.rate_hz),
            episode_ticks: c.episode_ticks,
            bus: ctx.bus.clone(),
            topic: Bus::topic(&c.of, IMU_SAMPLE),
            current: None,
            signals: env.signals().iter().map(|s| s.name.clone()).collect(),
        }))
    }
}

impl Backend for SimImuBackend {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: Self::KIND,
            period: self.period,
            ticks_per_episode: self.episode_ticks,
            payload: PayloadKind::None,
            l3: None,
            publishes: Vec::new(),
        }
    }

    fn sample(&mut self, _tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        let Some(v) = self.bus.take(&self.topic) else { return Ok(false) };
        let [t_s, gx, gy, gz, ax, ay, az] = v[..] else {
            return Err(BackendError::Device(format!("{}: expected 7 values, got {}", self.topic, v.len())));
        };
        let s = Sample { t_s, gyro: Vector3::new(gx, gy, gz), acc: Vector3::new(ax, ay, az), mag: None };
        let [acc, gyro] = self.front.readings(&s);
        for (name, o) in self.signals.iter().zip(out.iter_mut()) {
            match name.as_str() {
                "acc" => *o = acc,
                "gyro" => *o = gyro,
                _ => {}
            }
        }
        self.current = Some(s);
        Ok(true)
    }

    fn actuate(&mut self, _tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
        self.front.device.apply(setting).map_err(BackendError::device)?;
        if let Some(s) = self.current.take() {
            self.front.step(&s);
        }
        Ok(Observation::default())
    }

    fn end_episode(&mut self) -> Option<f64> {
        self.front.take_reward()
    }
}
