//! The IMU's closed loop. Per sample: readings (|linear acceleration|, |angular rate|) → L1's
//! kinematic limits (an [`EStop`] on the first sample over a bound) and the motion context; the
//! gyro is bias-corrected and the filter updated. Per episode (`episode_s`): L2 picks a gain arm
//! for the context of the previous episode's mean readings, L1 enforces baseline + offset, and only
//! that [`Enforced`] setting reaches the filter. The episode's reward needs no ground truth: the
//! filter's mean hindcast error ([`crate::reward`]: the attitude carried back 1 s by the gyro
//! against the accelerometer where it measured gravity alone), r = 1 / (1 + error in degrees).

use ati_core::calibration::{Choice, Mode};
use ati_core::{Enforced, ReadingError, Reflex, SensorControl, SpecError};
use ati_runtime::{EpisodeLoop, LoopConfig};
use nalgebra::UnitQuaternion;

use crate::G;
use crate::bias::{GyroBias, RestConfig};
use crate::filter::{Filter, FilterKind, Sample};
use crate::reward::{Hindcast, HindcastConfig};

/// The filter as the thing L1 controls: it takes its gain only from an enforced setting.
pub struct FilterGain {
    pub filter: Filter,
    envelope: u64,
    knob: usize,
    grid: Vec<f64>,
}

#[derive(Debug, thiserror::Error)]
#[error("setting enforced by another envelope ({0:016x})")]
pub struct ForeignSetting(u64);

impl SensorControl for FilterGain {
    type Error = ForeignSetting;

    fn apply(&mut self, setting: Enforced) -> Result<(), ForeignSetting> {
        if setting.envelope_id() != self.envelope {
            return Err(ForeignSetting(setting.envelope_id()));
        }
        let i = usize::from(setting.setting().get(self.knob));
        if let Some(g) = self.grid.get(i) {
            self.filter.set_gain(*g);
        }
        Ok(())
    }
}

/// L1's emergency stop: a sample beyond a kinematic limit.
#[derive(Debug, Clone, PartialEq)]
pub struct EStop {
    pub t_s: f64,
    pub sample: u64,
    /// Signals over their limit, with their values.
    pub over: Vec<(String, f64)>,
}

/// One finished episode: L2's choice and its reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRecord {
    pub start_s: f64,
    pub choice: Choice,
    /// The arm the reward was credited to (the one L1 let through most often).
    pub realised: u16,
    pub gain: f64,
    pub reward: Option<f64>,
}

/// What one sample did.
#[derive(Debug, Clone)]
pub struct Step {
    pub q: UnitQuaternion<f64>,
    /// The motion context (0 = still … 4 = violent), what the camera's L1/L2 consume.
    pub motion: u16,
    pub estop: Option<EStop>,
    pub fault: Option<ReadingError>,
    pub episode: Option<EpisodeRecord>,
}

/// The sensor side of the IMU loop, without L2: the readings L1 checks, gyro-bias correction, the
/// filter (which takes its gain only as an [`Enforced`] setting), and the no-ground-truth reward
/// ([`Hindcast`]). [`ImuLoop`] adds L1/L2's episode logic; the daemon drives a front end with its
/// own runtime.
pub struct ImuFrontEnd {
    pub device: FilterGain,
    pub bias: GyroBias,
    /// The reward's score: the current attitude carried back a horizon against the accelerometer.
    pub hindcast: Hindcast,
    last_t: Option<f64>,
}

impl ImuFrontEnd {
    /// A front end for `reflex`'s envelope (it needs a `gain` knob and `acc`, `gyro` signals).
    pub fn new(file: &str, reflex: &Reflex, kind: FilterKind) -> Result<Self, SpecError> {
        let env = reflex.envelope();
        let knob = env
            .knob_index("gain")
            .ok_or_else(|| SpecError::new(file, "knobs", "the IMU envelope needs a `gain` knob"))?;
        for s in ["acc", "gyro"] {
            env.signal_index(s)
                .ok_or_else(|| SpecError::new(file, "signals", format!("the IMU envelope needs a `{s}` signal")))?;
        }
        let grid = env.knobs()[knob].grid.values().to_vec();
        let filter = Filter::new(kind, grid[usize::from(env.defaults().get(knob))]);
        Ok(Self {
            device: FilterGain { filter, envelope: env.id(), knob, grid },
            bias: GyroBias::new(RestConfig::default()),
            hindcast: Hindcast::new(HindcastConfig::default()),
            last_t: None,
        })
    }

    /// |linear acceleration| (the specific force minus gravity at the current attitude estimate)
    /// and |angular rate|, for L1 and the motion context.
    pub fn readings(&self, s: &Sample) -> [f64; 2] {
        let g = crate::filter::gravity_in_body(self.device.filter.quaternion().quaternion()) * G;
        let lin = if self.last_t.is_some() { (s.acc - g).norm() } else { (s.acc.norm() - G).abs() };
        [lin, s.gyro.norm()]
    }

    /// Bias correction and one filter update; feeds the reward's hindcast.
    pub fn step(&mut self, s: &Sample) {
        let gyro = self.bias.observe(s.t_s, &s.gyro, &s.acc);
        let corrected = Sample { gyro, ..*s };
        let dt = self.last_t.map(|t| s.t_s - t);
        self.last_t = Some(s.t_s);
        let stepped = match dt {
            Some(dt) if dt > 0.0 && dt < 1.0 => self.device.filter.update(&corrected, dt).then_some(dt),
            _ => {
                self.device.filter.initialise(&s.acc, s.mag.as_ref());
                None
            }
        };
        self.hindcast.observe(s.t_s, &self.device.filter.quaternion(), &gyro, stepped, &s.acc);
    }

    /// The reward since the last call: 1 / (1 + mean hindcast error in degrees), if one was scored.
    pub fn take_reward(&mut self) -> Option<f64> {
        self.hindcast.take_deg().map(crate::reward::reward)
    }

    /// Restarts the filter's state keeping its enforced gain.
    pub fn reset_filter(&mut self) {
        let f = &self.device.filter;
        let mut fresh = Filter::new(f.kind, f.gain());
        fresh.use_mag = f.use_mag;
        self.device.filter = fresh;
        self.last_t = None;
        self.hindcast.restart();
    }
}

/// The IMU's closed loop over a recording: the front end driven by the runtime's
/// [`EpisodeLoop`] (the one L1/L2 implementation every modality runs: L1 every sample, L2 per
/// episode on the previous episode's mean readings, the reward credited to the arm L1 realised),
/// with episodes of `episode_s` seconds of sample time.
pub struct ImuLoop {
    pub control: EpisodeLoop,
    pub front: ImuFrontEnd,
    pub episode_s: f64,
    /// The episode in progress: its start and L2's choice.
    episode: Option<(f64, Choice)>,
    samples: u64,
    in_estop: bool,
    pub reading_faults: u64,
    pub estops: u64,
}

impl ImuLoop {
    pub fn new(file: &str, reflex: Reflex, kind: FilterKind, l2: &LoopConfig) -> Result<Self, SpecError> {
        let front = ImuFrontEnd::new(file, &reflex, kind)?;
        let control = EpisodeLoop::new(file.to_string(), reflex, l2)?;
        Ok(Self {
            control,
            front,
            episode_s: 1.0,
            episode: None,
            samples: 0,
            in_estop: false,
            reading_faults: 0,
            estops: 0,
        })
    }

    pub fn set_mode(&mut self, m: Mode) {
        self.control.l2.bandit.set_mode(m);
    }

    pub fn gain(&self) -> f64 {
        self.front.device.filter.gain()
    }

    /// Restarts the filter's state (a new recording, a reboot) keeping the enforced gain and what
    /// L2 learned.
    pub fn reset_filter(&mut self) {
        self.front.reset_filter();
    }

    fn finish(&mut self, t_s: f64) -> Option<EpisodeRecord> {
        let (start_s, choice) = self.episode.take()?;
        let reward = self.front.take_reward();
        let row = self.control.end_episode(ati_core::Timestamp::from_secs_f64(t_s.max(0.0)), reward)?;
        let realised = self.control.last_realised().unwrap_or(choice.arm);
        Some(EpisodeRecord { start_s, choice, realised, gain: self.gain(), reward: row.reward })
    }

    /// Ends the episode in progress (at the end of a recording).
    pub fn flush(&mut self) -> Option<EpisodeRecord> {
        let t = self.episode.map_or(0.0, |(s, _)| s + self.episode_s);
        self.finish(t)
    }

    /// One sample through L1 (the kinematic limits, the gain), the bias estimator, L2's episode
    /// logic and the filter. A bad sample is counted and never reaches the filter.
    pub fn push(&mut self, s: &Sample) -> Step {
        self.samples += 1;
        let values = self.front.readings(s);
        let env = self.control.reflex.envelope();
        let named = [("acc", values[0]), ("gyro", values[1])];
        let readings = match env.readings_named(&named) {
            Ok(r) => r,
            Err(e) => {
                self.reading_faults += 1;
                return Step {
                    q: self.front.device.filter.quaternion(),
                    motion: 0,
                    estop: None,
                    fault: Some(e),
                    episode: None,
                };
            }
        };
        let motion = self.control.l2.contexts.context(&readings);
        let mut episode = None;
        if self.episode.is_some_and(|(start, _)| s.t_s - start >= self.episode_s) {
            episode = self.finish(s.t_s);
        }
        let step = self.control.tick(ati_core::Timestamp::from_secs_f64(s.t_s.max(0.0)), readings.values());
        let Some(step) = step else {
            return Step { q: self.front.device.filter.quaternion(), motion, estop: None, fault: None, episode };
        };
        if self.episode.is_none() {
            self.episode = Some((s.t_s, step.choice));
        }
        // L1: the kinematic limits, checked on every sample; an e-stop on the first one over.
        let violations = step.enforcement.violations;
        let estop = if violations != 0 {
            let first = !self.in_estop;
            self.in_estop = true;
            first.then(|| {
                self.estops += 1;
                let env = self.control.reflex.envelope();
                let over = env
                    .signals()
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| violations & (1 << i) != 0)
                    .map(|(i, sig)| (sig.name.clone(), readings.get(i)))
                    .collect();
                EStop { t_s: s.t_s, sample: self.samples - 1, over }
            })
        } else {
            self.in_estop = false;
            None
        };
        // The filter's own envelope enforced this setting: apply cannot refuse it.
        let _ = self.front.device.apply(step.enforcement.enforced);
        self.front.step(s);
        Step { q: self.front.device.filter.quaternion(), motion, estop, fault: None, episode }
    }
}
