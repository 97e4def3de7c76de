//! L1 every tick, L2 once per episode — the one implementation every modality runs.
//!
//! L2 picks an arm for the context of the *previous* episode's mean readings (§4.3; the first
//! episode uses its first readings). Every tick L1 recomputes the baseline from the tick's
//! readings and enforces baseline + the episode's offsets. The episode's reward is credited to
//! the arm L1 actually let through most often (an arm clamped onto another arm's setting is that
//! arm), and in learn mode the consolidation rule runs after every update. Bad readings never
//! stop the loop: it holds the last good readings and reports the fault.

use ati_core::calibration::{Calibration, Choice, Consolidation, Decision, Mode, RealisedTally, Strategy};
use ati_core::envelope::{Enforcement, MAX_SIGNALS, Proposal};
use ati_core::{ReadingError, Readings, Reflex, Setting, SpecError, Timestamp};

/// How an [`EpisodeLoop`] learns.
#[derive(Debug, Clone, Copy)]
pub struct LoopConfig {
    pub strategy: Strategy,
    pub seed: u64,
    pub mode: Mode,
    pub consolidation: Consolidation,
}

/// One episode's decision, as logged (with its propensity, for off-policy evaluation).
#[derive(Debug, Clone, PartialEq)]
pub struct DecisionRow {
    pub at: Timestamp,
    pub context: u16,
    pub arm: u16,
    pub propensity: f64,
    pub reward: Option<f64>,
    /// The last enforced setting of the episode (grid indices).
    pub setting: Vec<u16>,
    pub clamped: bool,
}

/// What one tick decided.
pub struct Step {
    /// What L1's rule proposed alone, before L2's offsets and the bounds.
    pub baseline: Proposal,
    pub enforcement: Enforcement,
    pub readings: Readings,
    pub choice: Choice,
    /// The reading error, when the tick ran on held readings.
    pub fault: Option<ReadingError>,
}

/// The episode in progress.
#[derive(Debug, Clone)]
struct Episode {
    choice: Choice,
    started: Timestamp,
    sum: [f64; MAX_SIGNALS],
    ticks: u32,
    clamped_ticks: u32,
    realised: RealisedTally,
}

/// Cloning gives an independent loop in the same state (what a benchmark forks per job).
#[derive(Debug, Clone)]
pub struct EpisodeLoop {
    pub device_file: String,
    pub reflex: Reflex,
    pub l2: Calibration,
    previous: Option<Setting>,
    last_good: Option<Readings>,
    episode: Option<Episode>,
    /// Mean readings of the last finished episode: the context of the next one.
    last_mean: Option<Readings>,
    /// The arm credited with the last rewarded episode.
    last_realised: Option<u16>,
    pub reading_faults: u64,
}

impl EpisodeLoop {
    pub fn new(device_file: String, reflex: Reflex, cfg: &LoopConfig) -> Result<Self, SpecError> {
        let mut l2 = Calibration::from_reflex(&device_file, &reflex, cfg.strategy, cfg.seed)?;
        l2.bandit.set_mode(cfg.mode);
        l2.bandit.set_rule(cfg.consolidation);
        Ok(Self {
            device_file,
            reflex,
            l2,
            previous: None,
            last_good: None,
            episode: None,
            last_mean: None,
            last_realised: None,
            reading_faults: 0,
        })
    }

    /// Starts an episode: L2 chooses an arm for the context of the previous episode's mean
    /// readings, or of `first` when there is none.
    pub fn begin_episode(&mut self, at: Timestamp, first: &Readings) -> Choice {
        let ctx_readings = self.last_mean.unwrap_or(*first);
        let context = self.l2.contexts.context(&ctx_readings);
        let choice = self.l2.bandit.select(context);
        self.episode = Some(Episode {
            choice,
            started: at,
            sum: [0.0; MAX_SIGNALS],
            ticks: 0,
            clamped_ticks: 0,
            realised: RealisedTally::default(),
        });
        choice
    }

    /// Validates `values` (or holds the last good readings); `None` before the first good one.
    pub fn readings(&mut self, values: &[f64]) -> Option<(Readings, Option<ReadingError>)> {
        match self.reflex.envelope().readings(values) {
            Ok(r) => {
                self.last_good = Some(r);
                Some((r, None))
            }
            Err(e) => {
                self.reading_faults += 1;
                Some((self.last_good?, Some(e)))
            }
        }
    }

    /// One tick: readings → L1 baseline + the episode's offsets → L1 enforcement. `None` only
    /// before the first good reading.
    pub fn tick(&mut self, at: Timestamp, values: &[f64]) -> Option<Step> {
        let (readings, fault) = self.readings(values)?;
        if self.episode.is_none() {
            self.begin_episode(at, &readings);
        }
        let ep = self.episode.as_mut()?;
        let Decision { baseline, enforcement, .. } =
            self.l2.apply(&self.reflex, ep.choice, &readings, self.previous.as_ref());
        ep.realised.add(self.l2.realised_arm(
            &self.reflex,
            &readings,
            self.previous.as_ref(),
            ep.choice.arm,
            &enforcement,
        ));
        for (s, v) in ep.sum.iter_mut().zip(readings.values()) {
            *s += v;
        }
        ep.ticks += 1;
        ep.clamped_ticks += u32::from(enforcement.was_clamped());
        self.previous = Some(enforcement.setting());
        Some(Step { baseline, enforcement, readings, choice: ep.choice, fault })
    }

    /// Ends the episode: learns from `reward` (credited to the realised arm), runs the
    /// consolidation rule in learn mode, and returns the episode's log row.
    pub fn end_episode(&mut self, at: Timestamp, reward: Option<f64>) -> Option<DecisionRow> {
        let ep = self.episode.take()?;
        if ep.ticks > 0 {
            let n = f64::from(ep.ticks);
            let k = self.reflex.envelope().signals().len();
            let mean: Vec<f64> = ep.sum[..k].iter().map(|s| s / n).collect();
            self.last_mean = self.reflex.envelope().readings(&mean).ok();
        }
        let reward = reward.filter(|r| r.is_finite());
        let realised = ep.realised.mode().unwrap_or(ep.choice.arm);
        self.last_realised = Some(realised);
        if let Some(r) = reward {
            // Refused only for a non-finite reward, filtered above.
            let _ = self.l2.bandit.update_realised(ep.choice.context, ep.choice.arm, realised, r);
            if self.l2.bandit.mode() == Mode::Learn {
                self.l2.bandit.consolidate_context(ep.choice.context, at);
            }
        }
        Some(DecisionRow {
            at: ep.started,
            context: ep.choice.context,
            arm: ep.choice.arm,
            propensity: ep.choice.propensity,
            reward,
            setting: self.previous.map(|s| s.indices().to_vec()).unwrap_or_default(),
            clamped: ep.clamped_ticks > 0,
        })
    }

    /// The sensor restarted (a new stream) at its default setting: forget its readings and the
    /// episode, keep what L2 learned (slew limits apply from the defaults). An episode in
    /// progress ends unlearned.
    pub fn restart(&mut self) {
        self.previous = Some(self.reflex.envelope().defaults());
        self.last_good = None;
        self.episode = None;
        self.last_mean = None;
    }

    /// The arm L1 let through most often in the last ended episode (the one a reward credits).
    pub fn last_realised(&self) -> Option<u16> {
        self.last_realised
    }

    /// The setting last sent to the sensor.
    pub fn current(&self) -> Option<&Setting> {
        self.previous.as_ref()
    }
}
