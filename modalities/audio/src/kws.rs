//! L3 for audio: keyword spotting. A model (ONNX, through `ort`) reads the int8 features of the
//! TFLM front end configured from the model's summary file; [`Spotter`] streams audio through
//! both and [`Detector`] turns the per-window scores into keyword events like micro_speech's
//! `RecognizeCommands`: scores averaged over `average_window_duration_ms`, at least
//! `minimum_count` results, a `detection_threshold` (0–255) and `suppression_ms` between events.

use std::collections::VecDeque;
use std::path::Path;

use ort::session::Session;
use ort::value::TensorRef;

use crate::frontend::{Frontend, FrontendConfig, to_int8};

pub use ati_onnx::ModelError;

/// What the spotter's errors call its model and its summary.
const MODEL: &str = "keyword model";
const SUMMARY: &str = "model summary";

/// What a model's `*.summary.txt` says about how to run it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSummary {
    pub name: String,
    pub classes: Vec<String>,
    pub frontend: FrontendConfig,
    pub average_window_ms: u32,
    /// On the 0–255 scale of a uint8 softmax.
    pub detection_threshold: u8,
    pub suppression_ms: u32,
    pub minimum_count: u32,
}

impl ModelSummary {
    pub fn parse(path: &str, text: &str) -> Result<Self, ModelError> {
        let field = |k: &str| {
            text.lines().find_map(|l| l.strip_prefix(k)?.strip_prefix(':').map(str::trim)).ok_or_else(|| {
                ModelError::Companion { what: SUMMARY, path: path.into(), reason: format!("no `{k}:` line") }
            })
        };
        let num = |k: &str| -> Result<u32, ModelError> {
            let v = field(k)?;
            v.parse().map_err(|_| ModelError::Companion {
                what: SUMMARY,
                path: path.into(),
                reason: format!("`{k}: {v}` is not a non-negative integer"),
            })
        };
        let classes: Vec<String> =
            field("Classes")?.split(',').map(|c| c.trim().to_string()).filter(|c| !c.is_empty()).collect();
        if classes.len() < 2 {
            return Err(ModelError::Companion {
                what: SUMMARY,
                path: path.into(),
                reason: "`Classes:` lists fewer than two classes".into(),
            });
        }
        let threshold = num("detection_threshold")?;
        let detection_threshold = u8::try_from(threshold).map_err(|_| ModelError::Companion {
            what: SUMMARY,
            path: path.into(),
            reason: format!("detection_threshold {threshold} is over 255"),
        })?;
        Ok(Self {
            name: field("Name").unwrap_or("keyword model").to_string(),
            classes,
            frontend: FrontendConfig::from_summary(text).map_err(|source| ModelError::Companion {
                what: SUMMARY,
                path: path.into(),
                reason: source.to_string(),
            })?,
            average_window_ms: num("average_window_duration_ms")?,
            detection_threshold,
            suppression_ms: num("suppression_ms")?,
            minimum_count: num("minimum_count")?,
        })
    }

    /// Indices of the real keywords (not `_unknown_` or `_silence_`).
    pub fn keywords(&self) -> impl Iterator<Item = usize> + '_ {
        self.classes.iter().enumerate().filter(|(_, c)| !c.starts_with('_')).map(|(i, _)| i)
    }

    pub fn class_index(&self, name: &str) -> Option<usize> {
        self.classes.iter().position(|c| c == name)
    }
}

/// A keyword model session.
pub struct Recogniser {
    session: Session,
    pub summary: ModelSummary,
    input: String,
    output: String,
    frames: usize,
    buf: Vec<f32>,
}

impl Recogniser {
    /// Loads `<dir>/<stem>.onnx` with `<dir>/<stem>.tflite.summary.txt`.
    pub fn load_named(dir: &Path, stem: &str) -> Result<Self, ModelError> {
        Self::load(&dir.join(format!("{stem}.onnx")), &dir.join(format!("{stem}.tflite.summary.txt")))
    }

    pub fn load(model: &Path, summary: &Path) -> Result<Self, ModelError> {
        let mp = model.display().to_string();
        if !model.exists() {
            return Err(ModelError::ModelMissing { what: MODEL, path: mp });
        }
        let sp = summary.display().to_string();
        let text = std::fs::read_to_string(summary).map_err(|e| ModelError::Companion {
            what: SUMMARY,
            path: sp.clone(),
            reason: format!("cannot read: {e}"),
        })?;
        let summary = ModelSummary::parse(&sp, &text)?;
        let env = ati_onnx::environment()?;
        let err = |e: String| ModelError::Model { what: MODEL, path: mp.clone(), reason: e };
        let session = Session::builder(env)
            .map_err(|e| err(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| err(e.to_string()))?
            .commit_from_file(model)
            .map_err(|e| err(e.to_string()))?;
        let wrong = |reason: String| ModelError::WrongModel {
            what: MODEL,
            path: mp.clone(),
            expected: "the model its summary describes",
            reason,
        };
        let (Some(inp), Some(out)) = (session.inputs().first(), session.outputs().first()) else {
            return Err(wrong("no inputs or outputs".into()));
        };
        let frames = summary.frontend.frames();
        let channels = summary.frontend.filterbank_n_channels;
        let shape = inp.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        if shape.len() != 4 || shape[1] != frames as i64 || shape[2] != channels as i64 {
            return Err(wrong(format!(
                "input `{}` has shape {shape:?}, the summary's front end gives [1, {frames}, {channels}, 1]",
                inp.name()
            )));
        }
        let out_shape = out.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        if out_shape.last().copied() != Some(summary.classes.len() as i64) {
            return Err(wrong(format!("output has shape {out_shape:?} for {} classes", summary.classes.len())));
        }
        let (input, output) = (inp.name().to_string(), out.name().to_string());
        Ok(Self { session, summary, input, output, frames, buf: Vec::with_capacity(frames * channels) })
    }

    /// Feature frames per inference.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Class probabilities for one window of int8 features (`frames × channels`, oldest first).
    pub fn classify(&mut self, features: &[i8]) -> Result<Vec<f32>, ModelError> {
        let channels = self.summary.frontend.filterbank_n_channels;
        if features.len() != self.frames * channels {
            return Err(ModelError::Inference(format!(
                "{} features for a {}×{channels} window",
                features.len(),
                self.frames
            )));
        }
        self.buf.clear();
        self.buf.extend(features.iter().map(|&v| f32::from(v)));
        let t = TensorRef::from_array_view(([1usize, self.frames, channels, 1], self.buf.as_slice()))
            .map_err(|e| ModelError::Inference(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input.as_str() => t])
            .map_err(|e| ModelError::Inference(e.to_string()))?;
        let (_, probs) = outputs[self.output.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(|e| ModelError::Inference(e.to_string()))?;
        Ok(probs.to_vec())
    }

    /// Probabilities for the last window of a whole clip, run through a fresh front end (a clip
    /// shorter than a window is padded with leading silence).
    pub fn classify_clip(&mut self, pcm: &[i16]) -> Result<Vec<f32>, ModelError> {
        let mut fe = Frontend::new(&self.summary.frontend).map_err(|source| ModelError::Companion {
            what: SUMMARY,
            path: self.summary.name.clone(),
            reason: source.to_string(),
        })?;
        let need = (self.summary.frontend.sample_length_ms * self.summary.frontend.sample_rate_hz / 1000) as usize;
        let mut padded = vec![0i16; need.saturating_sub(pcm.len())];
        padded.extend_from_slice(pcm);
        let mut raw = Vec::new();
        fe.features(&padded, &mut raw);
        let channels = fe.channels();
        let tail = &raw[raw.len() - self.frames * channels..];
        let feats: Vec<i8> = tail.iter().map(|&v| to_int8(v)).collect();
        self.classify(&feats)
    }
}

/// A keyword event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub class: usize,
    /// Averaged score, 0–255.
    pub score: u8,
    pub t_ms: u64,
}

/// micro_speech's `RecognizeCommands`: average recent results, detect a new keyword above the
/// threshold, suppress repeats.
#[derive(Debug, Clone)]
pub struct Detector {
    window_ms: u64,
    threshold: u8,
    suppression_ms: u64,
    minimum_count: usize,
    results: VecDeque<(u64, Vec<f32>)>,
    previous_t: Option<u64>,
}

impl Detector {
    pub fn new(s: &ModelSummary) -> Self {
        Self {
            window_ms: u64::from(s.average_window_ms),
            threshold: s.detection_threshold,
            suppression_ms: u64::from(s.suppression_ms),
            minimum_count: s.minimum_count as usize,
            results: VecDeque::new(),
            previous_t: None,
        }
    }

    /// Averaged probabilities over the window (empty before the first result).
    pub fn average(&self) -> Vec<f32> {
        let n = self.results.len().max(1) as f32;
        let k = self.results.front().map_or(0, |(_, p)| p.len());
        (0..k).map(|c| self.results.iter().map(|(_, p)| p[c]).sum::<f32>() / n).collect()
    }

    /// One result at `t_ms`; a detection when a keyword newly wins.
    pub fn push(&mut self, t_ms: u64, probs: &[f32], keywords: &[usize]) -> Option<Detection> {
        self.results.push_back((t_ms, probs.to_vec()));
        while self.results.front().is_some_and(|(t, _)| t_ms - t > self.window_ms) {
            self.results.pop_front();
        }
        if self.results.len() < self.minimum_count {
            return None;
        }
        let avg = self.average();
        let (best, p) =
            avg.iter().copied().enumerate().fold((0, f32::MIN), |b, (i, p)| if p > b.1 { (i, p) } else { b });
        let score = (p * 255.0).round().clamp(0.0, 255.0) as u8;
        let quiet = self.previous_t.is_none_or(|t| t_ms - t >= self.suppression_ms);
        if score >= self.threshold && keywords.contains(&best) && quiet {
            self.previous_t = Some(t_ms);
            return Some(Detection { class: best, score, t_ms });
        }
        None
    }
}

/// Streaming keyword spotting: audio in, int8 feature frames into a ring, an inference every
/// `stride` frames, results into a [`Detector`].
pub struct Spotter {
    pub recogniser: Recogniser,
    pub detector: Detector,
    frontend: Frontend,
    ring: VecDeque<i8>,
    keywords: Vec<usize>,
    stride: usize,
    since: usize,
    frames_seen: u64,
    /// The last inference's probabilities.
    pub last: Vec<f32>,
    /// Inferences run since the spotter was made.
    pub inferences: u64,
}

impl Spotter {
    /// `stride`: frames between inferences (micro_speech runs one per new frame; 1–5 is usual).
    pub fn new(recogniser: Recogniser, stride: usize) -> Result<Self, ModelError> {
        let frontend = Frontend::new(&recogniser.summary.frontend).map_err(|source| ModelError::Companion {
            what: SUMMARY,
            path: recogniser.summary.name.clone(),
            reason: source.to_string(),
        })?;
        let detector = Detector::new(&recogniser.summary);
        let keywords = recogniser.summary.keywords().collect();
        let n = recogniser.frames() * frontend.channels();
        Ok(Self {
            recogniser,
            detector,
            frontend,
            ring: VecDeque::from(vec![-128i8; n]),
            keywords,
            stride: stride.max(1),
            since: 0,
            frames_seen: 0,
            last: Vec::new(),
            inferences: 0,
        })
    }

    /// Back to silence: the front end's noise estimate, the feature ring and the detector.
    pub fn reset(&mut self) {
        self.frontend.reset();
        self.ring.iter_mut().for_each(|v| *v = -128);
        self.detector = Detector::new(&self.recogniser.summary);
        self.since = 0;
        self.frames_seen = 0;
        self.last.clear();
    }

    /// The features the last inference read (`frames × channels`, oldest frame first), shifted
    /// from int8 to 0..=255 so that 0 is the front end's floor: the spectrogram L3 sees.
    pub fn spectrogram(&mut self) -> (usize, usize, Vec<u8>) {
        let data = self.ring.make_contiguous().iter().map(|&v| (i16::from(v) + 128) as u8).collect();
        (self.recogniser.frames(), self.frontend.channels(), data)
    }

    pub fn step_ms(&self) -> u64 {
        u64::from(self.recogniser.summary.frontend.window_step_ms)
    }

    /// Feeds samples; returns the detections they caused.
    pub fn push(&mut self, mut pcm: &[i16]) -> Result<Vec<Detection>, ModelError> {
        let mut out = Vec::new();
        while !pcm.is_empty() {
            let (n, f) = self.frontend.process(pcm);
            pcm = &pcm[n..];
            let Some(f) = f else { continue };
            for &v in f {
                self.ring.pop_front();
                self.ring.push_back(to_int8(v));
            }
            self.frames_seen += 1;
            self.since += 1;
            if self.since >= self.stride && self.frames_seen >= self.recogniser.frames() as u64 / 2 {
                self.since = 0;
                // Rotates the ring in place (a few kB) rather than allocating a copy per inference.
                self.last = self.recogniser.classify(self.ring.make_contiguous())?;
                self.inferences += 1;
                let t = self.frames_seen * self.step_ms();
                if let Some(d) = self.detector.push(t, &self.last, &self.keywords) {
                    out.push(d);
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> ModelSummary {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../models/kws/tflite_micro_speech.tflite.summary.txt"
        ))
        .expect("summary");
        ModelSummary::parse("micro_speech", &text).expect("parses")
    }

    #[test]
    fn the_shipped_summary_parses() {
        let s = summary();
        assert_eq!(s.classes, ["yes", "no", "_unknown_", "_silence_"]);
        assert_eq!(s.frontend, FrontendConfig::micro_speech());
        assert_eq!(
            (s.detection_threshold, s.suppression_ms, s.minimum_count, s.average_window_ms),
            (185, 1500, 3, 1000)
        );
        assert_eq!(s.keywords().collect::<Vec<_>>(), [0, 1]);
    }

    #[test]
    fn a_summary_without_classes_is_refused_with_the_line_named() {
        let e = ModelSummary::parse("m.txt", "Name: x\n").unwrap_err().to_string();
        assert_eq!(e, "model summary m.txt: no `Classes:` line");
    }

    #[test]
    fn detector_needs_a_sustained_score_and_suppresses_repeats() {
        let s = summary();
        let mut d = Detector::new(&s);
        let yes = [0.9, 0.05, 0.03, 0.02];
        assert_eq!(d.push(0, &yes, &[0, 1]), None);
        assert_eq!(d.push(100, &yes, &[0, 1]), None, "fewer than minimum_count results");
        let hit = d.push(200, &yes, &[0, 1]).expect("detected");
        assert_eq!(hit.class, 0);
        assert_eq!(d.push(300, &yes, &[0, 1]), None, "suppressed");
        let weak = [0.5, 0.3, 0.1, 0.1];
        let mut d = Detector::new(&s);
        for t in 0..10 {
            assert_eq!(d.push(t * 100, &weak, &[0, 1]), None, "below the threshold");
        }
    }
}
