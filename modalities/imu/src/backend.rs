//! The IMU as a runtime backend.
//!
//! `source = { kind = "sim_imu", of = "camera" }`: an IMU riding a simulated camera's track. Each
//! tick it takes the 3-axis sample the camera's track published on the bus
//! (`camera/imu_sample`), gives L1 its readings (|linear acceleration|, |angular rate|: the
//! kinematic limits and the motion context), and after L1 has enforced the filter's gain it
//! bias-corrects the gyro and updates the filter. Its episode reward is the front end's
//! no-ground-truth hindcast score (`crate::reward`).

use std::time::Duration;

use ati_core::{Enforced, SensorControl, Timestamp};
use ati_record::Player;
use ati_runtime::bus::IMU_SAMPLE;
use ati_runtime::{
    Backend, BackendError, BackendKind, BuildContext, Bus, Capabilities, Gauge, Gauges, Observation, PayloadKind,
    RawInput, Replayable, Trace, TraceKind,
};
use nalgebra::Vector3;
use serde::Deserialize;
use std::sync::Arc;

use crate::filter::{FilterKind, Sample};
use crate::modality::ImuFrontEnd;
use crate::recording::{Recording, discover};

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

fn check_filter(name: &str) -> Result<FilterKind, (String, String)> {
    filter_kind(name).ok_or_else(|| ("filter".into(), format!("`{name}`: expected madgwick, mahony or complementary")))
}

fn filter_kind(name: &str) -> Option<FilterKind> {
    match name {
        "madgwick" => Some(FilterKind::Madgwick),
        "mahony" => Some(FilterKind::Mahony { ki: 0.05 }),
        "complementary" => Some(FilterKind::Complementary),
        _ => None,
    }
}

/// The part both IMU backends share: a sample's readings for L1, then — once L1 has enforced the
/// filter's gain — the bias-corrected filter update; the episode's hindcast reward.
pub struct ImuSide {
    pub front: ImuFrontEnd,
    current: Option<Sample>,
    signals: Vec<String>,
    /// While recording: the last sample read (every IMU backend is recorded through this).
    record: bool,
    raw: Option<RawInput>,
    /// The filter's attitude after the last update, for `/metrics` and the dashboard.
    attitude: Arc<Attitude>,
}

/// Roll, pitch and yaw of the filter's orientation, degrees, as f64 bits (written by the loop,
/// read by anyone without the backend's lock).
#[derive(Debug, Default)]
pub struct Attitude([std::sync::atomic::AtomicU64; 3]);

impl Attitude {
    fn set(&self, q: &nalgebra::UnitQuaternion<f64>) {
        let (r, p, y) = q.euler_angles();
        for (a, v) in self.0.iter().zip([r, p, y]) {
            a.store(v.to_degrees().to_bits(), std::sync::atomic::Ordering::Relaxed);
        }
    }
}

impl Gauges for Attitude {
    fn read(&self) -> Vec<Gauge> {
        let v = |i: usize| f64::from_bits(self.0[i].load(std::sync::atomic::Ordering::Relaxed));
        vec![
            Gauge {
                name: "attitude_roll_degrees",
                counter: false,
                help: "Roll of the orientation filter's estimate.",
                value: v(0),
            },
            Gauge {
                name: "attitude_pitch_degrees",
                counter: false,
                help: "Pitch of the orientation filter's estimate.",
                value: v(1),
            },
            Gauge {
                name: "attitude_yaw_degrees",
                counter: false,
                help: "Yaw of the orientation filter's estimate (drifts without a magnetometer).",
                value: v(2),
            },
        ]
    }
}

/// How every IMU backend is replayed: its samples through the front end again, with the
/// recorded source's filter.
pub const IMU_REPLAY: Replayable = Replayable { kind: ImuReplayBackend::KIND, keep: &["filter"] };

impl ImuSide {
    fn new(front: ImuFrontEnd, env: &ati_core::Envelope) -> Self {
        Self {
            front,
            current: None,
            signals: env.signals().iter().map(|s| s.name.clone()).collect(),
            record: false,
            raw: None,
            attitude: Arc::default(),
        }
    }

    fn record(&mut self) -> Option<Replayable> {
        self.record = true;
        Some(IMU_REPLAY)
    }

    fn take_raw(&mut self) -> Option<RawInput> {
        self.raw.take()
    }

    /// Writes the sample's readings (|linear acceleration|, |angular rate|) and keeps the sample.
    fn read(&mut self, s: Sample, out: &mut [f64]) {
        let [acc, gyro] = self.front.readings(&s);
        for (name, o) in self.signals.iter().zip(out.iter_mut()) {
            match name.as_str() {
                "acc" => *o = acc,
                "gyro" => *o = gyro,
                _ => {}
            }
        }
        if self.record {
            let (g, a) = (s.gyro, s.acc);
            let mut v = vec![s.t_s, g.x, g.y, g.z, a.x, a.y, a.z];
            if let Some(m) = s.mag {
                v.extend([m.x, m.y, m.z]);
            }
            self.raw = Some(RawInput::Samples(v));
        }
        self.current = Some(s);
    }

    fn actuate(&mut self, setting: Enforced) -> Result<Observation, BackendError> {
        self.front.device.apply(setting).map_err(BackendError::device)?;
        let Some(s) = self.current.take() else { return Ok(Observation::default()) };
        self.front.step(&s);
        let q = self.front.device.filter.quaternion();
        self.attitude.set(&q);
        let c = q.coords;
        Ok(Observation {
            trace: Some(Trace::Orientation([c.x as f32, c.y as f32, c.z as f32, c.w as f32])),
            ..Observation::default()
        })
    }
}

/// The `Backend` methods every IMU backend hands to its [`ImuSide`] (`self.imu`).
macro_rules! imu_side_methods {
    () => {
        fn actuate(&mut self, _tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
            self.imu.actuate(setting)
        }

        fn end_episode(&mut self) -> Option<f64> {
            self.imu.front.take_reward()
        }

        fn record(&mut self) -> Option<Replayable> {
            self.imu.record()
        }

        fn take_raw(&mut self) -> Option<RawInput> {
            self.imu.take_raw()
        }

        fn gauges(&self) -> Option<Arc<dyn Gauges>> {
            Some(self.imu.attitude.clone())
        }
    };
}

pub struct SimImuBackend {
    pub imu: ImuSide,
    period: Duration,
    episode_ticks: u64,
    bus: Arc<Bus>,
    topic: String,
}

impl BackendKind for SimImuBackend {
    const KIND: &'static str = "sim_imu";
    const ABOUT: &'static str = "an IMU riding a simulated camera's track (orientation filter; L2 tunes its gain)";
    type Config = SimImuConfig;

    fn check(c: &SimImuConfig) -> Result<(), (String, String)> {
        check_filter(&c.filter)?;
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
        let front = ImuFrontEnd::new(env.device(), ctx.reflex, kind)
            .map_err(|e| BackendError::config("device", e.to_string()))?;
        Ok(Box::new(Self {
            imu: ImuSide::new(front, env),
            period: Duration::from_secs_f64(1.0 / c.rate_hz),
            episode_ticks: c.episode_ticks,
            bus: ctx.bus.clone(),
            topic: Bus::topic(&c.of, IMU_SAMPLE),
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
            trace: Some(TraceKind::Orientation),
        }
    }

    fn sample(&mut self, _tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        let Some(v) = self.bus.take(&self.topic) else { return Ok(false) };
        let [t_s, gx, gy, gz, ax, ay, az] = v[..] else {
            return Err(BackendError::Device(format!("{}: expected 7 values, got {}", self.topic, v.len())));
        };
        self.imu.read(Sample { t_s, gyro: Vector3::new(gx, gy, gz), acc: Vector3::new(ax, ay, az), mag: None }, out);
        Ok(true)
    }

    imu_side_methods!();
}

/// `source = { kind = "imu_recording", path = "…", episode_s = 1.0, filter = "madgwick" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    /// The folder of one recording (`discover` finds its files by their headers).
    pub path: std::path::PathBuf,
    #[serde(default = "one_s")]
    pub episode_s: f64,
    #[serde(default = "madgwick")]
    pub filter: String,
}

fn one_s() -> f64 {
    1.0
}

/// A recorded IMU, replayed at its own rate through the front end.
pub struct RecordedImuBackend {
    pub imu: ImuSide,
    recording: Recording,
    period: Duration,
    episode_ticks: u64,
    /// Time added per loop through the recording, so sample time never goes backwards.
    span_s: f64,
}

impl BackendKind for RecordedImuBackend {
    const KIND: &'static str = "imu_recording";
    const ABOUT: &'static str = "an IMU recording (x-IMU, NGIMU or EuRoC CSV) replayed at its own rate, looped";
    type Config = RecordingConfig;

    fn check(c: &RecordingConfig) -> Result<(), (String, String)> {
        check_filter(&c.filter)?;
        if !(c.episode_s.is_finite() && (0.1..=60.0).contains(&c.episode_s)) {
            return Err(("episode_s".into(), format!("must be in 0.1..=60 s, got {}", c.episode_s)));
        }
        Ok(())
    }

    fn build(c: RecordingConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let kind = filter_kind(&c.filter).ok_or_else(|| BackendError::config("filter", c.filter.clone()))?;
        let path = ctx.asset("path", &c.path)?;
        let mut found = discover(&path).map_err(|e| BackendError::config("path", e.to_string()))?;
        if found.len() > 1 {
            let names: Vec<&str> = found.iter().map(|r| r.name.as_str()).collect();
            return Err(BackendError::config(
                "path",
                format!(
                    "{} holds {} recordings ({}): name the folder of one",
                    path.display(),
                    found.len(),
                    names.join(", ")
                ),
            ));
        }
        let recording =
            found.pop().ok_or_else(|| BackendError::config("path", format!("{}: no recording", path.display())))?;
        if recording.samples.len() < 2 {
            return Err(BackendError::config("path", format!("{}: fewer than 2 samples", recording.name)));
        }
        let mut dts: Vec<f64> =
            recording.samples.windows(2).map(|w| w[1].t_s - w[0].t_s).filter(|d| *d > 0.0).collect();
        dts.sort_by(f64::total_cmp);
        let dt = dts
            .get(dts.len() / 2)
            .copied()
            .filter(|d| d.is_finite() && *d > 0.0)
            .ok_or_else(|| BackendError::config("path", "sample times do not increase"))?;
        let env = ctx.reflex.envelope();
        let mut front = ImuFrontEnd::new(env.device(), ctx.reflex, kind)
            .map_err(|e| BackendError::config("device", e.to_string()))?;
        front.device.filter.use_mag = recording.has_mag;
        let span_s = recording.samples.last().map_or(0.0, |s| s.t_s) - recording.samples[0].t_s + dt;
        Ok(Box::new(Self {
            imu: ImuSide::new(front, env),
            period: Duration::from_secs_f64(dt),
            episode_ticks: ((c.episode_s / dt).round() as u64).max(1),
            span_s,
            recording,
        }))
    }
}

impl Backend for RecordedImuBackend {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: Self::KIND,
            period: self.period,
            ticks_per_episode: self.episode_ticks,
            payload: PayloadKind::None,
            l3: None,
            publishes: Vec::new(),
            trace: Some(TraceKind::Orientation),
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        let n = self.recording.samples.len() as u64;
        let (pass, i) = (tick / n, (tick % n) as usize);
        let mut s = self.recording.samples[i];
        s.t_s += pass as f64 * self.span_s;
        self.imu.read(s, out);
        Ok(true)
    }

    imu_side_methods!();
}

/// `source = { kind = "imu_replay", path = "DIR/imu.atirec", filter = "madgwick" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuReplayConfig {
    /// An IMU recording (`atid serve --record`).
    pub path: std::path::PathBuf,
    #[serde(default = "madgwick")]
    pub filter: String,
}

/// A recorded IMU replayed on the loop's clock: each recorded sample goes through the front end
/// again, so another policy's filter gain is applied to the same motion.
pub struct ImuReplayBackend {
    pub imu: ImuSide,
    player: Player,
}

impl BackendKind for ImuReplayBackend {
    const KIND: &'static str = "imu_replay";
    const ABOUT: &'static str = "an IMU recording (`atid serve --record`) replayed through the front end and the loop";
    type Config = ImuReplayConfig;

    fn check(c: &ImuReplayConfig) -> Result<(), (String, String)> {
        check_filter(&c.filter).map(|_| ())
    }

    fn build(c: ImuReplayConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let kind = filter_kind(&c.filter).ok_or_else(|| BackendError::config("filter", c.filter.clone()))?;
        let player = Player::open(&ctx.asset("path", &c.path)?).map_err(ati_record::build_error)?;
        let env = ctx.reflex.envelope();
        let signals: Vec<String> = env.signals().iter().map(|s| s.name.clone()).collect();
        if player.header().signals != signals {
            return Err(BackendError::config(
                "path",
                format!("the recording's signals {:?} are not the device's {:?}", player.header().signals, signals),
            ));
        }
        let front = ImuFrontEnd::new(env.device(), ctx.reflex, kind)
            .map_err(|e| BackendError::config("device", e.to_string()))?;
        Ok(Box::new(Self { imu: ImuSide::new(front, env), player }))
    }
}

impl Backend for ImuReplayBackend {
    fn capabilities(&self) -> Capabilities {
        let h = self.player.header();
        Capabilities {
            kind: Self::KIND,
            period: h.period,
            ticks_per_episode: h.ticks_per_episode,
            payload: PayloadKind::None,
            l3: None,
            publishes: Vec::new(),
            trace: Some(TraceKind::Orientation),
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        let t = self.player.at(tick).map_err(BackendError::device)?;
        if !Player::sample(t.as_ref(), &mut [])? {
            return Ok(false);
        }
        let Some(RawInput::Samples(v)) = t.and_then(|t| t.input) else {
            return Err(BackendError::Device(format!("tick {tick}: the recording has readings but no IMU sample")));
        };
        let (s, mag) = match v[..] {
            [t_s, gx, gy, gz, ax, ay, az] => {
                (Sample { t_s, gyro: Vector3::new(gx, gy, gz), acc: Vector3::new(ax, ay, az), mag: None }, false)
            }
            [t_s, gx, gy, gz, ax, ay, az, mx, my, mz] => (
                Sample {
                    t_s,
                    gyro: Vector3::new(gx, gy, gz),
                    acc: Vector3::new(ax, ay, az),
                    mag: Some(Vector3::new(mx, my, mz)),
                },
                true,
            ),
            _ => {
                return Err(BackendError::Device(format!(
                    "tick {tick}: an IMU sample has 7 or 10 values, this one {}",
                    v.len()
                )));
            }
        };
        self.imu.front.device.filter.use_mag = mag;
        self.imu.read(s, out);
        Ok(true)
    }

    imu_side_methods!();
}
