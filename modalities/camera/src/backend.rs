//! The simulated camera as a runtime backend (`source = { kind = "sim_camera", … }`): the
//! camera simulator circling the paper's track, one scene per lap. Each tick it reads the track's
//! light sensor and IMU; on every `l3_every`-th frame it renders with the enforced exposure/ISO,
//! measures the QV and runs L3. It publishes the track's 3-axis IMU samples on the bus
//! (`{name}/imu_sample`) for a simulated IMU riding the same track.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::reward::{LapReward, Reward};
use ati_core::escalation::Payload;
use ati_core::qv::Metric;
use ati_core::rng::Rng;
use ati_core::{Enforced, SensorControl, Timestamp};
use ati_record::Player;
use ati_runtime::bus::IMU_SAMPLE;
use ati_runtime::{
    Analyse, Backend, BackendError, BackendKind, BuildContext, Bus, Capabilities, L3Answer, Observation, PayloadKind,
    RawInput, Replayable,
};
use serde::Deserialize;

use crate::classifier::{self, Classifier, INPUT, ModelError, View};
use crate::device::SimCamera as Device;
use crate::experiment::{Rig, RigConfig, Sensing, frame_seed};
use crate::photo::Frame;
use crate::quality::{QvScratch, quality};
use crate::scene::{Scene, load_scenes, short_labels};
use crate::sensor::{Capture, SensorModel};
use crate::track::{Lap, Light};

/// `source = { kind = "sim_camera", scenes = "data/scenes", model = "models/efficientnet-lite0", … }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimCameraConfig {
    /// Folder with a scenes.toml.
    pub scenes: PathBuf,
    /// Folder with efficientnet_lite0.onnx and imagenet_labels.txt; omit to run without L3.
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// bright | dark | alternating (per lap).
    #[serde(default = "alternating")]
    pub light: String,
    /// Render, measure and classify every n-th frame.
    #[serde(default = "three")]
    pub l3_every: u32,
}

fn alternating() -> String {
    "alternating".into()
}
fn three() -> u32 {
    3
}

/// The camera's frame period (30 fps).
pub const FRAME_PERIOD: Duration = Duration::from_nanos(33_333_333);

pub struct SimCameraBackend {
    rig: Rig,
    scenes: Vec<Scene>,
    camera: Device,
    light: Light,
    l3_every: u32,
    lap: Option<(usize, Lap)>,
    meter: FrameMeter,
    bus: Arc<Bus>,
    imu_topic: String,
    rng: Rng,
}

impl BackendKind for SimCameraBackend {
    const KIND: &'static str = "sim_camera";
    const ABOUT: &'static str =
        "the physics-grounded camera simulator on the paper's track (exposure, ISO; L3 EfficientNet-Lite0)";
    type Config = SimCameraConfig;
    const PUBLISHES: &'static [&'static str] = &[IMU_SAMPLE];

    fn check(c: &SimCameraConfig) -> Result<(), (String, String)> {
        if !["bright", "dark", "alternating"].contains(&c.light.as_str()) {
            return Err(("light".into(), format!("`{}`: expected bright, dark or alternating", c.light)));
        }
        if c.l3_every == 0 {
            return Err(("l3_every".into(), "must be at least 1".into()));
        }
        Ok(())
    }

    fn build(c: SimCameraConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let classifier = load_l3(c.model.as_deref(), ctx)?;
        let class_names = match &classifier {
            Some(clf) => short_labels(clf.lock().unwrap_or_else(|p| p.into_inner()).labels()),
            None => Vec::new(),
        };
        let dir = ctx.asset("scenes", &c.scenes)?;
        let scenes = load_scenes(&dir, &class_names, 480).map_err(|e| BackendError::config("scenes", e.to_string()))?;
        if scenes.is_empty() {
            return Err(BackendError::config("scenes", format!("{} has no scenes", dir.display())));
        }
        let light = match c.light.as_str() {
            "bright" => Light::Bright,
            "dark" => Light::Dark,
            _ => Light::Alternating,
        };
        let cfg = RigConfig { seed: ctx.seed, reward_alpha: ctx.reward_alpha, ..RigConfig::default() };
        let rig = Rig::new(cfg, ctx.reflex.clone());
        let rig_model = rig.model;
        let camera =
            Device::new(&[ctx.reflex.envelope()]).map_err(|e| BackendError::config("device", e.to_string()))?;
        Ok(Box::new(Self {
            rig,
            scenes,
            camera,
            light,
            l3_every: c.l3_every.max(1),
            lap: None,
            meter: FrameMeter::new(classifier, rig_model, ctx.reward_alpha),
            bus: ctx.bus.clone(),
            imu_topic: Bus::topic(ctx.name, IMU_SAMPLE),
            rng: Rng::seed(ctx.seed ^ 0x1a3),
        }))
    }
}

impl SimCameraBackend {
    fn position(&self, n: u64) -> (u64, usize) {
        let fpl = u64::from(self.rig.track.frames_per_lap().max(1));
        (n / fpl, (n % fpl) as usize)
    }

    fn lap(&mut self, lap_no: u64) -> &Lap {
        let scene = (lap_no % self.scenes.len() as u64) as usize;
        if self.lap.as_ref().is_none_or(|(_, l)| l.lap != lap_no) {
            self.lap = Some((scene, self.rig.lap_of(scene, self.light, lap_no)));
        }
        match &self.lap {
            Some((_, l)) => l,
            None => unreachable!("set above"),
        }
    }

    /// The 3-axis IMU sample of frame `n` on this track, in the vehicle frame (x forward, y left,
    /// z up; level): yaw and pitch rates plus the track's vibration as roll, so |ω| is the track's
    /// gyro reading; the linear acceleration along x on top of gravity; small sensor noise.
    fn imu_sample(&mut self, n: u64) -> [f64; 7] {
        let (lap_no, i) = self.position(n);
        let f = self.lap(lap_no).frames[i];
        let base = f.yaw_rate * f.yaw_rate + f.pitch_rate * f.pitch_rate;
        let roll = (f.gyro * f.gyro - base).max(0.0).sqrt();
        let r = &mut self.rng;
        let mut noisy = |v: f64, sd: f64| v + sd * r.normal();
        const G: f64 = 9.80665;
        [
            n as f64 * FRAME_PERIOD.as_secs_f64(),
            noisy(roll, 0.003),
            noisy(f.pitch_rate, 0.003),
            noisy(f.yaw_rate, 0.003),
            noisy(f.acc, 0.02),
            noisy(0.0, 0.02),
            noisy(G, 0.02),
        ]
    }
}

impl Backend for SimCameraBackend {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: Self::KIND,
            period: FRAME_PERIOD,
            ticks_per_episode: u64::from(self.rig.track.frames_per_lap().max(1)),
            payload: PayloadKind::Image,
            l3: self.meter.l3(),
            publishes: vec![IMU_SAMPLE],
            trace: None,
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        let (lap_no, i) = self.position(tick);
        let f = self.lap(lap_no).frames[i];
        for (s, o) in self.rig.reflex.envelope().signals().iter().zip(out.iter_mut()) {
            *o = match s.name.as_str() {
                "lux" => f.lux_reading,
                "acc" => f.acc,
                "gyro" => f.gyro,
                _ => s.min,
            };
        }
        let imu = self.imu_sample(tick);
        self.bus.publish(&self.imu_topic, &imu);
        Ok(true)
    }

    fn actuate(&mut self, tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
        self.camera.apply(setting).map_err(BackendError::device)?;
        let (lap_no, i) = self.position(tick);
        if !(i as u32).is_multiple_of(self.l3_every) {
            return Ok(Observation::default());
        }
        let capture = self.camera.capture();
        self.lap(lap_no);
        let Some((scene, lap)) = self.lap.as_ref() else { return Ok(Observation::default()) };
        let f = &lap.frames[i];
        let seed = frame_seed(self.rig.cfg.seed, *scene, lap_no, f.index);
        let (frame, _) = self.rig.render(lap, f, &self.scenes[*scene], Sensing::L1L2, capture, 1, seed);
        Ok(self.meter.measure(frame, capture))
    }

    fn end_episode(&mut self) -> Option<f64> {
        self.meter.finish()
    }

    fn record(&mut self) -> Option<Replayable> {
        Some(self.meter.record(&knob_names(self.rig.reflex.envelope())))
    }

    fn take_raw(&mut self) -> Option<RawInput> {
        self.meter.take_raw()
    }

    fn analyser(&self) -> Option<Arc<dyn Analyse>> {
        let exposure = self.rig.reflex.envelope().knob_index("exposure")?;
        let iso = self.rig.reflex.envelope().knob_index("iso")?;
        Some(self.meter.analyser(exposure, iso))
    }
}

/// How every camera backend is replayed: frames as captured, measured again (QV, L3, the lap
/// reward) by `camera_replay` with the recorded source's L3 model.
pub const CAMERA_REPLAY: Replayable = Replayable { kind: CameraReplayBackend::KIND, keep: &["model"] };

/// L3 from a model folder (`efficientnet_lite0.onnx`, `imagenet_labels.txt`) as every camera
/// backend's `model` key names it; `None`: no L3.
pub fn load_l3(
    model: Option<&std::path::Path>,
    ctx: &BuildContext,
) -> Result<Option<Arc<Mutex<Classifier>>>, BackendError> {
    let Some(dir) = model else { return Ok(None) };
    let dir = ctx.asset("model", dir)?;
    let clf = Classifier::load(&dir.join("efficientnet_lite0.onnx"), &dir.join("imagenet_labels.txt"), 1)
        .map_err(|e| BackendError::config("model", format!("{}: {e}", dir.display())))?;
    Ok(Some(Arc::new(Mutex::new(clf))))
}

/// The envelope's knob names, in order.
pub fn knob_names(env: &ati_core::Envelope) -> Vec<String> {
    env.knobs().iter().map(|k| k.name.clone()).collect()
}

/// `source = { kind = "camera_replay", path = "DIR/camera.atirec", model = "models/efficientnet-lite0" }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraReplayConfig {
    /// A camera recording (`atid serve --record`).
    pub path: PathBuf,
    /// L3's folder (as for `sim_camera`); omit to replay without L3.
    #[serde(default)]
    pub model: Option<PathBuf>,
}

/// A recorded camera, replayed on the loop's clock: each tick gives the recorded readings, and a
/// tick that measured a frame measures the recorded frame again (QV, L3, the lap reward) with the
/// exposure and ISO it was captured with. A sensor's exposure cannot be changed after the fact,
/// so under another policy the frames are still the recorded ones: the replay shows what that
/// policy would have decided, and what L3 makes of the frames.
pub struct CameraReplayBackend {
    player: Player,
    meter: FrameMeter,
    /// Indices of exposure and iso among the recorded knobs.
    exposure: Option<usize>,
    iso: Option<usize>,
    current: Option<ati_runtime::RawTick>,
    camera: Device,
}

impl BackendKind for CameraReplayBackend {
    const KIND: &'static str = "camera_replay";
    const ABOUT: &'static str = "a camera recording (`atid serve --record`) replayed through the loop: its readings, \
        and its frames measured again";
    type Config = CameraReplayConfig;

    fn build(c: CameraReplayConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let player = Player::open(&ctx.asset("path", &c.path)?).map_err(ati_record::build_error)?;
        let h = player.header();
        let env = ctx.reflex.envelope();
        let signals: Vec<String> = env.signals().iter().map(|s| s.name.clone()).collect();
        if h.signals != signals || h.knobs != knob_names(env) {
            return Err(BackendError::config(
                "path",
                format!(
                    "the recording's signals {:?} and knobs {:?} are not the device's {:?} and {:?}",
                    h.signals,
                    h.knobs,
                    signals,
                    knob_names(env)
                ),
            ));
        }
        let classifier = load_l3(c.model.as_deref(), ctx)?;
        let camera = Device::new(&[env]).map_err(|e| BackendError::config("device", e.to_string()))?;
        let (exposure, iso) = (h.knobs.iter().position(|k| k == "exposure"), h.knobs.iter().position(|k| k == "iso"));
        Ok(Box::new(Self {
            player,
            meter: FrameMeter::new(classifier, SensorModel::PHONE, ctx.reward_alpha),
            exposure,
            iso,
            current: None,
            camera,
        }))
    }
}

impl Backend for CameraReplayBackend {
    fn capabilities(&self) -> Capabilities {
        let h = self.player.header();
        Capabilities {
            kind: Self::KIND,
            period: h.period,
            ticks_per_episode: h.ticks_per_episode,
            payload: PayloadKind::Image,
            l3: self.meter.l3(),
            publishes: Vec::new(),
            trace: None,
        }
    }

    fn sample(&mut self, tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        self.current = self.player.at(tick).map_err(BackendError::device)?;
        Player::sample(self.current.as_ref(), out)
    }

    fn actuate(&mut self, _tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
        self.camera.apply(setting).map_err(BackendError::device)?;
        let Some(RawInput::Image { width, height, rgb, applied }) = self.current.take().and_then(|t| t.input) else {
            return Ok(Observation::default());
        };
        let at = |i: Option<usize>| i.and_then(|i| applied.get(i).copied()).unwrap_or(0.0);
        let capture = Capture { exposure_s: at(self.exposure), iso: at(self.iso) };
        Ok(self.meter.measure(Frame { width: width as usize, height: height as usize, rgb }, capture))
    }

    fn end_episode(&mut self) -> Option<f64> {
        self.meter.finish()
    }

    fn record(&mut self) -> Option<Replayable> {
        Some(self.meter.record(&self.player.header().knobs.clone()))
    }

    fn take_raw(&mut self) -> Option<RawInput> {
        self.meter.take_raw()
    }

    fn analyser(&self) -> Option<Arc<dyn Analyse>> {
        Some(self.meter.analyser(self.exposure?, self.iso?))
    }
}

/// A camera backend's measurement of one frame: its QV, L3's answer (credited to the episode's
/// lap reward) and the frame as L4's payload. Every camera backend measures through this.
pub struct FrameMeter {
    classifier: Option<Arc<Mutex<Classifier>>>,
    model: SensorModel,
    reward: LapReward,
    scratch: QvScratch,
    input: Vec<f32>,
    /// While recording: the envelope's knob names, and the last frame measured.
    record: Option<Vec<String>>,
    raw: Option<RawInput>,
}

impl FrameMeter {
    pub fn new(classifier: Option<Arc<Mutex<Classifier>>>, model: SensorModel, reward_alpha: f64) -> Self {
        Self {
            classifier,
            model,
            reward: LapReward::new(reward_alpha),
            scratch: QvScratch::default(),
            input: vec![0.0; 3 * INPUT * INPUT],
            record: None,
            raw: None,
        }
    }

    /// Keeps every measured frame, with the capture's values for these knobs (exposure, iso), for
    /// [`FrameMeter::take_raw`]. Every camera backend is recorded through this.
    pub fn record(&mut self, knobs: &[String]) -> Replayable {
        self.record = Some(knobs.to_vec());
        CAMERA_REPLAY
    }

    /// The frame measured since the last call, while recording.
    pub fn take_raw(&mut self) -> Option<RawInput> {
        self.raw.take()
    }

    /// The L3 model's name, if there is one.
    pub fn l3(&self) -> Option<String> {
        self.classifier.as_ref().map(|_| "efficientnet-lite0".to_string())
    }

    /// QV and L3 on `frame`, captured with `capture`.
    pub fn measure(&mut self, frame: Frame, capture: Capture) -> Observation {
        if let Some(knobs) = &self.record {
            let applied = knobs
                .iter()
                .map(|k| match k.as_str() {
                    "exposure" => capture.exposure_s,
                    "iso" => capture.iso,
                    _ => f64::NAN,
                })
                .collect();
            self.raw = Some(RawInput::Image {
                width: frame.width as u32,
                height: frame.height as u32,
                rgb: frame.rgb.clone(),
                applied,
            });
        }
        let qv = quality(&frame, capture, &self.model, &mut self.scratch);
        let mut obs = Observation { qv: Some(qv), ..Observation::default() };
        if let Some(clf) = &self.classifier {
            match classify(clf, &frame, &mut self.input) {
                Ok(a) => {
                    self.reward.observe(f64::from(a.confidence), qv.get(Metric::Sharpness).unwrap_or(0.0));
                    obs.l3 = Some(a);
                }
                Err(e) => obs.l3_error = Some(e.to_string()),
            }
        }
        obs.payload = Some(Payload::Image {
            width: frame.width as u32,
            height: frame.height as u32,
            channels: 3,
            data: frame.rgb,
        });
        obs
    }

    /// The episode's lap reward; resets the tally.
    pub fn finish(&mut self) -> Option<f64> {
        self.reward.finish()
    }

    /// QV and L3 on a client's frame (the `exposure` and `iso` knobs at these indices).
    pub fn analyser(&self, exposure: usize, iso: usize) -> Arc<dyn Analyse> {
        Arc::new(FrameAnalyser { classifier: self.classifier.clone(), model: self.model, exposure, iso })
    }
}

/// QV and L3 on a client's frame. It shares L3's session with the loop: a call waits at most
/// for one inference in progress, never for a render.
struct FrameAnalyser {
    classifier: Option<Arc<Mutex<Classifier>>>,
    model: SensorModel,
    exposure: usize,
    iso: usize,
}

impl Analyse for FrameAnalyser {
    fn analyse(&self, payload: &Payload, knobs: &[f64]) -> Result<Observation, BackendError> {
        let Payload::Image { width, height, channels: 3, data } = payload else {
            return Err(BackendError::Payload("the camera takes RGB frames (3 channels)".into()));
        };
        let frame = Frame { width: *width as usize, height: *height as usize, rgb: data.clone() };
        let capture = Capture {
            exposure_s: knobs.get(self.exposure).copied().unwrap_or(0.0),
            iso: knobs.get(self.iso).copied().unwrap_or(0.0),
        };
        let qv = quality(&frame, capture, &self.model, &mut QvScratch::default());
        let mut obs = Observation { qv: Some(qv), ..Observation::default() };
        if let Some(clf) = &self.classifier {
            obs.l3 =
                Some(classify(clf, &frame, &mut Vec::new()).map_err(|e| BackendError::Device(format!("L3: {e}")))?);
        }
        Ok(obs)
    }
}

/// L3 on one frame: centre view, preprocessed as the model expects (outside the session's lock).
pub fn classify(clf: &Mutex<Classifier>, frame: &Frame, input: &mut Vec<f32>) -> Result<L3Answer, ModelError> {
    input.resize(3 * INPUT * INPUT, 0.0);
    classifier::preprocess(frame, View::centre(frame.width, frame.height), input);
    let t = Instant::now();
    let mut clf = clf.lock().unwrap_or_else(|p| p.into_inner());
    let p = clf.classify(input, 1)?.into_iter().next().ok_or_else(|| ModelError::Inference("no output".into()))?;
    let label = clf.labels().get(p.class).cloned().unwrap_or_default();
    Ok(L3Answer { class: p.class, label, confidence: p.confidence, latency: t.elapsed() })
}
