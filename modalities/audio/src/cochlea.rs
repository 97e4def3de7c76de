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
//!   confidence on the keyword. L1/L2 runs on `ati_runtime::EpisodeLoop`, the loop `atid serve`
//!   runs: the context is the previous utterance's mean levels, the reward is credited to the arm
//!   L1 realised, and the consolidation rule runs after every learned utterance. With a
//!   [`Reference`] (`Cochlea::with_reference`), the reward it learns from is the utterance's
//!   minus L1's own setting's on the same sound (see [`crate::reward`]).

use ati_core::calibration::{Choice, Mode};
use ati_core::envelope::Readings;
use ati_core::qv::{Metric, QualityVector};
use ati_core::{Enforced, Envelope, ReadingError, Reflex, SensorControl, Setting, SpecError};
use ati_runtime::{EpisodeLoop, LoopConfig};

use crate::dsp::{Agc, FRAME, LevelReadings, Levels, NoiseSuppressor, SAMPLE_RATE, apply_gain, to_i16};
use crate::kws::{Detection, ModelError, Spotter};
use crate::reward::Utterance;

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
    Kws(#[from] ModelError),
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
        let knob = |n: &str| {
            env.knob_index(n)
                .ok_or_else(|| SpecError::new(file, "knobs", format!("the microphone envelope needs a `{n}` knob")))
        };
        let (gain_knob, ns_knob) = (knob("gain")?, knob("ns")?);
        for s in ["peak", "noise", "speech"] {
            env.signal_index(s).ok_or_else(|| {
                SpecError::new(file, "signals", format!("the microphone envelope needs a `{s}` signal"))
            })?;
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
        env.readings_named(&[
            ("peak", f64::from(lv.peak)),
            ("noise", f64::from(lv.noise)),
            ("speech", f64::from(lv.speech)),
        ])
    }

    /// The frame through the enforced gain and suppression (in place; `shadows` get the same
    /// gains), to 16 bits, into the spotter; its QV.
    pub fn process(
        &mut self,
        frame: &mut [f32],
        shadows: &mut [&mut [f32]],
        lv: &LevelReadings,
    ) -> Result<Heard, ModelError> {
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

/// L1's own setting on the same sound: a second chain that hears every frame the loop hears,
/// before the loop's gain and suppression touch it, at the setting L1 decides alone (L2's zero
/// arm, with its own slew history). Its utterance score is what a relative reward subtracts.
pub struct Reference {
    reflex: Reflex,
    ear: Ear,
    setting: Setting,
    keywords: Vec<usize>,
    frame: Vec<f32>,
    speech: Vec<f32>,
    noise: Vec<f32>,
    pub heard: Utterance,
}

impl Reference {
    pub fn new(file: &str, reflex: &Reflex, spotter: Spotter) -> Result<Self, SpecError> {
        let env = reflex.envelope();
        let mut ear = Ear::new(file, env, &[env.id()])?;
        let keywords = spotter.recogniser.summary.keywords().collect();
        ear.spotter = Some(spotter);
        Ok(Self {
            reflex: reflex.clone(),
            ear,
            setting: env.defaults(),
            keywords,
            frame: Vec::with_capacity(FRAME),
            speech: Vec::with_capacity(FRAME),
            noise: Vec::with_capacity(FRAME),
            heard: Utterance::default(),
        })
    }

    /// One frame as it came in (with its speech and noise tracks when there is ground truth),
    /// its levels and L1's readings of them, scored for keyword `target`.
    pub fn hear(
        &mut self,
        frame: &[f32],
        tracks: Option<(&[f32], &[f32])>,
        lv: &LevelReadings,
        r: &Readings,
        target: Option<usize>,
    ) -> Result<(), ModelError> {
        let e = self.reflex.decide(&[], &[], r, Some(&self.setting));
        self.setting = e.setting();
        // The reference's own envelope built `e`: apply cannot refuse it.
        let _ = self.ear.dsp.apply(e.enforced);
        self.frame.clear();
        self.frame.extend_from_slice(frame);
        match tracks {
            Some((s, n)) => {
                self.speech.clear();
                self.speech.extend_from_slice(s);
                self.noise.clear();
                self.noise.extend_from_slice(n);
                self.ear.process(&mut self.frame, &mut [&mut self.speech[..], &mut self.noise[..]], lv)?;
            }
            None => {
                self.ear.process(&mut self.frame, &mut [], lv)?;
            }
        }
        if let Some(sp) = self.ear.spotter.as_ref() {
            let tracks = tracks.map(|_| (&self.speech[..], &self.noise[..]));
            self.heard.hear(&sp.detector.average(), target, &self.keywords, tracks);
        }
        Ok(())
    }

    /// A new utterance: the spotter and the score start again; levels and suppressor carry on.
    pub fn next_utterance(&mut self) {
        if let Some(s) = self.ear.spotter.as_mut() {
            s.reset();
        }
        self.heard.clear();
    }

    /// A new session (the sensor restarted): everything heard is forgotten, L1 starts again
    /// from the defaults.
    pub fn restart(&mut self) {
        self.ear.reset();
        self.heard.clear();
        self.setting = self.reflex.envelope().defaults();
    }
}

pub struct Cochlea {
    pub strategy: Strategy,
    pub reflex: Reflex,
    hardware: Envelope,
    /// L1/L2's loop (its `l2` is the bandit and table).
    pub control: EpisodeLoop,
    pub agc: Agc,
    pub ear: Ear,
    setting: Setting,
    /// Frames heard: the loop's clock (10 ms each).
    frames: u64,
    /// L1/L2 only: L1's own setting on the same sound, for the relative reward.
    pub reference: Option<Reference>,
    /// The current utterance's keyword (what the reference scores).
    target: Option<usize>,
}

impl Cochlea {
    pub fn new(file: &str, reflex: Reflex, strategy: Strategy, l2: &LoopConfig) -> Result<Self, SpecError> {
        let env = reflex.envelope();
        let hardware = env.hardware_only();
        let ear = Ear::new(file, env, &[env.id(), hardware.id()])?;
        let control = EpisodeLoop::new(file.to_string(), reflex.clone(), l2)?;
        let setting = env.defaults();
        Ok(Self {
            strategy,
            reflex,
            hardware,
            control,
            agc: Agc::default(),
            ear,
            setting,
            frames: 0,
            reference: None,
            target: None,
        })
    }

    /// Gives L1/L2 a [`Reference`] hearing through `spotter` (a second instance of the model):
    /// its reward becomes relative to L1's own setting on the same utterances. Other
    /// strategies have nothing to compare and ignore it.
    pub fn with_reference(mut self, spotter: Spotter) -> Result<Self, SpecError> {
        if self.strategy == Strategy::L1L2 {
            self.reference = Some(Reference::new(self.control.device_file.as_str(), &self.reflex, spotter)?);
        }
        Ok(self)
    }

    /// A new utterance with keyword `target`: the spotters start again (levels, suppression and
    /// what L2 learned carry on).
    pub fn next_utterance(&mut self, target: Option<usize>) {
        if let Some(s) = self.ear.spotter.as_mut() {
            s.reset();
        }
        if let Some(r) = self.reference.as_mut() {
            r.next_utterance();
        }
        self.target = target;
    }

    fn now(&self) -> ati_core::Timestamp {
        ati_core::Timestamp::from_secs_f64(self.frames as f64 * FRAME as f64 / f64::from(SAMPLE_RATE))
    }

    pub fn with_spotter(mut self, s: Spotter) -> Self {
        self.ear.spotter = Some(s);
        self
    }

    pub fn set_mode(&mut self, m: Mode) {
        self.control.l2.bandit.set_mode(m);
    }

    /// Everything heard is forgotten (a new session): levels, AGC, suppressor, spotter. What L2
    /// learned stays.
    pub fn reset(&mut self) {
        self.ear.reset();
        self.agc.reset();
        self.setting = self.reflex.envelope().defaults();
        self.control.restart();
        if let Some(r) = self.reference.as_mut() {
            r.restart();
        }
    }

    /// Ends the episode (an utterance) with its reward, if it is to be learned from: L1/L2's loop
    /// credits it to the realised arm and runs the consolidation rule (learn mode). Returns L2's
    /// choice for the episode (L1/L2 only).
    pub fn end_episode(&mut self, reward: Option<f64>) -> Option<Choice> {
        if self.strategy != Strategy::L1L2 {
            return None;
        }
        let at = self.now();
        let row = self.control.end_episode(at, reward)?;
        Some(Choice { context: row.context, arm: row.arm, propensity: row.propensity, from_table: false })
    }

    /// One 10 ms frame in place (`frame` becomes the processed audio), with `shadows` processed
    /// by the same gains. A refused frame changes no state.
    pub fn frame(&mut self, frame: &mut [f32], shadows: &mut [&mut [f32]]) -> Result<FrameOut, FrameError> {
        let (levels, lv) = self.ear.listen(frame)?;
        let r = Ear::readings(self.reflex.envelope(), &lv)?;
        self.ear.commit(levels);
        if let Some(re) = self.reference.as_mut() {
            let tracks = match shadows {
                [s, n, ..] => Some((&s[..], &n[..])),
                _ => None,
            };
            re.hear(frame, tracks, &lv, &r, self.target)?;
        }
        let at = self.now();
        self.frames += 1;
        let e = match self.strategy {
            Strategy::PassiveAgc => {
                let g = self.agc.gain_db(&lv, FRAME as f32 / SAMPLE_RATE as f32);
                let p = self.hardware.nearest(&[f64::from(g), 0.0]);
                self.hardware.enforce(&p, &r, Some(&self.setting))
            }
            Strategy::L1 => self.reflex.decide(&[], &[], &r, Some(&self.setting)),
            Strategy::L1L2 => match self.control.tick(at, r.values()) {
                Some(step) => step.enforcement,
                // `r` was validated above, so the loop has its readings; L1 alone otherwise.
                None => self.reflex.decide(&[], &[], &r, Some(&self.setting)),
            },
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
