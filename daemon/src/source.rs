//! Where a modality's readings and frames come from in `atid serve`: the camera simulator
//! circling its track (ati-camera), or scripted readings for a device without a simulator.
//!
//! A source takes only [`Enforced`] settings: the sim camera is a [`SensorControl`] backend, so
//! what it renders was set by L1.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ati_camera::classifier::{self, Classifier, INPUT, ModelError, View};
use ati_camera::device::{DeviceError, SimCamera};
use ati_camera::experiment::{Rig, RigConfig, Sensing, frame_seed};
use ati_camera::quality::quality;
use ati_camera::scene::{Scene, SceneError, load_scenes, short_labels};
use ati_camera::track::{Lap, Light};
use ati_core::calibration::reward::{LapReward, Reward};
use ati_core::qv::{Metric, QualityVector};
use ati_core::{Enforced, Reflex, SensorControl};

use ati_imu::modality::ImuFrontEnd;
use ati_imu::{FilterKind, G};
use nalgebra::Vector3;

use crate::config::SourceConfig;
use crate::track::ScriptedTrack;

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("scenes: {0}")]
    Scenes(#[from] SceneError),
    #[error("L3 model in {dir}: {source}")]
    Model { dir: PathBuf, source: ModelError },
    #[error("camera: {0}")]
    Device(#[from] DeviceError),
    #[error("scene folder {0} has no scenes")]
    NoScenes(PathBuf),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
    #[error("filter: {0}")]
    Filter(#[from] ati_imu::modality::ForeignSetting),
}

/// How an IMU modality and the camera it rides exchange motion, one frame apart: the camera's
/// track publishes each frame's 3-axis IMU sample (`feed`); the IMU modality filters it and
/// publishes its motion readings (`state`: |linear acceleration|, |angular rate|), which the
/// camera's L1/L2 read on the next frame.
#[derive(Debug, Default)]
pub struct MotionBus {
    pub feed: std::sync::Mutex<Option<ati_imu::Sample>>,
    pub state: std::sync::Mutex<Option<[f64; 2]>>,
}

impl MotionBus {
    fn put_feed(&self, s: ati_imu::Sample) {
        *self.feed.lock().unwrap_or_else(|p| p.into_inner()) = Some(s);
    }
    fn feed(&self) -> Option<ati_imu::Sample> {
        *self.feed.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn put_state(&self, v: [f64; 2]) {
        *self.state.lock().unwrap_or_else(|p| p.into_inner()) = Some(v);
    }
    pub fn state(&self) -> Option<[f64; 2]> {
        *self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// L3's answer on one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct L3Answer {
    pub class: usize,
    pub label: String,
    pub confidence: f32,
    pub latency: Duration,
}

/// What one actuated frame produced (empty on frames that are not rendered).
#[derive(Debug, Clone, Default)]
pub struct Observation {
    pub qv: Option<QualityVector>,
    pub l3: Option<L3Answer>,
    /// The frame's L3 error, if inference failed (the loop goes on without L3 for this frame).
    pub l3_error: Option<String>,
    /// The rendered frame (what L4 would get on escalation).
    pub frame: Option<ati_camera::photo::Frame>,
}

pub enum Source {
    Camera(Box<CameraSource>),
    Imu(Box<ImuSource>),
    Scripted(ScriptedTrack),
}

/// The IMU riding a simulated camera's track: its front end (bias, filter, reward) on the samples
/// the camera's track publishes.
pub struct ImuSource {
    pub front: ImuFrontEnd,
    current: Option<ati_imu::Sample>,
    readings: [f64; 2],
}

impl Source {
    pub fn new(cfg: &SourceConfig, reflex: &Reflex, seed: u64, reward_alpha: f64) -> Result<Self, SourceError> {
        match cfg {
            SourceConfig::Scripted => Ok(Source::Scripted(ScriptedTrack::new(seed))),
            SourceConfig::SimImu { .. } => {
                let front = ImuFrontEnd::new(reflex.envelope().device(), reflex, FilterKind::Madgwick)?;
                Ok(Source::Imu(Box::new(ImuSource { front, current: None, readings: [0.0; 2] })))
            }
            SourceConfig::SimCamera { scenes, model, light, l3_every, motion } => {
                let light = match light.as_str() {
                    "bright" => Light::Bright,
                    "dark" => Light::Dark,
                    _ => Light::Alternating,
                };
                CameraSource::new(scenes, model.as_deref(), light, *l3_every, reflex, seed, reward_alpha)
                    .map(|mut c| {
                        c.motion_from_imu = motion.is_some();
                        Source::Camera(Box::new(c))
                    })
            }
        }
    }

    /// The frames of one episode (a lap).
    pub fn frames_per_episode(&self) -> u64 {
        match self {
            Source::Camera(c) => u64::from(c.rig.track.frames_per_lap()),
            // One-second episodes: the filter's gain is chosen per second of motion.
            Source::Imu(_) => 30,
            Source::Scripted(t) => (t.lap_s * 30.0).round() as u64,
        }
    }

    /// Readings for frame `n` (30 fps), one per signal of the envelope, in its order. An IMU with
    /// no sample yet gives NaN readings (the loop holds or waits).
    pub fn sample(&mut self, n: u64, reflex: &Reflex, bus: &MotionBus) -> Vec<f64> {
        match self {
            Source::Camera(c) => {
                let mut v = c.sample(n, reflex);
                bus.put_feed(c.imu_sample(n));
                if let (true, Some([acc, gyro])) = (c.motion_from_imu, bus.state()) {
                    for (s, x) in reflex.envelope().signals().iter().zip(v.iter_mut()) {
                        match s.name.as_str() {
                            "acc" => *x = acc,
                            "gyro" => *x = gyro,
                            _ => {}
                        }
                    }
                }
                v
            }
            Source::Imu(i) => {
                i.current = bus.feed();
                let Some(s) = i.current else { return vec![f64::NAN; reflex.envelope().signals().len()] };
                i.readings = i.front.readings(&s);
                let [acc, gyro] = i.readings;
                reflex.envelope().signals().iter().map(|sig| if sig.name == "gyro" { gyro } else if sig.name == "acc" { acc } else { sig.min }).collect()
            }
            Source::Scripted(t) => t.readings(reflex.envelope(), n as f64 / 30.0),
        }
    }

    /// Applies L1's setting; renders, measures and classifies when the frame is due.
    pub fn actuate(&mut self, n: u64, setting: Enforced, bus: &MotionBus) -> Result<Observation, SourceError> {
        match self {
            Source::Camera(c) => c.actuate(n, setting),
            Source::Imu(i) => {
                i.front.device.apply(setting)?;
                if let Some(s) = i.current.take() {
                    i.front.step(&s);
                    bus.put_state(i.readings);
                }
                Ok(Observation::default())
            }
            // No device behind scripted readings: the setting is only reported.
            Source::Scripted(_) => Ok(Observation::default()),
        }
    }

    /// The episode's L2 reward (§4.3), if L3 saw anything.
    pub fn finish_episode(&mut self) -> Option<f64> {
        match self {
            Source::Camera(c) => c.reward.finish(),
            Source::Imu(i) => i.front.take_reward(),
            Source::Scripted(_) => None,
        }
    }
}

pub struct CameraSource {
    pub rig: Rig,
    pub scenes: Vec<Scene>,
    pub classifier: Option<Classifier>,
    camera: SimCamera,
    light: Light,
    l3_every: u32,
    lap: Option<(usize, Lap)>,
    reward: LapReward,
    gray: ati_camera::quality::QvScratch,
    input: Vec<f32>,
    /// Motion readings come from an IMU modality (through the [`MotionBus`]).
    pub motion_from_imu: bool,
    rng: ati_core::rng::Rng,
}

impl CameraSource {
    fn new(
        scenes: &Path,
        model: Option<&Path>,
        light: Light,
        l3_every: u32,
        reflex: &Reflex,
        seed: u64,
        reward_alpha: f64,
    ) -> Result<Self, SourceError> {
        let (classifier, class_names) = match model {
            Some(dir) => {
                let load = || Classifier::load(&dir.join("efficientnet_lite0.onnx"), &dir.join("imagenet_labels.txt"), 1);
                let c = load().map_err(|source| SourceError::Model { dir: dir.to_path_buf(), source })?;
                let names = short_labels(c.labels());
                (Some(c), names)
            }
            None => (None, Vec::new()),
        };
        let scenes_v = load_scenes(scenes, &class_names, 480)?;
        if scenes_v.is_empty() {
            return Err(SourceError::NoScenes(scenes.to_path_buf()));
        }
        let cfg = RigConfig { seed, reward_alpha, ..RigConfig::default() };
        let rig = Rig::new(cfg, reflex.clone());
        let camera = SimCamera::new(&[reflex.envelope()])?;
        Ok(Self {
            rig,
            scenes: scenes_v,
            classifier,
            camera,
            light,
            l3_every: l3_every.max(1),
            lap: None,
            reward: LapReward::new(reward_alpha),
            gray: Default::default(),
            input: vec![0.0; 3 * INPUT * INPUT],
            motion_from_imu: false,
            rng: ati_core::rng::Rng::seed(seed ^ 0x1a3),
        })
    }

    fn position(&self, n: u64) -> (u64, usize) {
        let fpl = u64::from(self.rig.track.frames_per_lap().max(1));
        (n / fpl, (n % fpl) as usize)
    }

    fn lap(&mut self, lap_no: u64) -> &Lap {
        let scene = (lap_no % self.scenes.len() as u64) as usize;
        if self.lap.as_ref().is_none_or(|(_, l)| l.lap != lap_no) {
            self.lap = Some((scene, self.rig.lap_of(scene, self.light, lap_no)));
        }
        &self.lap.as_ref().expect("set above").1
    }

    fn sample(&mut self, n: u64, reflex: &Reflex) -> Vec<f64> {
        let (lap_no, i) = self.position(n);
        let f = self.lap(lap_no).frames[i].clone();
        reflex
            .envelope()
            .signals()
            .iter()
            .map(|s| match s.name.as_str() {
                "lux" => f.lux_reading,
                "acc" => f.acc,
                "gyro" => f.gyro,
                _ => s.min,
            })
            .collect()
    }

    /// The 3-axis IMU sample of frame `n` on this track, in the vehicle frame (x forward, y left,
    /// z up; level): yaw and pitch rates plus the track's vibration as roll, so |ω| is the track's
    /// gyro reading; the linear acceleration along x on top of gravity; small sensor noise.
    pub fn imu_sample(&mut self, n: u64) -> ati_imu::Sample {
        let (lap_no, i) = self.position(n);
        let f = self.lap(lap_no).frames[i].clone();
        let base = f.yaw_rate * f.yaw_rate + f.pitch_rate * f.pitch_rate;
        let roll = (f.gyro * f.gyro - base).max(0.0).sqrt();
        let noise = |r: &mut ati_core::rng::Rng, sd: f64| Vector3::new(sd * r.normal(), sd * r.normal(), sd * r.normal());
        ati_imu::Sample {
            t_s: n as f64 / 30.0,
            gyro: Vector3::new(roll, f.pitch_rate, f.yaw_rate) + noise(&mut self.rng, 0.003),
            acc: Vector3::new(f.acc, 0.0, G) + noise(&mut self.rng, 0.02),
            mag: None,
        }
    }

    /// The scene in view on lap `lap_no`.
    pub fn scene_of(&self, lap_no: u64) -> &Scene {
        &self.scenes[(lap_no % self.scenes.len() as u64) as usize]
    }

    fn actuate(&mut self, n: u64, setting: Enforced) -> Result<Observation, SourceError> {
        self.camera.apply(setting)?;
        let (lap_no, i) = self.position(n);
        if i as u32 % self.l3_every != 0 {
            return Ok(Observation::default());
        }
        let capture = self.camera.capture();
        self.lap(lap_no);
        let Some((scene, lap)) = self.lap.as_ref() else { return Ok(Observation::default()) };
        let f = &lap.frames[i];
        let seed = frame_seed(self.rig.cfg.seed, *scene, lap_no, f.index);
        let (frame, _) = self.rig.render(lap, f, &self.scenes[*scene], Sensing::L1L2, capture, 1, seed);
        let qv = quality(&frame, capture, &self.rig.model, &mut self.gray);
        let mut obs = Observation { qv: Some(qv), ..Observation::default() };
        if let Some(clf) = self.classifier.as_mut() {
            match classify(clf, &frame, &mut self.input) {
                Ok(a) => {
                    self.reward.observe(f64::from(a.confidence), qv.get(Metric::Sharpness).unwrap_or(0.0));
                    obs.l3 = Some(a);
                }
                Err(e) => obs.l3_error = Some(e.to_string()),
            }
        }
        obs.frame = Some(frame);
        Ok(obs)
    }
}

/// L3 on one frame: centre view, preprocessed as the model expects.
pub fn classify(clf: &mut Classifier, frame: &ati_camera::photo::Frame, input: &mut Vec<f32>) -> Result<L3Answer, ModelError> {
    input.resize(3 * INPUT * INPUT, 0.0);
    classifier::preprocess(frame, View::centre(frame.width, frame.height), input);
    let t = Instant::now();
    let p = clf.classify(input, 1)?.into_iter().next().ok_or_else(|| ModelError::Inference("no output".into()))?;
    let label = clf.labels().get(p.class).cloned().unwrap_or_default();
    Ok(L3Answer { class: p.class, label, confidence: p.confidence, latency: t.elapsed() })
}
