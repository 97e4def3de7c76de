//! Laps under each sensing strategy (§5.1): AE, EIS, L1 and L1/L2, with L3 on the frames and the
//! in-process L4 where an inference path needs it. A lap is simulated frame by frame in simulated
//! time; L3 runs every `l3_every`-th frame (batched at the end of the lap — no control decision
//! depends on it within a lap), and L4 runs on at most two frames of the lap.
//!
//! L1 and L1/L2 run the runtime's [`EpisodeLoop`] — the loop `atid serve` runs — with one lap as
//! one episode: L1 every frame, L2's arm once per lap from the previous lap's mean readings, the
//! lap's reward credited to the realised arm, the consolidation rule after every learned lap. L1
//! alone is that loop with an empty table (L2 plays the zero arm). AE and EIS are the phone's own
//! auto-exposure inside the hardware-only envelope, outside ATI's loop by design.
//!
//! Common random numbers: a lap's IMU, light, object placement and sensor-noise seeds depend only on
//! (seed, scene, lap), so every strategy faces the same laps.

use crate::lap::{LapRoute, LapRule};
use crate::reward::{LapReward, Reward};
use ati_core::calibration::{Consolidation, Mode, Strategy};
use ati_core::rng::Rng;
use ati_core::{Envelope, Metric, QualityVector, Reflex, SensorControl, SpecError, Timestamp};
use ati_runtime::{EpisodeLoop, LoopConfig};

use crate::ae::{AeProfile, AutoExposure, Eis};
use crate::classifier::{self, Classifier, INPUT, ModelError, Prediction, View};
use crate::device::SimCamera;
use crate::photo::Frame;
use crate::quality::quality;
use crate::scene::Scene;
use crate::sensor::{Capture, SensorModel};
use crate::track::{FrameState, Lap, Light, Track, TrackConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Sensing {
    #[serde(rename = "AE")]
    Ae,
    #[serde(rename = "EIS")]
    Eis,
    #[serde(rename = "L1")]
    L1,
    #[serde(rename = "L1/L2")]
    L1L2,
    /// One (exposure, ISO) held for the whole lap through the hardware-only envelope: the
    /// exposure × ISO sweep (`atid bench laps --sweep`). Not one of the paper's strategies.
    #[serde(rename = "fixed")]
    Fixed,
}

impl Sensing {
    pub const ALL: [Sensing; 4] = [Sensing::Ae, Sensing::Eis, Sensing::L1, Sensing::L1L2];
    pub fn name(self) -> &'static str {
        match self {
            Sensing::Ae => "AE",
            Sensing::Eis => "EIS",
            Sensing::L1 => "L1",
            Sensing::L1L2 => "L1/L2",
            Sensing::Fixed => "fixed",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Inference {
    L3,
    L4,
    #[serde(rename = "L3-L4")]
    L3L4,
}

impl Inference {
    pub const ALL: [Inference; 3] = [Inference::L3, Inference::L4, Inference::L3L4];
    pub fn name(self) -> &'static str {
        match self {
            Inference::L3 => "L3",
            Inference::L4 => "L4",
            Inference::L3L4 => "L3-L4",
        }
    }
}

/// Fixed parameters of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigConfig {
    pub width: usize,
    pub height: usize,
    /// L3 runs on every n-th frame (30 fps / 3 = 10 Hz).
    pub l3_every: u32,
    /// L4's capture is rendered at this multiple of the L3 resolution ("full resolution").
    pub l4_scale: usize,
    pub seed: u64,
    pub track: TrackConfig,
    /// Latencies accounted in simulated time (§4.4): local L3, and L4's round trip.
    pub l3_latency_s: f64,
    pub l4_latency_s: f64,
    /// With a network profile, L4's round trip is drawn per lap instead: the network's time for
    /// the full-resolution capture plus `l4_inference_s`; a lost or late answer is dropped and the
    /// lap falls back to L3.
    pub network: Option<ati_core::network::NetworkProfile>,
    pub l4_inference_s: f64,
    pub reward_alpha: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            l3_every: 3,
            l4_scale: 2,
            seed: 1,
            track: TrackConfig::default(),
            l3_latency_s: 0.032,
            l4_latency_s: 2.220,
            network: None,
            l4_inference_s: 0.220,
            reward_alpha: LapReward::PAPER_ALPHA,
        }
    }
}

/// What a run shares: the sensor model, the track, L1, and the hardware-only envelope the phone
/// baselines are held to.
pub struct Rig {
    pub cfg: RigConfig,
    pub model: SensorModel,
    pub track: Track,
    pub reflex: Reflex,
    pub hardware: Envelope,
    pub eis: Eis,
    /// Where escalated frames are classified instead of the in-process L4 (an L4 server over the
    /// network). Time is still accounted by the config (fixed round trip or network profile).
    pub remote: Option<std::sync::Arc<dyn RemoteL4>>,
}

/// An L4 outside this process. `Ok(None)`: it gave no answer (down, late, malformed).
pub trait RemoteL4: Send + Sync {
    fn classify(&self, frame: &Frame) -> Result<Option<Prediction>, ModelError>;
}

impl Rig {
    pub fn new(cfg: RigConfig, reflex: Reflex) -> Self {
        let model = SensorModel::PHONE;
        let track = Track::new(cfg.track, model, cfg.seed, cfg.width, cfg.height);
        let hardware = reflex.envelope().hardware_only();
        Self { cfg, model, track, reflex, hardware, eis: Eis::default(), remote: None }
    }
}

/// One frame of a lap, as recorded.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameRecord {
    pub index: u32,
    pub t_s: f64,
    pub lux_reading: f64,
    pub acc: f64,
    pub gyro: f64,
    pub exposure_s: f64,
    pub iso: f64,
    /// L1 moved the proposal (L1, L1/L2 only).
    pub clamped: bool,
    /// Fraction of the object in view.
    pub visible: f64,
    pub qv: Option<QualityVector>,
    pub l3: Option<(usize, f32)>,
}

/// L2's part of a lap.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct L2Record {
    pub context: u16,
    pub arm: u16,
    pub propensity: f64,
    pub from_table: bool,
    pub reward: Option<f64>,
    /// The arm L1 let through on most frames (`arm` unless the envelope clamped it into another).
    pub realised: u16,
}

/// One lap under one sensing strategy.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LapRecord {
    pub scene: usize,
    pub lap: u64,
    pub light: Light,
    pub sensing: Sensing,
    pub frames: Vec<FrameRecord>,
    /// The L3 frame with the highest confidence: (frame index, prediction, raw Laplacian var).
    pub best: Option<(u32, Prediction, f64)>,
    /// L4 on the best L3 frame (computed when the lap rule could escalate it).
    pub l4_best: Option<Prediction>,
    /// L3's probability, on its best frame, of the class L4 answered (when L4 ran on it).
    pub l3_prob_of_l4: Option<f32>,
    /// L4 on the sharpest L3-rate frame (the L4-only path, which has no L3 to pick a frame).
    pub l4_sharpest: Option<(u32, Prediction)>,
    pub l2: Option<L2Record>,
}

impl LapRecord {
    pub fn mean_setting(&self) -> (f64, f64) {
        let n = self.frames.len().max(1) as f64;
        (self.frames.iter().map(|f| f.exposure_s).sum::<f64>() / n, self.frames.iter().map(|f| f.iso).sum::<f64>() / n)
    }
}

/// How a lap ended for one inference path.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Outcome {
    pub prediction: Option<Prediction>,
    pub correct: bool,
    pub l4_called: bool,
    /// From the lap's start to the committed answer, simulated seconds.
    pub decision_s: f64,
    pub deadline_missed: bool,
    /// L4 was called but its answer was lost or arrived after the deadline.
    pub l4_dropped: bool,
}

/// Sensing state carried from lap to lap: AE keeps converging; ATI's loop keeps its last setting,
/// the previous lap's mean readings and what L2 learned.
pub struct SensingState {
    pub ae: AutoExposure,
    /// L1 and L1/L2: the runtime's episode loop.
    pub control: Option<EpisodeLoop>,
    /// `Sensing::Fixed`: the setting asked for on every frame.
    pub fixed: Option<Capture>,
}

/// The device file name L1/L2 errors are reported under.
pub const DEVICE_FILE: &str = "<embedded sim-camera.toml>";

impl SensingState {
    /// AE and EIS: the phone's auto-exposure. L1: ATI's loop with an empty table. L1/L2: ATI's loop
    /// learning under the default strategy and rule (use [`SensingState::with_loop`] for others).
    pub fn new(sensing: Sensing, rig: &Rig) -> Result<Self, SpecError> {
        let profile = if sensing == Sensing::Eis { AeProfile::EIS } else { AeProfile::PHONE };
        let mode = if sensing == Sensing::L1L2 { Mode::Learn } else { Mode::Infer };
        let control = match sensing {
            Sensing::Ae | Sensing::Eis | Sensing::Fixed => None,
            Sensing::L1 | Sensing::L1L2 => Some(rig.episode_loop(&LoopConfig {
                strategy: Strategy::default(),
                seed: rig.cfg.seed,
                mode,
                consolidation: Consolidation::default(),
            })?),
        };
        Ok(Self { ae: AutoExposure::new(profile), control, fixed: None })
    }

    /// ATI's loop as given (a trained L2, another strategy or rule).
    pub fn with_loop(control: EpisodeLoop) -> Self {
        Self { ae: AutoExposure::new(AeProfile::PHONE), control: Some(control), fixed: None }
    }

    /// `Sensing::Fixed` at `capture` (snapped to the hardware grid when applied).
    pub fn fixed(capture: Capture) -> Self {
        Self { ae: AutoExposure::new(AeProfile::PHONE), control: None, fixed: Some(capture) }
    }
}

/// Reusable buffers of one worker.
#[derive(Default)]
pub struct Scratch {
    batch: Vec<f32>,
    tta: Vec<f32>,
    gray: crate::quality::QvScratch,
}

/// Per-lap options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LapOptions {
    /// Run L4 on the best L3 frame when its confidence is at most this (the largest τ_conf the
    /// caller will evaluate) and it is sharp enough (τ_valid).
    pub l4_if_conf_at_most: f64,
    pub tau_valid: f64,
    /// Whether the L4-only path is evaluated (needs L4 on the sharpest frame).
    pub l4_only: bool,
    /// Run L3 (and L4) at all; a warm-up lap only drives the sensing loop.
    pub infer: bool,
}

fn readings_for(reflex: &Reflex, f: &FrameState) -> Option<ati_core::Readings> {
    reflex.envelope().readings_named(&[("lux", f.lux_reading), ("acc", f.acc), ("gyro", f.gyro)]).ok()
}

/// Where a frame's (lux, acc, gyro) go in the envelope's signal order.
fn signal_order(env: &Envelope) -> Option<[usize; 3]> {
    let at = |n: &str| env.signals().iter().position(|s| s.name == n);
    Some([at("lux")?, at("acc")?, at("gyro")?])
}

/// A 64-bit mix of the ids of a frame, so noise depends on (seed, scene, lap, frame) only.
pub fn frame_seed(seed: u64, scene: usize, lap: u64, frame: u32) -> u64 {
    let mut h = seed ^ 0x243f_6a88_85a3_08d3;
    for v in [scene as u64, lap, u64::from(frame)] {
        h = (h ^ v).wrapping_mul(0x1000_0000_01b3).rotate_left(29);
    }
    h
}

impl Rig {
    /// ATI's loop on this rig's L1.
    pub fn episode_loop(&self, cfg: &LoopConfig) -> Result<EpisodeLoop, SpecError> {
        EpisodeLoop::new(DEVICE_FILE.into(), self.reflex.clone(), cfg)
    }

    /// The lap seed of `scene` (each scene gets its own sequence of laps).
    pub fn lap_of(&self, scene: usize, light: Light, lap: u64) -> Lap {
        let mut l = self.track.lap(light, lap.wrapping_add((scene as u64) << 32));
        l.lap = lap;
        l
    }

    /// The scene layers of frame `f` at `w`×`h` under `sensing`, the object's visible fraction,
    /// and the crop factor. EIS crops (a narrower field, so each output pixel averages fewer
    /// binned pixels) and leaves the blur of the exposure as it is: it warps finished frames, so
    /// its layers move exactly `zoom` times as many output pixels per second — the same angle.
    #[allow(clippy::too_many_arguments)]
    pub fn layers(
        &self,
        lap: &Lap,
        f: &FrameState,
        scene: &Scene,
        sensing: Sensing,
        w: usize,
        h: usize,
    ) -> (Vec<crate::sensor::Layer>, f64, f64) {
        let zoom = if sensing == Sensing::Eis { self.eis.zoom } else { 1.0 };
        let (layers, visible) = self.track.layers(lap, f, &scene.photo, w, h, zoom);
        (layers, visible, zoom)
    }

    /// Renders frame `f` of `lap` at `scale` × the rig's resolution; returns the frame and the
    /// object's visible fraction.
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &self,
        lap: &Lap,
        f: &FrameState,
        scene: &Scene,
        sensing: Sensing,
        capture: Capture,
        scale: usize,
        seed: u64,
    ) -> (Frame, f64) {
        let (w, h) = (self.cfg.width * scale, self.cfg.height * scale);
        let (layers, visible, crop) = self.layers(lap, f, scene, sensing, w, h);
        (self.model.render(layers, f.lux, capture, crop, seed), visible)
    }

    /// Mean linear luma of the noiseless frame `f` taken with `capture`, on a 40×30 thumbnail
    /// (what AE meters).
    pub fn meter(&self, lap: &Lap, f: &FrameState, scene: &Scene, sensing: Sensing, capture: Capture) -> f64 {
        let (layers, _, _) = self.layers(lap, f, scene, sensing, 40, 30);
        let mut rho = layers[0].image.data.clone();
        if let (Some(obj), Some(a)) = (layers.get(1), layers.get(1).and_then(|l| l.alpha.as_ref())) {
            for ((r, o), al) in rho.chunks_exact_mut(3).zip(obj.image.data.chunks_exact(3)).zip(a) {
                for k in 0..3 {
                    r[k] = r[k] * (1.0 - al) + o[k] * al;
                }
            }
        }
        let n = (rho.len() / 3).max(1) as f64;
        rho.chunks_exact(3)
            .map(|p| {
                let y = 0.2126 * f64::from(p[0]) + 0.7152 * f64::from(p[1]) + 0.0722 * f64::from(p[2]);
                self.model.expected_output(y, f.lux, capture.exposure_s, capture.iso)
            })
            .sum::<f64>()
            / n
    }

    /// Renders frame `frame` of a lap as L3 would see it (for inspection and tests).
    #[allow(clippy::too_many_arguments)]
    pub fn render_frame(
        &self,
        scenes: &[Scene],
        scene_idx: usize,
        lap_no: u64,
        light: Light,
        frame: u32,
        sensing: Sensing,
        capture: Capture,
        scale: usize,
    ) -> Frame {
        let lap = self.lap_of(scene_idx, light, lap_no);
        let f = &lap.frames[(frame as usize).min(lap.frames.len() - 1)];
        self.render(
            &lap,
            f,
            &scenes[scene_idx],
            sensing,
            capture,
            scale,
            frame_seed(self.cfg.seed, scene_idx, lap_no, f.index),
        )
        .0
    }

    /// Simulates one lap of `scene` under `sensing` (one episode of ATI's loop for L1 and L1/L2).
    #[allow(clippy::too_many_arguments)]
    pub fn run_lap(
        &self,
        scenes: &[Scene],
        scene_idx: usize,
        lap_no: u64,
        light: Light,
        sensing: Sensing,
        state: &mut SensingState,
        clf: &mut Classifier,
        scratch: &mut Scratch,
        opts: LapOptions,
    ) -> Result<LapRecord, ModelError> {
        let scene = &scenes[scene_idx];
        let lap = self.lap_of(scene_idx, light, lap_no);
        let env = self.reflex.envelope();
        let bad = |what: String| ModelError::Inference(what);
        let mut camera = SimCamera::new(&[env, &self.hardware]).map_err(|e| bad(e.to_string()))?;
        let order = signal_order(env).ok_or_else(|| bad("the camera's envelope lacks lux, acc or gyro".into()))?;
        let lap_s = self.cfg.track.lap_s;
        let at = |t_s: f64| Timestamp::from_secs_f64(lap_no as f64 * lap_s + t_s);
        let ati = matches!(sensing, Sensing::L1 | Sensing::L1L2);
        if ati && state.control.is_none() {
            return Err(bad(format!("{} needs ATI's loop in its sensing state", sensing.name())));
        }
        let one = 3 * INPUT * INPUT;
        let l3_frames: Vec<usize> = if opts.infer {
            (0..lap.frames.len()).filter(|i| (*i as u32).is_multiple_of(self.cfg.l3_every.max(1))).collect()
        } else {
            Vec::new()
        };
        scratch.batch.resize(l3_frames.len() * one, 0.0);
        let mut records = Vec::with_capacity(lap.frames.len());
        let mut l2rec = None;
        let mut slot = 0;
        for (i, f) in lap.frames.iter().enumerate() {
            let (enforced, clamped) = match (&mut state.control, ati) {
                (Some(control), true) => {
                    let mut values = [0.0; 3];
                    for (k, v) in order.iter().zip([f.lux_reading, f.acc, f.gyro]) {
                        values[*k] = v;
                    }
                    let step = control
                        .tick(at(f.t_s), &values)
                        .filter(|s| s.fault.is_none())
                        .ok_or_else(|| bad("track produced an invalid reading".into()))?;
                    if sensing == Sensing::L1L2 && l2rec.is_none() {
                        let ch = step.choice;
                        l2rec = Some(L2Record {
                            context: ch.context,
                            arm: ch.arm,
                            propensity: ch.propensity,
                            from_table: ch.from_table,
                            reward: None,
                            realised: ch.arm,
                        });
                    }
                    let c = step.enforcement.was_clamped();
                    (step.enforcement.enforced, c)
                }
                _ => {
                    // The hardware-only envelope declares the same signals as L1's.
                    let r =
                        readings_for(&self.reflex, f).ok_or_else(|| bad("track produced an invalid reading".into()))?;
                    let (t, iso) = match state.fixed {
                        Some(c) if sensing == Sensing::Fixed => (c.exposure_s, c.iso),
                        _ => state.ae.current(),
                    };
                    (self.hardware.enforce(&self.hardware.nearest(&[t, iso]), &r, None).enforced, false)
                }
            };
            camera.apply(enforced).map_err(|e| bad(e.to_string()))?;
            let capture = camera.capture();
            let mut rec = FrameRecord {
                index: f.index,
                t_s: f.t_s,
                lux_reading: f.lux_reading,
                acc: f.acc,
                gyro: f.gyro,
                exposure_s: capture.exposure_s,
                iso: capture.iso,
                clamped,
                visible: 0.0,
                qv: None,
                l3: None,
            };
            if l3_frames.get(slot) == Some(&i) {
                let (frame, visible) = self.render(
                    &lap,
                    f,
                    scene,
                    sensing,
                    capture,
                    1,
                    frame_seed(self.cfg.seed, scene_idx, lap_no, f.index),
                );
                rec.visible = visible;
                rec.qv = Some(quality(&frame, capture, &self.model, &mut scratch.gray));
                classifier::preprocess(
                    &frame,
                    View::centre(frame.width, frame.height),
                    &mut scratch.batch[slot * one..(slot + 1) * one],
                );
                slot += 1;
            }
            if matches!(sensing, Sensing::Ae | Sensing::Eis) {
                let luma = self.meter(&lap, f, scene, sensing, capture);
                state.ae.update(luma);
            }
            records.push(rec);
        }
        let classes = clf.classes();
        let probs = clf.probabilities(&scratch.batch[..l3_frames.len() * one], l3_frames.len())?;
        let preds: Vec<Prediction> = probs.chunks_exact(classes).map(classifier::top1).collect();
        for (p, &i) in preds.iter().zip(&l3_frames) {
            records[i].l3 = Some((p.class, p.confidence));
        }
        let lapvar = |i: usize| records[i].qv.and_then(|q| q.get(Metric::LaplacianVar)).unwrap_or(0.0);
        let best = l3_frames
            .iter()
            .zip(&preds)
            .fold(None::<(usize, Prediction)>, |b, (&i, p)| match b {
                Some((_, bp)) if bp.confidence >= p.confidence => b,
                _ => Some((i, *p)),
            })
            .map(|(i, p)| (i as u32, p, lapvar(i)));
        // L2's reward: α·max conf + (1−α)·sharpness of the L3 frames; the episode ends with it
        // (credited to the arm L1 let through most often, learned in learn mode).
        if let Some(control) = state.control.as_mut().filter(|_| ati) {
            let reward = l2rec.as_ref().and_then(|_| {
                let mut r = LapReward::new(self.cfg.reward_alpha);
                for &i in &l3_frames {
                    if let (Some((_, c)), Some(q)) = (records[i].l3, records[i].qv) {
                        r.observe(f64::from(c), q.get(Metric::Sharpness).unwrap_or(0.0));
                    }
                }
                r.finish()
            });
            control.end_episode(at(lap_s), reward);
            if let Some(rec) = l2rec.as_mut() {
                rec.reward = reward;
                rec.realised = control.last_realised().unwrap_or(rec.arm);
            }
        }
        // L4: on the best frame if the lap rule could escalate it; on the sharpest for L4-only.
        let mut l4_best = None;
        let mut l4_sharpest = None;
        let l4_on = |i: usize, scratch: &mut Scratch, clf: &mut Classifier| -> Result<Option<Prediction>, ModelError> {
            let f = &lap.frames[i];
            let capture = Capture { exposure_s: records[i].exposure_s, iso: records[i].iso };
            let seed = frame_seed(self.cfg.seed, scene_idx, lap_no, f.index) ^ 0x4c34;
            let (frame, _) = self.render(&lap, f, scene, sensing, capture, self.cfg.l4_scale, seed);
            match &self.remote {
                Some(r) => r.classify(&frame),
                None => classifier::classify_tta(clf, &frame, &mut scratch.tta).map(Some),
            }
        };
        if let Some((bi, bp, var)) = best
            && f64::from(bp.confidence) <= opts.l4_if_conf_at_most
            && var >= opts.tau_valid
        {
            l4_best = l4_on(bi as usize, scratch, clf)?;
        }
        let l3_prob_of_l4 = best.zip(l4_best).and_then(|((bi, _, _), q)| {
            let slot = l3_frames.iter().position(|&i| i == bi as usize)?;
            probs.get(slot * classes + q.class).copied()
        });
        if opts.l4_only && opts.infer {
            let sharpest = l3_frames.iter().copied().fold(None::<usize>, |b, i| match b {
                Some(j) if lapvar(j) >= lapvar(i) => Some(j),
                _ => Some(i),
            });
            if let Some(i) = sharpest {
                let p = match (best, l4_best) {
                    (Some((bi, _, _)), Some(p)) if bi as usize == i => Some(p),
                    _ => l4_on(i, scratch, clf)?,
                };
                l4_sharpest = p.map(|p| (i as u32, p));
            }
        }
        Ok(LapRecord {
            scene: scene_idx,
            lap: lap_no,
            light: lap_light(&self.track, light, lap_no),
            sensing,
            frames: records,
            best,
            l4_best,
            l3_prob_of_l4,
            l4_sharpest,
            l2: l2rec,
        })
    }

    /// L4's round trip for `lap`: the fixed one, or one drawn from the network profile
    /// (`None`: lost). Deterministic per lap, and the same for every inference path of the lap.
    pub fn l4_round_trip_s(&self, lap: &LapRecord) -> Option<f64> {
        let Some(net) = &self.cfg.network else { return Some(self.cfg.l4_latency_s) };
        let key = self.cfg.seed
            ^ (lap.scene as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ lap.lap.wrapping_mul(0xBF58_476D_1CE4_E5B9)
            ^ (lap.sensing as u64) << 56;
        let mut rng = Rng::seed(key);
        let bytes = self.cfg.width * self.cfg.l4_scale * self.cfg.height * self.cfg.l4_scale * 3;
        net.sample(bytes, &mut rng).map(|d| d.as_secs_f64() + self.cfg.l4_inference_s)
    }

    /// The outcome of `lap` for `inference` under `rule`.
    pub fn outcome(&self, scene: &Scene, lap: &LapRecord, inference: Inference, rule: &LapRule) -> Outcome {
        let lap_s = self.cfg.track.lap_s;
        let deadline = 2.0 * lap_s;
        // L3 commits at its first frame confident enough, else at the lap's end.
        let l3_time = lap
            .frames
            .iter()
            .find(|f| f.l3.is_some_and(|(_, c)| f64::from(c) > rule.tau_conf))
            .map_or(lap_s, |f| f64::from(f.index) / self.cfg.track.fps)
            .min(lap_s)
            + self.cfg.l3_latency_s;
        // With a network profile an answer that is lost, or would come after the deadline, is
        // dropped: the lap is decided at the deadline without it.
        let rtt = self.l4_round_trip_s(lap);
        let l4_arrival = rtt.map(|r| lap_s + r).filter(|t| self.cfg.network.is_none() || *t <= deadline);
        let dropped = l4_arrival.is_none();
        let (prediction, l4_called, decision_s) = match inference {
            Inference::L3 => match lap.best {
                Some((_, p, _)) => (Some(p), false, l3_time),
                None => (None, false, lap_s),
            },
            Inference::L4 => match l4_arrival {
                Some(t) => (lap.l4_sharpest.map(|(_, p)| p), true, t),
                None => (None, true, deadline),
            },
            Inference::L3L4 => match lap.best {
                None => (None, false, lap_s),
                Some((_, p, var)) => match rule.route(f64::from(p.confidence), var) {
                    LapRoute::AcceptConfident | LapRoute::AcceptDegraded => (Some(p), false, l3_time),
                    LapRoute::Escalate => match l4_arrival {
                        Some(t) => {
                            let merged = match lap.l4_best {
                                Some(q) if q.confidence > p.confidence => q,
                                _ => p,
                            };
                            (Some(merged), true, t)
                        }
                        None => (Some(p), true, deadline),
                    },
                },
            },
        };
        Outcome {
            prediction,
            correct: prediction.is_some_and(|p| scene.accepts(p.class)),
            l4_called,
            decision_s,
            deadline_missed: decision_s > deadline,
            l4_dropped: l4_called && dropped,
        }
    }
}

fn lap_light(track: &Track, light: Light, lap: u64) -> Light {
    if track.lap_lux(light, lap) >= track.cfg.bright_lux { Light::Bright } else { Light::Dark }
}
