//! The smart cochlea as runtime backends, at 100 ticks per second (10 ms frames, 16 kHz mono):
//!
//! - `scenario`: the shipped keyword recordings placed in noise beds (the WAVs given, plus pink
//!   noise) at drawn speech levels and SNRs, with bangs, one utterance per L2 episode, paced by
//!   the injected clock. The speech and noise tracks go through the chain as shadows, so the
//!   reward is the cochlea bench's: confidence on the true keyword + 0.02 × SNR gained (±10 dB).
//! - `wav`: a WAV file, looped, paced by the injected clock; no ground truth.
//! - `cpal`: live capture (the default input device or a named one) on its own thread.
//!
//! Without ground truth (`wav`, `cpal`) an episode's reward is the highest averaged keyword score
//! the spotter gave in it: L2 learns the setting under which the spotter is most sure it heard a
//! keyword — like the camera's max-confidence reward, blind to false alarms.
//!
//! Either way the reward L2 learns from is relative: the episode's minus that of L1's own
//! setting on the same frames, heard by a second chain (a [`Reference`], see [`crate::reward`]).
//!
//! Every backend hears through the same [`Ear`] (levels → enforced gain and suppression →
//! 16-bit → spotter → QV); a keyword detection is an [`Observation::detections`] entry.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ati_core::escalation::Payload;
use ati_core::rng::Rng;
use ati_core::{Enforced, SensorControl, Timestamp};
use ati_record::Player;
use ati_runtime::{
    Analyse, AudioTruth, Backend, BackendError, BackendKind, BuildContext, Capabilities, L3Answer, Observation,
    PayloadKind, RawInput, Replayable, StandIn, Trace, TraceKind,
};
use serde::Deserialize;

use crate::cochlea::{Ear, Reference};
use crate::dsp::{FRAME, LevelReadings, Levels, SAMPLE_RATE, rms};
use crate::kws::{Recogniser, Spotter};
use crate::reward::{Truth, Utterance};
use crate::scenario::{Condition, compose, pink_noise};
use crate::source::{Capture, load_wav};

/// The audio frame period.
pub const PERIOD: Duration = Duration::from_millis(10);
/// Frames between keyword inferences (as in the cochlea bench).
pub const STRIDE: usize = 2;
/// Captured frames kept by default when the loop falls behind (0.5 s).
pub const MAX_QUEUE: usize = 50;

/// The keyword model every audio backend runs.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Folder with `<stem>.onnx` and `<stem>.tflite.summary.txt`.
    #[serde(default = "kws_dir")]
    pub dir: PathBuf,
    #[serde(default = "kws_stem")]
    pub stem: String,
}

fn kws_dir() -> PathBuf {
    PathBuf::from("models/kws")
}
fn kws_stem() -> String {
    "tflite_micro_speech".into()
}
impl Default for ModelConfig {
    fn default() -> Self {
        Self { dir: kws_dir(), stem: kws_stem() }
    }
}

fn load_spotter(m: &ModelConfig, ctx: &BuildContext) -> Result<Spotter, BackendError> {
    let dir = ctx.asset("model", &m.dir)?;
    let rec = Recogniser::load_named(&dir, &m.stem).map_err(|e| BackendError::config("model", e.to_string()))?;
    Spotter::new(rec, STRIDE).map_err(|e| BackendError::config("model", e.to_string()))
}

/// Where frames come from.
enum Input {
    /// Utterances composed from keywords and noise beds; speech and noise kept apart.
    Scenario(Box<Scenario>),
    /// A file, looped.
    Wav { samples: Vec<f32>, at: usize },
    /// Live capture; frames queue on the capture thread.
    Live(Box<Capture>),
    /// A recording (`cochlea_replay`).
    Replay(Box<Replayed>),
}

/// A recording being replayed, and the current utterance's ground truth rebuilt from it.
struct Replayed {
    player: Player,
    /// The recording has a scenario's ground truth: episodes are utterances, as they were.
    truth: bool,
    speech: Vec<f32>,
    noise: Vec<f32>,
    span: (usize, usize),
    target: Option<usize>,
}

/// How every cochlea backend is replayed: its microphone frames through the chain again, with
/// the recorded source's keyword model.
pub const COCHLEA_REPLAY: Replayable = Replayable { kind: ReplayKind::KIND, keep: &["model"] };

struct Scenario {
    keywords: Vec<(String, Vec<f32>)>,
    beds: Vec<Vec<f32>>,
    utterance: usize,
    rng: Rng,
    /// The utterance being played: mix, speech, noise, keyword span, target class.
    mix: Vec<f32>,
    speech: Vec<f32>,
    noise: Vec<f32>,
    span: (usize, usize),
    target: Option<usize>,
    at: usize,
}

impl Scenario {
    /// Draws the next utterance: a keyword, a bed, a speech level in −50…−10 dBFS, an SNR in
    /// 0…20 dB, a bang in 15 % of utterances.
    fn next(&mut self, class_of: &dyn Fn(&str) -> Option<usize>) {
        let r = &mut self.rng;
        let (word, clip) = &self.keywords[r.below(self.keywords.len() as u32) as usize];
        let bed = &self.beds[r.below(self.beds.len() as u32) as usize];
        let cond = Condition {
            snr_db: (r.f64() * 20.0) as f32,
            speech_dbfs: (-50.0 + r.f64() * 40.0) as f32,
            bang_dbfs: (r.f64() < 0.15).then(|| (-12.0 + r.f64() * 11.0) as f32),
        };
        let onset = FRAME * 20;
        let s = compose(clip, bed, &cond, self.utterance, onset, r);
        // The microphone's ADC: saturation at full scale and 16-bit quantisation.
        self.mix =
            s.mix().into_iter().map(|v| f32::from((v.clamp(-1.0, 1.0) * 32767.0).round() as i16) / 32768.0).collect();
        self.speech = s.speech;
        self.noise = s.noise;
        self.span = (onset, (onset + clip.len()).min(self.utterance));
        self.target = class_of(word);
        self.at = 0;
    }
}

/// `source = { kind = "scenario", keywords = { yes = "…wav", … }, noise = ["…wav"], … }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Keyword → recording (any rate; resampled to 16 kHz). Each must be a class of the model.
    pub keywords: BTreeMap<String, PathBuf>,
    /// Noise beds (WAV); pink noise is always one of them.
    #[serde(default)]
    pub noise: Vec<PathBuf>,
    /// Length of one utterance (an L2 episode), s.
    #[serde(default = "utterance_s")]
    pub utterance_s: f64,
    #[serde(default)]
    pub model: ModelConfig,
}

fn utterance_s() -> f64 {
    1.5
}

/// `source = { kind = "wav", path = "…wav" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WavConfig {
    pub path: PathBuf,
    #[serde(default = "one_s")]
    pub episode_s: f64,
    #[serde(default)]
    pub model: ModelConfig,
}

/// `source = { kind = "cpal" }` or `{ kind = "cpal", device = "NAME" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CpalConfig {
    /// A device id or description as the host lists it; omit for the default input device.
    #[serde(default)]
    pub device: Option<String>,
    #[serde(default = "one_s")]
    pub episode_s: f64,
    #[serde(default)]
    pub model: ModelConfig,
    /// Audio kept when the loop falls behind the device, s; older frames are dropped (stale
    /// audio is worth less than a loop that keeps up). A device that is not paced by a clock
    /// (an ALSA `file` PCM delivers a whole file at once) needs room for all of it.
    #[serde(default = "half_s")]
    pub max_queue_s: f64,
    /// Never drop: when the loop is behind, make the device wait. Only for a source that no
    /// clock paces (an ALSA `file` PCM in a test); a real microphone would overrun.
    #[serde(default)]
    pub block_when_behind: bool,
    /// The device configuration to ask for (`{ rate = 48000, channels = 2, format = "f32" }`);
    /// by default the one that needs least conversion (16 kHz if the device has it).
    #[serde(default)]
    pub capture: crate::source::DeviceFormat,
}

fn half_s() -> f64 {
    0.5
}

fn one_s() -> f64 {
    1.0
}

fn check_episode(key: &str, s: f64) -> Result<(), (String, String)> {
    if !(s.is_finite() && (0.1..=60.0).contains(&s)) {
        return Err((key.into(), format!("must be in 0.1..=60 s, got {s}")));
    }
    Ok(())
}

/// The cochlea backend; `Scenario`, `Wav` and `Cpal` are its three kinds.
pub struct CochleaBackend {
    kind: &'static str,
    ear: Ear,
    envelope: ati_core::Envelope,
    input: Input,
    episode_ticks: u64,
    /// The frame read this tick, with its level probe, waiting for L1's setting.
    frame: Vec<f32>,
    probe: Option<LevelReadings>,
    /// Shadows of the current utterance's frame (scenario only).
    shadow_s: Vec<f32>,
    shadow_n: Vec<f32>,
    /// The utterance as this chain heard it, and as L1's own setting heard it.
    heard: Utterance,
    reference: Reference,
    keywords: Vec<usize>,
    labels: Vec<String>,
    /// Audio kept for L4 (the last second).
    recent: VecDeque<i16>,
    model: ModelConfig,
    /// Captured frames waiting for their tick, at most `max_queue`.
    queue: VecDeque<[i16; FRAME]>,
    max_queue: usize,
    /// Frames the tick queue dropped because the loop fell behind.
    pub overruns: u64,
    /// While recording: the frame read this tick.
    record: bool,
    raw: Option<RawInput>,
    /// A second spotter for clients' audio, loaded with the first so that a failure is a build
    /// error naming the model, not a `Decide` that says the modality takes no payload.
    clips: Arc<ClipAnalyser>,
}

impl CochleaBackend {
    fn new(
        kind: &'static str,
        ctx: &BuildContext,
        input: Input,
        episode_ticks: u64,
        model: &ModelConfig,
    ) -> Result<Self, BackendError> {
        let env = ctx.reflex.envelope();
        let mut ear =
            Ear::new(env.device(), env, &[env.id()]).map_err(|e| BackendError::config("device", e.to_string()))?;
        let spotter = load_spotter(model, ctx)?;
        let keywords: Vec<usize> = spotter.recogniser.summary.keywords().collect();
        let labels = spotter.recogniser.summary.classes.clone();
        ear.spotter = Some(spotter);
        let reference = Reference::new(env.device(), ctx.reflex, load_spotter(model, ctx)?)
            .map_err(|e| BackendError::config("device", e.to_string()))?;
        let clips = Arc::new(ClipAnalyser {
            spotter: Mutex::new(load_spotter(model, ctx)?),
            labels: labels.clone(),
            keywords: keywords.clone(),
        });
        Ok(Self {
            kind,
            ear,
            envelope: env.clone(),
            input,
            episode_ticks,
            frame: vec![0.0; FRAME],
            probe: None,
            shadow_s: vec![0.0; FRAME],
            shadow_n: vec![0.0; FRAME],
            heard: Utterance::default(),
            reference,
            keywords,
            labels,
            recent: VecDeque::with_capacity(SAMPLE_RATE as usize),
            model: model.clone(),
            queue: VecDeque::new(),
            max_queue: MAX_QUEUE,
            overruns: 0,
            record: false,
            raw: None,
            clips,
        })
    }

    fn class_of(labels: &[String]) -> impl Fn(&str) -> Option<usize> + '_ {
        move |w: &str| labels.iter().position(|l| l == w)
    }

    /// The current utterance's keyword and whether its speech and noise tracks are known.
    fn truth(&self) -> (Option<usize>, bool) {
        match &self.input {
            Input::Scenario(sc) => (sc.target, true),
            Input::Replay(r) => (r.target, r.truth),
            _ => (None, false),
        }
    }

    /// The next frame into `self.frame` (and the shadows); false if none is there yet. While
    /// recording, the frame (and a scenario's ground truth) is kept for `take_raw`.
    fn read(&mut self, tick: u64) -> Result<bool, BackendError> {
        if !self.read_input(tick)? {
            return Ok(false);
        }
        if self.record {
            let truth = match &self.input {
                Input::Scenario(sc) => Some(AudioTruth {
                    speech: self.shadow_s.clone(),
                    noise: self.shadow_n.clone(),
                    target: sc.target.and_then(|t| u32::try_from(t).ok()),
                    span: (sc.span.0 as u32, sc.span.1 as u32),
                }),
                Input::Replay(r) if r.truth => Some(AudioTruth {
                    speech: self.shadow_s.clone(),
                    noise: self.shadow_n.clone(),
                    target: r.target.and_then(|t| u32::try_from(t).ok()),
                    span: (r.span.0 as u32, r.span.1 as u32),
                }),
                _ => None,
            };
            self.raw = Some(RawInput::Audio { sample_rate: SAMPLE_RATE, frame: self.frame.clone(), truth });
        }
        Ok(true)
    }

    fn read_input(&mut self, tick: u64) -> Result<bool, BackendError> {
        match &mut self.input {
            Input::Replay(r) => {
                let t = r.player.at(tick).map_err(BackendError::device)?;
                if !Player::sample(t.as_ref(), &mut [])? {
                    return Ok(false);
                }
                let Some(RawInput::Audio { frame, truth, .. }) = t.and_then(|t| t.input) else {
                    return Err(BackendError::Device(format!(
                        "tick {tick}: the recording has readings but no audio frame"
                    )));
                };
                if frame.len() != FRAME {
                    return Err(BackendError::Device(format!(
                        "tick {tick}: a recorded frame has {} samples, not {FRAME}",
                        frame.len()
                    )));
                }
                self.frame.copy_from_slice(&frame);
                if let Some(tr) = truth {
                    self.shadow_s.copy_from_slice(&tr.speech);
                    self.shadow_n.copy_from_slice(&tr.noise);
                    r.speech.extend_from_slice(&tr.speech);
                    r.noise.extend_from_slice(&tr.noise);
                    r.span = (tr.span.0 as usize, tr.span.1 as usize);
                    r.target = tr.target.map(|t| t as usize);
                }
            }
            Input::Scenario(sc) => {
                if sc.at + FRAME > sc.mix.len() {
                    return Ok(false);
                }
                let r = sc.at..sc.at + FRAME;
                self.frame.copy_from_slice(&sc.mix[r.clone()]);
                self.shadow_s.copy_from_slice(&sc.speech[r.clone()]);
                self.shadow_n.copy_from_slice(&sc.noise[r]);
                sc.at += FRAME;
            }
            Input::Wav { samples, at } => {
                for v in self.frame.iter_mut() {
                    *v = samples[*at];
                    *at = (*at + 1) % samples.len();
                }
            }
            Input::Live(cap) => {
                // The device delivers in periods of several frames: queue them, play one per tick,
                // and if the loop fell behind by more than `max_queue` frames drop the oldest.
                if self.max_queue == 0
                    && let Some(f) = cap.next_frame(Duration::ZERO).map_err(BackendError::device)?
                {
                    self.queue.push_back(f);
                }
                while self.max_queue > 0 {
                    let Some(f) = cap.next_frame(Duration::ZERO).map_err(BackendError::device)? else { break };
                    if self.queue.len() >= self.max_queue {
                        self.queue.pop_front();
                        self.overruns += 1;
                    }
                    self.queue.push_back(f);
                }
                let Some(f) = self.queue.pop_front() else { return Ok(false) };
                for (o, s) in self.frame.iter_mut().zip(f) {
                    *o = f32::from(s) / 32768.0;
                }
            }
        }
        Ok(true)
    }
}

/// The `scenario` kind.
pub struct ScenarioKind;

impl BackendKind for ScenarioKind {
    const KIND: &'static str = "scenario";
    const ABOUT: &'static str =
        "the smart cochlea on keyword recordings mixed into noise at drawn levels and SNRs (10 ms frames, KWS as L3)";
    type Config = ScenarioConfig;

    fn check(c: &ScenarioConfig) -> Result<(), (String, String)> {
        if c.keywords.is_empty() {
            return Err(("keywords".into(), "at least one keyword recording is needed".into()));
        }
        check_episode("utterance_s", c.utterance_s)
    }

    fn build(c: ScenarioConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let mut keywords = Vec::new();
        for (word, p) in &c.keywords {
            let path = ctx.asset(&format!("keywords.{word}"), p)?;
            let samples =
                load_wav(&path).map_err(|e| BackendError::config(format!("keywords.{word}"), e.to_string()))?;
            keywords.push((word.clone(), samples));
        }
        let mut rng = Rng::seed(ctx.seed ^ 0xc0c1ea);
        let mut beds = vec![pink_noise(SAMPLE_RATE as usize * 8, &mut rng)];
        for (i, p) in c.noise.iter().enumerate() {
            let path = ctx.asset(&format!("noise[{i}]"), p)?;
            beds.push(load_wav(&path).map_err(|e| BackendError::config(format!("noise[{i}]"), e.to_string()))?);
        }
        let utterance = (c.utterance_s * f64::from(SAMPLE_RATE)) as usize / FRAME * FRAME;
        let sc = Scenario {
            keywords,
            beds,
            utterance,
            rng,
            mix: Vec::new(),
            speech: Vec::new(),
            noise: Vec::new(),
            span: (0, 0),
            target: None,
            at: 0,
        };
        let mut b =
            CochleaBackend::new(Self::KIND, ctx, Input::Scenario(Box::new(sc)), (utterance / FRAME) as u64, &c.model)?;
        for word in c.keywords.keys() {
            if CochleaBackend::class_of(&b.labels)(word).is_none() {
                return Err(BackendError::config(
                    format!("keywords.{word}"),
                    format!("not a class of {} (classes: {})", c.model.stem, b.labels.join(", ")),
                ));
            }
        }
        if let Input::Scenario(sc) = &mut b.input {
            sc.next(&CochleaBackend::class_of(&b.labels));
        }
        Ok(Box::new(b))
    }
}

/// The `wav` kind.
pub struct WavKind;

impl BackendKind for WavKind {
    const KIND: &'static str = "wav";
    const ABOUT: &'static str = "the smart cochlea on a WAV file, looped, paced by the loop's clock";
    type Config = WavConfig;

    fn check(c: &WavConfig) -> Result<(), (String, String)> {
        check_episode("episode_s", c.episode_s)
    }

    fn build(c: WavConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let path = ctx.asset("path", &c.path)?;
        let samples = load_wav(&path).map_err(|e| BackendError::config("path", e.to_string()))?;
        if samples.is_empty() {
            return Err(BackendError::config("path", format!("{}: no samples", path.display())));
        }
        let ticks = (c.episode_s / PERIOD.as_secs_f64()).round() as u64;
        Ok(Box::new(CochleaBackend::new(Self::KIND, ctx, Input::Wav { samples, at: 0 }, ticks, &c.model)?))
    }
}

/// The `cpal` kind.
pub struct CpalKind;

impl BackendKind for CpalKind {
    const KIND: &'static str = "cpal";
    const ABOUT: &'static str = "the smart cochlea on live capture through cpal (default input device, or `device`)";
    type Config = CpalConfig;
    /// `serve --mic [DEVICE]`: live capture instead of a scenario or a file, with the same spotter.
    const STANDS_IN: Option<StandIn> = Some(StandIn {
        option: "mic",
        replaces: &[ScenarioKind::KIND, WavKind::KIND],
        keep: &["model"],
        device: None,
        own_signals: false,
    });

    fn check(c: &CpalConfig) -> Result<(), (String, String)> {
        if !(c.max_queue_s.is_finite() && (0.01..=600.0).contains(&c.max_queue_s)) {
            return Err(("max_queue_s".into(), format!("must be in 0.01..=600 s, got {}", c.max_queue_s)));
        }
        check_episode("episode_s", c.episode_s)
    }

    fn build(c: CpalConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let cap = Capture::open_with(c.device.as_deref(), c.block_when_behind, &c.capture)
            .map_err(|e| BackendError::config("device", e.to_string()))?;
        let ticks = (c.episode_s / PERIOD.as_secs_f64()).round() as u64;
        let mut b = CochleaBackend::new(Self::KIND, ctx, Input::Live(Box::new(cap)), ticks, &c.model)?;
        // Blocking: take one frame per tick and queue nothing, so the device waits for the loop.
        b.max_queue =
            if c.block_when_behind { 0 } else { ((c.max_queue_s / PERIOD.as_secs_f64()).round() as usize).max(1) };
        Ok(Box::new(b))
    }
}

/// `source = { kind = "cochlea_replay", path = "DIR/cochlea.atirec", model = { … } }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// A cochlea recording (`atid serve --record`).
    pub path: PathBuf,
    #[serde(default)]
    pub model: ModelConfig,
}

/// The `cochlea_replay` kind: the recorded microphone frames through the same chain (levels,
/// enforced gain and suppression, the spotter), so another policy's gain and suppression are
/// applied to the same sound; a scenario's recording keeps its ground truth and its reward.
pub struct ReplayKind;

impl BackendKind for ReplayKind {
    const KIND: &'static str = "cochlea_replay";
    const ABOUT: &'static str = "a cochlea recording (`atid serve --record`) replayed through the chain and the loop";
    type Config = ReplayConfig;

    fn build(c: ReplayConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let path = ctx.asset("path", &c.path)?;
        let player = Player::open(&path).map_err(ati_record::build_error)?;
        let h = player.header().clone();
        let signals: Vec<String> = ctx.reflex.envelope().signals().iter().map(|s| s.name.clone()).collect();
        if h.signals != signals {
            return Err(BackendError::config(
                "path",
                format!("the recording's signals {:?} are not the device's {signals:?}", h.signals),
            ));
        }
        if h.period != PERIOD {
            return Err(BackendError::config(
                "path",
                format!("the recording's period is {:?}; the cochlea's is {PERIOD:?}", h.period),
            ));
        }
        // Whether it carries a scenario's ground truth: its first frame says.
        let truth = matches!(
            ati_record::first_input(&path).map_err(ati_record::build_error)?,
            Some(RawInput::Audio { truth: Some(_), .. })
        );
        let r = Replayed { player, truth, speech: Vec::new(), noise: Vec::new(), span: (0, 0), target: None };
        Ok(Box::new(CochleaBackend::new(Self::KIND, ctx, Input::Replay(Box::new(r)), h.ticks_per_episode, &c.model)?))
    }
}

impl Backend for CochleaBackend {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: self.kind,
            period: PERIOD,
            ticks_per_episode: self.episode_ticks.max(1),
            payload: PayloadKind::Audio,
            l3: Some(self.model.stem.clone()),
            publishes: Vec::new(),
            trace: Some(TraceKind::Spectrogram),
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        if !self.read(tick)? {
            return Ok(false);
        }
        let (levels, lv) = self.ear.listen(&self.frame).map_err(|e| BackendError::Device(e.to_string()))?;
        let r = Ear::readings(&self.envelope, &lv).map_err(|e| BackendError::Device(e.to_string()))?;
        out.copy_from_slice(&r.values()[..out.len()]);
        self.ear.commit(levels);
        let (target, tracks) = self.truth();
        let tracks = tracks.then_some((&self.shadow_s[..], &self.shadow_n[..]));
        self.reference
            .hear(&self.frame, tracks, &lv, &r, target)
            .map_err(|e| BackendError::Device(format!("keyword spotter: {e}")))?;
        self.probe = Some(lv);
        Ok(true)
    }

    fn actuate(&mut self, _tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
        self.ear.dsp.apply(setting).map_err(BackendError::device)?;
        let Some(lv) = self.probe.take() else { return Ok(Observation::default()) };
        let t = Instant::now();
        let before = self.ear.spotter.as_ref().map_or(0, |s| s.inferences);
        let (target, scenario) = self.truth();
        let heard = if scenario {
            let (s, n) = (&mut self.shadow_s, &mut self.shadow_n);
            self.ear.process(&mut self.frame, &mut [&mut s[..], &mut n[..]], &lv)
        } else {
            self.ear.process(&mut self.frame, &mut [], &lv)
        };
        let heard = heard.map_err(|e| BackendError::Device(format!("keyword spotter: {e}")))?;
        let latency = t.elapsed();
        for &v in self.ear.output() {
            if self.recent.len() == SAMPLE_RATE as usize {
                self.recent.pop_front();
            }
            self.recent.push_back(v);
        }
        let mut obs = Observation { qv: Some(heard.qv), ..Observation::default() };
        if let Some(sp) = self.ear.spotter.as_mut() {
            let ran = sp.inferences > before;
            if ran {
                let (frames, bands, data) = sp.spectrogram();
                obs.trace = Some(Trace::Spectrogram { frames: frames as u32, bands: bands as u32, data });
            }
            let avg = sp.detector.average();
            self.heard.hear(&avg, target, &self.keywords, scenario.then_some((&self.shadow_s[..], &self.shadow_n[..])));
            // L3's current answer: the best keyword's averaged score.
            let best = self.keywords.iter().copied().filter_map(|k| avg.get(k).map(|p| (k, *p))).fold(
                None,
                |b: Option<(usize, f32)>, (k, p)| match b {
                    Some((_, bp)) if bp >= p => b,
                    _ => Some((k, p)),
                },
            );
            // L3's answer is reported on the ticks it ran (every STRIDE frames).
            if let (Some((k, p)), true) = (best, ran) {
                obs.l3 = Some(L3Answer {
                    class: k,
                    label: self.labels.get(k).cloned().unwrap_or_default(),
                    confidence: p,
                    latency,
                });
            }
            obs.detections = heard
                .detections
                .iter()
                .map(|d| L3Answer {
                    class: d.class,
                    label: self.labels.get(d.class).cloned().unwrap_or_default(),
                    confidence: f32::from(d.score) / 255.0,
                    latency,
                })
                .collect();
        }
        obs.payload = Some(Payload::Audio { sample_rate: SAMPLE_RATE, samples: self.recent.iter().copied().collect() });
        Ok(obs)
    }

    fn dropped(&self) -> u64 {
        // Frames the tick queue overran, plus chunks the device thread could not queue.
        let device = match &self.input {
            Input::Live(cap) => cap.dropped(),
            _ => 0,
        };
        self.overruns + device
    }

    fn end_episode(&mut self) -> Option<f64> {
        // The utterance's ground truth: a scenario's own, or one rebuilt from its recording.
        let truth = match &self.input {
            Input::Scenario(sc) => Some(Truth { span: sc.span, speech: &sc.speech, noise: &sc.noise }),
            Input::Replay(r) if r.truth => Some(Truth { span: r.span, speech: &r.speech, noise: &r.noise }),
            _ => None,
        };
        let ours = self.heard.reward(truth.as_ref());
        let reward = ours.zip(self.reference.heard.reward(truth.as_ref())).map(|(a, b)| a - b);
        self.heard.clear();
        self.reference.next_utterance();
        if let Some(s) = self.ear.spotter.as_mut() {
            s.reset();
        }
        match &mut self.input {
            Input::Scenario(sc) => sc.next(&CochleaBackend::class_of(&self.labels)),
            Input::Replay(r) => {
                r.speech.clear();
                r.noise.clear();
            }
            _ => {}
        }
        reward
    }

    fn record(&mut self) -> Option<Replayable> {
        self.record = true;
        Some(COCHLEA_REPLAY)
    }

    fn take_raw(&mut self) -> Option<RawInput> {
        self.raw.take()
    }

    fn analyser(&self) -> Option<Arc<dyn Analyse>> {
        Some(self.clips.clone())
    }
}

/// QV and keyword spotting on a client's audio (its own small session: the KWS models are tens
/// of kB, so a second one costs nothing and an RPC never waits for the loop).
struct ClipAnalyser {
    spotter: Mutex<Spotter>,
    labels: Vec<String>,
    keywords: Vec<usize>,
}

impl Analyse for ClipAnalyser {
    fn analyse(&self, payload: &Payload, _knobs: &[f64]) -> Result<Observation, BackendError> {
        let Payload::Audio { sample_rate, samples } = payload else {
            return Err(BackendError::Payload("the cochlea takes 16-bit mono audio".into()));
        };
        if *sample_rate != SAMPLE_RATE {
            return Err(BackendError::Payload(format!("audio must be {SAMPLE_RATE} Hz, got {sample_rate}")));
        }
        if samples.len() < FRAME {
            return Err(BackendError::Payload(format!(
                "audio needs at least one 10 ms frame ({FRAME} samples), got {}",
                samples.len()
            )));
        }
        let x: Vec<f32> = samples.iter().map(|s| f32::from(*s) / 32768.0).collect();
        let clipped = samples.iter().filter(|s| **s == i16::MAX || **s == i16::MIN).count();
        let mut levels = Levels::default();
        let mut lv = None;
        for f in x.chunks_exact(FRAME) {
            lv = Some(levels.observe(f));
        }
        let mut qv = ati_core::QualityVector::new();
        qv.set(ati_core::Metric::RmsDbfs, f64::from(crate::dsp::dbfs(rms(&x))))
            .set(ati_core::Metric::ClippingRatio, clipped as f64 / samples.len() as f64);
        if let Some(lv) = lv {
            qv.set(ati_core::Metric::NoiseFloorDbfs, f64::from(lv.noise))
                .set(ati_core::Metric::SnrDb, f64::from(lv.snr_db()));
        }
        let t = Instant::now();
        let mut sp = self.spotter.lock().unwrap_or_else(|p| p.into_inner());
        sp.reset();
        let detections = sp.push(samples).map_err(|e| BackendError::Device(format!("keyword spotter: {e}")))?;
        let avg = sp.detector.average();
        let latency = t.elapsed();
        let answer = |k: usize, p: f32| L3Answer {
            class: k,
            label: self.labels.get(k).cloned().unwrap_or_default(),
            confidence: p,
            latency,
        };
        let best = self
            .keywords
            .iter()
            .copied()
            .filter_map(|k| avg.get(k).map(|p| (k, *p)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        Ok(Observation {
            qv: Some(qv),
            l3: best.map(|(k, p)| answer(k, p)),
            detections: detections.iter().map(|d| answer(d.class, f32::from(d.score) / 255.0)).collect(),
            ..Observation::default()
        })
    }
}
