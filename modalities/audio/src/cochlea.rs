//! The microphone's closed loop, per 10 ms frame: input levels → readings (peak, noise floor,
//! speech level) → a setting (gain, suppression level) → digital gain → noise suppression → 16-bit
//! output (clipping counted) → the keyword spotter, with a QV per frame. The setting comes from
//! one of three strategies, and reaches the DSP only as an [`Enforced`] value:
//!
//! - [`Strategy::PassiveAgc`]: the baseline, an adaptive gain without suppression through the
//!   hardware-only envelope (grid limits, none of L1's bounds);
//! - [`Strategy::L1`]: L1's rule (gain from the speech level) and envelope (the clipping reflex);
//! - [`Strategy::L1L2`]: the same plus L2's arm for the episode's context — an offset on gain and
//!   suppression, chosen per noise × speech-level context and learned from the spotter's
//!   confidence on the keyword.

use ati_core::calibration::{Calibration, Choice, Mode};
use ati_core::envelope::Readings;
use ati_core::qv::{Metric, QualityVector};
use ati_core::{Enforced, Envelope, ReadingError, Reflex, SensorControl, Setting, SpecError};

use crate::dsp::{Agc, FRAME, LevelReadings, Levels, NoiseSuppressor, SAMPLE_RATE, apply_gain, to_i16};
use crate::kws::{Detection, KwsError, Spotter};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    PassiveAgc,
    L1,
    L1L2,
}

impl Strategy {
    pub const ALL: [Strategy; 3] = [Strategy::PassiveAgc, Strategy::L1, Strategy::L1L2];
    pub fn name(self) -> &'static str {
        match self {
            Strategy::PassiveAgc => "passive AGC",
            Strategy::L1 => "L1",
            Strategy::L1L2 => "L1/L2",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("a frame is {FRAME} samples, got {0}")]
    Length(usize),
    #[error("sample {index} is {value}: audio samples must be finite")]
    NotFinite { index: usize, value: f32 },
    #[error(transparent)]
    Reading(#[from] ReadingError),
    #[error(transparent)]
    Kws(#[from] KwsError),
}

#[derive(Debug, thiserror::Error)]
#[error("setting enforced by an unknown envelope ({0:016x})")]
pub struct ForeignSetting(u64);

/// The DSP chain as the thing L1 controls: gain and suppression level come only from enforced
/// settings of the envelopes it was built with.
pub struct MicDsp {
    accepted: Vec<u64>,
    gain_values: Vec<f64>,
    ns_values: Vec<f64>,
    gain_knob: usize,
    ns_knob: usize,
    pub gain_db: f32,
    pub ns: NoiseSuppressor,
}

impl SensorControl for MicDsp {
    type Error = ForeignSetting;
    fn apply(&mut self, setting: Enforced) -> Result<(), ForeignSetting> {
        if !self.accepted.contains(&setting.envelope_id()) {
            return Err(ForeignSetting(setting.envelope_id()));
        }
        let s = setting.setting();
        if let Some(g) = self.gain_values.get(usize::from(s.get(self.gain_knob))) {
            self.gain_db = *g as f32;
        }
        if let Some(l) = self.ns_values.get(usize::from(s.get(self.ns_knob))) {
            self.ns.set_level(*l as usize);
        }
        Ok(())
    }
}

/// What one frame did.
#[derive(Debug, Clone)]
pub struct FrameOut {
    pub levels: LevelReadings,
    pub setting: Setting,
    pub gain_db: f32,
    pub ns_level: usize,
    /// True when L1 cut the proposal (the clipping bound or a slew limit).
    pub clamped: bool,
    pub clipped: usize,
    pub qv: QualityVector,
    pub detections: Vec<Detection>,
}

/// The microphone chain as the thing L1 controls, without L1/L2: input levels (L1's readings),
/// digital gain and noise suppression (set only by [`Enforced`] settings), 16-bit output with
/// clipping counted, the keyword spotter and the QV. The bench's [`Cochlea`] and the runtime's
/// audio backends both hear through it.
pub struct Ear {
    pub levels: Levels,
    pub dsp: MicDsp,
    pub spotter: Option<Spotter>,
    out: Vec<i16>,
}

/// What one frame sounded like after the chain.
#[derive(Debug, Clone)]
pub struct Heard {
    pub clipped: usize,
    pub qv: QualityVector,
    pub detections: Vec<Detection>,
}

impl Ear {
    /// A chain for `env` (it needs `gain` and `ns` knobs and `peak`, `noise`, `speech` signals)
    /// that accepts settings enforced by the envelopes with ids `accepted`.
    pub fn new(file: &str, env: &Envelope, accepted: &[u64]) -> Result<Self, SpecError> {
        let knob = |n: &str| env.knob_index(n).ok_or_else(|| SpecError::new(file, "knobs", format!("the microphone envelope needs a `{n}` knob")));
        let (gain_knob, ns_knob) = (knob("gain")?, knob("ns")?);
        for s in ["peak", "noise", "speech"] {
            env.signal_index(s).ok_or_else(|| SpecError::new(file, "signals", format!("the microphone envelope needs a `{s}` signal")))?;
        }
        let dsp = MicDsp {
            accepted: accepted.to_vec(),
            gain_values: env.knobs()[gain_knob].grid.values().to_vec(),
            ns_values: env.knobs()[ns_knob].grid.values().to_vec(),
            gain_knob,
            ns_knob,
            gain_db: 0.0,
            ns: NoiseSuppressor::new(2),
        };
        Ok(Self { levels: Levels::default(), dsp, spotter: None, out: Vec::with_capacity(FRAME) })
    }

    /// Checks a frame and measures its levels (before gain) without changing any state: the
    /// caller commits them with [`Ear::commit`] once the frame is accepted.
    pub fn listen(&self, frame: &[f32]) -> Result<(Levels, LevelReadings), FrameError> {
        if frame.len() != FRAME {
            return Err(FrameError::Length(frame.len()));
        }
        if let Some((index, value)) = frame.iter().copied().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(FrameError::NotFinite { index, value });
        }
        let mut probe = self.levels.clone();
        let lv = probe.observe(frame);
        Ok((probe, lv))
    }

    pub fn commit(&mut self, levels: Levels) {
        self.levels = levels;
    }

    /// L1's readings from a frame's levels.
    pub fn readings(env: &Envelope, lv: &LevelReadings) -> Result<Readings, ReadingError> {
        env.readings_named(&[("peak", f64::from(lv.peak)), ("noise", f64::from(lv.noise)), ("speech", f64::from(lv.speech))])
    }

    /// The frame through the enforced gain and suppression (in place; `shadows` get the same
    /// gains), to 16 bits, into the spotter; its QV.
    pub fn process(&mut self, frame: &mut [f32], shadows: &mut [&mut [f32]], lv: &LevelReadings) -> Result<Heard, KwsError> {
        let g = self.dsp.gain_db;
        apply_gain(frame, g);
        for s in shadows.iter_mut() {
            apply_gain(s, g);
        }
        self.dsp.ns.process(frame, shadows);
        let clipped = to_i16(frame, &mut self.out);
        let detections = match self.spotter.as_mut() {
            Some(s) => s.push(&self.out)?,
            None => Vec::new(),
        };
        let mut qv = QualityVector::new();
        qv.set(Metric::RmsDbfs, f64::from(crate::dsp::dbfs(crate::dsp::rms(frame))))
            .set(Metric::ClippingRatio, clipped as f64 / FRAME as f64)
            .set(Metric::NoiseFloorDbfs, f64::from(lv.noise))
            .set(Metric::SnrDb, f64::from(lv.snr_db()));
        Ok(Heard { clipped, qv, detections })
    }

    /// The last frame's 16-bit output.
    pub fn output(&self) -> &[i16] {
        &self.out
    }

    /// Everything heard is forgotten: levels, suppressor, spotter.
    pub fn reset(&mut self) {
        self.levels.reset();
        self.dsp.ns.reset();
        if let Some(s) = self.spotter.as_mut() {
            s.reset();
        }
    }
}

pub struct Cochlea {
    pub strategy: Strategy,
    pub reflex: Reflex,
    hardware: Envelope,
    pub l2: Calibration,
    pub agc: Agc,
    pub ear: Ear,
    setting: Setting,
    choice: Option<Choice>,
    readings: Option<Readings>,
}

impl Cochlea {
    pub fn new(file: &str, reflex: Reflex, strategy: Strategy, l2_strategy: ati_core::calibration::Strategy, seed: u64) -> Result<Self, SpecError> {
        let env = reflex.envelope();
        let hardware = env.hardware_only();
        let ear = Ear::new(file, env, &[env.id(), hardware.id()])?;
        let l2 = Calibration::from_reflex(file, &reflex, l2_strategy, seed)?;
        let setting = env.defaults();
        Ok(Self { strategy, reflex, hardware, l2, agc: Agc::default(), ear, setting, choice: None, readings: None })
    }

    pub fn with_spotter(mut self, s: Spotter) -> Self {
        self.ear.spotter = Some(s);
        self
    }

    pub fn set_mode(&mut self, m: Mode) {
        self.l2.bandit.set_mode(m);
    }

    /// Everything heard is forgotten (a new session): levels, AGC, suppressor, spotter. What L2
    /// learned stays.
    pub fn reset(&mut self) {
        self.ear.reset();
        self.agc.reset();
        self.setting = self.reflex.envelope().defaults();
        self.readings = None;
        self.choice = None;
    }

    /// Starts an episode (an utterance): L2 picks an arm for the context of the current levels
    /// (before anything is heard: silence and the speech-level prior).
    pub fn begin_episode(&mut self) -> Option<Choice> {
        if self.strategy != Strategy::L1L2 {
            return None;
        }
        let prior = [("peak", -120.0), ("noise", -120.0), ("speech", f64::from(self.ear.levels.speech_prior_dbfs))];
        let r = self.readings.or_else(|| self.reflex.envelope().readings_named(&prior).ok());
        let context = r.map_or(0, |r| self.l2.contexts.context(&r));
        let c = self.l2.bandit.select(context);
        self.choice = Some(c);
        Some(c)
    }

    /// Ends the episode with its reward (L1/L2 only; refused for non-finite rewards).
    pub fn end_episode(&mut self, reward: f64) -> Option<Choice> {
        let c = self.choice.take()?;
        let _ = self.l2.bandit.update(c.context, c.arm, reward);
        Some(c)
    }

    /// One 10 ms frame in place (`frame` becomes the processed audio), with `shadows` processed
    /// by the same gains. A refused frame changes no state.
    pub fn frame(&mut self, frame: &mut [f32], shadows: &mut [&mut [f32]]) -> Result<FrameOut, FrameError> {
        let (levels, lv) = self.ear.listen(frame)?;
        let r = Ear::readings(self.reflex.envelope(), &lv)?;
        self.ear.commit(levels);
        self.readings = Some(r);
        let e = match self.strategy {
            Strategy::PassiveAgc => {
                let g = self.agc.gain_db(&lv, FRAME as f32 / SAMPLE_RATE as f32);
                let p = self.hardware.nearest(&[f64::from(g), 0.0]);
                self.hardware.enforce(&p, &r, Some(&self.setting))
            }
            Strategy::L1 => self.reflex.decide(&[], &[], &r, Some(&self.setting)),
            Strategy::L1L2 => {
                let arm = self.choice.map_or(self.l2.arms.zero(), |c| c.arm);
                self.reflex.decide(self.l2.arms.knobs(), self.l2.arms.offsets(arm), &r, Some(&self.setting))
            }
        };
        let clamped = e.was_clamped();
        self.setting = e.setting();
        // Both envelopes this chain accepts built `e`: apply cannot refuse it.
        let _ = self.ear.dsp.apply(e.enforced);
        let h = self.ear.process(frame, shadows, &lv)?;
        Ok(FrameOut {
            levels: lv,
            setting: self.setting,
            gain_db: self.ear.dsp.gain_db,
            ns_level: self.ear.dsp.ns.level(),
            clamped,
            clipped: h.clipped,
            qv: h.qv,
            detections: h.detections,
        })
    }

    /// The last frame's 16-bit output.
    pub fn output(&self) -> &[i16] {
        self.ear.output()
    }
}
