//! One modality's closed loop inside the daemon. L2 acts once per episode (a lap): it picks an arm
//! for the context of the previous episode's mean readings (§4.3), and L1 recomputes the baseline
//! every frame and enforces baseline + the held offsets. Bad readings never stop the loop: it holds
//! the last good readings and counts the fault.

use ati_core::calibration::{Calibration, Choice, Consolidation};
use ati_core::envelope::{Enforcement, MAX_SIGNALS};
use ati_core::{ReadingError, Readings, Reflex, Setting, SpecError, Timestamp};

use crate::config::{ModalityConfig, load_device};
use crate::store::LoggedDecision;

pub struct ModalityRuntime {
    pub name: String,
    pub device_file: String,
    pub reflex: Reflex,
    pub l2: Calibration,
    pub consolidation: Consolidation,
    previous: Option<Setting>,
    last_good: Option<Readings>,
    episode: Option<Episode>,
    /// Mean readings of the last finished episode: the context of the next one.
    last_mean: Option<Readings>,
    pub reading_faults: u64,
}

/// The episode in progress: L2's choice and the readings seen so far.
struct Episode {
    choice: Choice,
    started: Timestamp,
    sum: [f64; MAX_SIGNALS],
    frames: u32,
    clamped_frames: u32,
    /// Which arm each frame realised after L1.
    realised: ati_core::calibration::RealisedTally,
}

/// What one frame did.
pub struct Frame {
    pub enforcement: Enforcement,
    pub choice: Choice,
    /// The reading error, when the frame ran on held readings.
    pub fault: Option<ReadingError>,
}

impl ModalityRuntime {
    pub fn new(cfg: &ModalityConfig) -> Result<Self, SpecError> {
        let (device_file, reflex) = load_device(&cfg.device)?;
        let mut l2 = Calibration::from_reflex(&device_file, &reflex, cfg.strategy, cfg.seed)?;
        l2.bandit.set_mode(cfg.mode);
        Ok(Self {
            name: cfg.name.clone(),
            device_file,
            reflex,
            l2,
            consolidation: cfg.consolidation,
            previous: None,
            last_good: None,
            episode: None,
            last_mean: None,
            reading_faults: 0,
        })
    }

    /// Starts an episode: L2 chooses an arm for the context of the previous episode's mean
    /// readings, or of `first` when there is none.
    pub fn begin_episode(&mut self, at: Timestamp, first: &Readings) -> Choice {
        let ctx_readings = self.last_mean.unwrap_or(*first);
        let context = self.l2.contexts.context(&ctx_readings);
        let choice = self.l2.bandit.select(context);
        self.episode = Some(Episode { choice, started: at, sum: [0.0; MAX_SIGNALS], frames: 0, clamped_frames: 0, realised: Default::default() });
        choice
    }

    /// One frame: validate readings (or hold the last good ones), L1 baseline + the episode's
    /// offsets, L1 enforcement. `None` only before the first good reading.
    pub fn frame(&mut self, at: Timestamp, values: &[f64]) -> Option<Frame> {
        let (readings, fault) = match self.reflex.envelope().readings(values) {
            Ok(r) => {
                self.last_good = Some(r);
                (r, None)
            }
            Err(e) => {
                self.reading_faults += 1;
                (self.last_good?, Some(e))
            }
        };
        if self.episode.is_none() {
            self.begin_episode(at, &readings);
        }
        let ep = self.episode.as_mut()?;
        let arms = &self.l2.arms;
        let enforcement = self.reflex.decide(arms.knobs(), arms.offsets(ep.choice.arm), &readings, self.previous.as_ref());
        ep.realised.add(self.l2.realised_arm(&self.reflex, &readings, self.previous.as_ref(), ep.choice.arm, &enforcement));
        for (s, v) in ep.sum.iter_mut().zip(readings.values()) {
            *s += v;
        }
        ep.frames += 1;
        ep.clamped_frames += u32::from(enforcement.was_clamped());
        self.previous = Some(enforcement.setting());
        Some(Frame { enforcement, choice: ep.choice, fault })
    }

    /// Ends the episode, learning from `reward` if there is one; returns its log row.
    pub fn end_episode(&mut self, reward: Option<f64>) -> Option<LoggedDecision> {
        let ep = self.episode.take()?;
        if ep.frames > 0 {
            let n = f64::from(ep.frames);
            let mean: Vec<f64> = ep.sum[..self.reflex.envelope().signals().len()].iter().map(|s| s / n).collect();
            self.last_mean = self.reflex.envelope().readings(&mean).ok();
        }
        if let Some(r) = reward {
            // A non-finite reward is refused by the bandit and simply not learned from.
            // Credited to the arm L1 let through most often in the episode.
            let realised = ep.realised.mode().unwrap_or(ep.choice.arm);
            let _ = self.l2.bandit.update_realised(ep.choice.context, ep.choice.arm, realised, r);
        }
        Some(LoggedDecision {
            at: ep.started,
            context: ep.choice.context,
            arm: ep.choice.arm,
            propensity: ep.choice.propensity,
            reward: reward.filter(|r| r.is_finite()),
            setting: self.previous.map(|s| s.indices().to_vec()).unwrap_or_default(),
            clamped: ep.clamped_frames > 0,
        })
    }

    /// The setting last sent to the sensor.
    pub fn current(&self) -> Option<&Setting> {
        self.previous.as_ref()
    }
}
