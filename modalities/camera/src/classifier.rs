//! L3 (and the in-process L4): ImageNet classification with EfficientNet-Lite0 through ONNX Runtime
//! (`ort`, load-dynamic). Preprocessing as the model was trained: resize the short side to 256,
//! centre-crop 224, value = (pixel − 127) / 128, NCHW RGB.

use std::path::Path;

use ort::session::Session;
use ort::value::TensorRef;

use crate::photo::Frame;
use crate::resample::Plan;
pub use crate::resample::{INPUT, View};

pub use ati_onnx::ModelError;

/// What the classifier's errors call its model file.
const MODEL: &str = "model file";

/// The process-wide ONNX Runtime environment (see [`ati_onnx::environment`]).
pub fn environment() -> Result<&'static ort::environment::Environment, ModelError> {
    Ok(ati_onnx::environment()?)
}

/// One prediction: the top class and its softmax probability.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Prediction {
    pub class: usize,
    pub confidence: f32,
    /// The top probability minus the runner-up's; `None` when the source gave only its answer
    /// (a remote L4).
    #[serde(default)]
    pub margin: Option<f32>,
}

/// An ImageNet classifier session.
pub struct Classifier {
    session: Session,
    labels: Vec<String>,
    input: String,
    output: String,
    /// Images per session run at most (1 for [`Memory::Lean`]): a larger batch is split into runs.
    max_batch: usize,
}

impl Classifier {
    /// Loads `model` (ONNX, input [N,3,224,224], output [N,C]) and `labels` (C lines).
    pub fn load(model: &Path, labels: &Path, threads: usize) -> Result<Self, ModelError> {
        Self::load_with(model, labels, threads, Memory::Arena)
    }

    /// [`Classifier::load`] with a choice of how ONNX Runtime keeps its working memory.
    pub fn load_with(model: &Path, labels: &Path, threads: usize, memory: Memory) -> Result<Self, ModelError> {
        let mp = model.display().to_string();
        if !model.exists() {
            return Err(ModelError::ModelMissing { what: MODEL, path: mp });
        }
        let labels_text = std::fs::read_to_string(labels).map_err(|e| ModelError::Companion {
            what: "label file",
            path: labels.display().to_string(),
            reason: e.to_string(),
        })?;
        let labels: Vec<String> = labels_text.lines().map(str::to_string).filter(|l| !l.is_empty()).collect();
        let env = environment()?;
        let err = |e: String| ModelError::Model { what: MODEL, path: mp.clone(), reason: e };
        let session = Session::builder(env)
            .map_err(|e| err(e.to_string()))?
            .with_intra_threads(threads.max(1))
            .map_err(|e| err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| err(e.to_string()))?
            .with_execution_providers([ort::ep::CPU::default().with_arena_allocator(memory == Memory::Arena).build()])
            .map_err(|e| err(e.to_string()))?
            .with_memory_pattern(memory == Memory::Arena)
            .map_err(|e| err(e.to_string()))?
            .commit_from_file(model)
            .map_err(|e| err(e.to_string()))?;
        let wrong = |reason: String| ModelError::WrongModel {
            what: MODEL,
            path: mp.clone(),
            expected: "an ImageNet classifier of the expected shape",
            reason,
        };
        let (Some(inp), Some(out)) = (session.inputs().first(), session.outputs().first()) else {
            return Err(wrong("no inputs or outputs".into()));
        };
        let in_shape = inp.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        if in_shape.len() != 4 || in_shape[1..] != [3, INPUT as i64, INPUT as i64] {
            return Err(wrong(format!("input `{}` has shape {in_shape:?}, expected [N, 3, 224, 224]", inp.name())));
        }
        let out_shape = out.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default();
        if out_shape.len() != 2 || out_shape[1] != labels.len() as i64 {
            return Err(wrong(format!(
                "output `{}` has shape {out_shape:?}, expected [N, {}] (one per label)",
                out.name(),
                labels.len()
            )));
        }
        let (input, output) = (inp.name().to_string(), out.name().to_string());
        let max_batch = if memory == Memory::Lean { 1 } else { usize::MAX };
        Ok(Self { session, labels, input, output, max_batch })
    }

    pub fn labels(&self) -> &[String] {
        &self.labels
    }
    pub fn classes(&self) -> usize {
        self.labels.len()
    }

    /// Softmax probabilities for `n` preprocessed images in `batch` (n × 3 × 224 × 224).
    pub fn probabilities(&mut self, batch: &[f32], n: usize) -> Result<Vec<f32>, ModelError> {
        if n == 0 {
            return Ok(Vec::new());
        }
        if batch.len() != n * 3 * INPUT * INPUT {
            return Err(ModelError::Inference(format!("batch of {} values is not {n} images", batch.len())));
        }
        let c = self.labels.len();
        let one = 3 * INPUT * INPUT;
        let mut probs = Vec::with_capacity(n * c);
        for chunk in batch.chunks(self.max_batch.saturating_mul(one).max(one)) {
            let m = chunk.len() / one;
            let t = TensorRef::from_array_view(([m, 3, INPUT, INPUT], chunk))
                .map_err(|e| ModelError::Inference(e.to_string()))?;
            let outputs = self
                .session
                .run(ort::inputs![self.input.as_str() => t])
                .map_err(|e| ModelError::Inference(e.to_string()))?;
            let (_, logits) = outputs[self.output.as_str()]
                .try_extract_tensor::<f32>()
                .map_err(|e| ModelError::Inference(e.to_string()))?;
            if logits.len() != m * c {
                return Err(ModelError::Inference(format!(
                    "got {} logits for {m} images of {c} classes",
                    logits.len()
                )));
            }
            probs.extend_from_slice(logits);
        }
        for row in probs.chunks_exact_mut(c) {
            softmax(row);
        }
        Ok(probs)
    }

    /// Top-1 of each of `n` images.
    pub fn classify(&mut self, batch: &[f32], n: usize) -> Result<Vec<Prediction>, ModelError> {
        let c = self.labels.len();
        Ok(self.probabilities(batch, n)?.chunks_exact(c).map(top1).collect())
    }
}

pub fn softmax(row: &mut [f32]) {
    let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut s = 0.0;
    for v in row.iter_mut() {
        *v = (*v - m).exp();
        s += *v;
    }
    row.iter_mut().for_each(|v| *v /= s);
}

/// The top class of a probability row, with its margin over the runner-up.
pub fn top1(p: &[f32]) -> Prediction {
    let (class, confidence) =
        p.iter().copied().enumerate().fold((0, f32::NEG_INFINITY), |b, (i, v)| if v > b.1 { (i, v) } else { b });
    let second = p.iter().enumerate().filter(|(i, _)| *i != class).map(|(_, v)| *v).fold(f32::NEG_INFINITY, f32::max);
    Prediction { class, confidence, margin: second.is_finite().then_some(confidence - second) }
}

/// How a session keeps the memory its activations need between runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Memory {
    /// ONNX Runtime's CPU arena and memory pattern: the buffers of the largest run so far are kept
    /// and reused (no allocation per run). For the loop's L3.
    Arena,
    /// No arena, no memory pattern, one image per run: each run allocates the activations of one
    /// image and frees them after, so an occasional large batch (L4's test-time augmentation) does
    /// not stay resident.
    Lean,
}

/// Writes view `v` of `frame` as one CHW input (3 × 224 × 224) into `out`, resampled with a
/// triangle filter (antialiased when downscaling, like PIL's bilinear resize; see [`crate::resample`]).
pub fn preprocess(frame: &Frame, v: View, out: &mut [f32]) {
    /// Plans for the last few geometries (the loop's one view, or the six TTA views of a size), and
    /// the row scratch, per thread: a plan takes ~190 k instructions to build (callgrind).
    struct Cache {
        plans: Vec<Plan>,
        row: Vec<f32>,
    }
    const PLANS: usize = 8;
    thread_local! {
        static CACHE: std::cell::RefCell<Cache> =
            const { std::cell::RefCell::new(Cache { plans: Vec::new(), row: Vec::new() }) };
    }
    CACHE.with_borrow_mut(|c| {
        let i = match c.plans.iter().position(|p| p.fits(frame.width, frame.height, v)) {
            Some(i) => i,
            None => {
                if c.plans.len() == PLANS {
                    c.plans.remove(0);
                }
                c.plans.push(Plan::new(frame.width, frame.height, v));
                c.plans.len() - 1
            }
        };
        c.plans[i].run(frame, out, &mut c.row);
    });
}

/// Test-time augmentation views: the centre view and two opposite 7/8 crops (top-left,
/// bottom-right), each also mirrored (6 views).
pub fn tta_views(width: usize, height: usize) -> Vec<View> {
    let c = View::centre(width, height);
    let small = c.side * 0.875;
    let d = c.side - small;
    let mut v = vec![c];
    for (dx, dy) in [(0.0, 0.0), (d, d)] {
        v.push(View { x: c.x + dx, y: c.y + dy, side: small, flip: false });
    }
    let mirrored: Vec<View> = v.iter().map(|x| View { flip: true, ..*x }).collect();
    v.extend(mirrored);
    v
}

/// The in-process L4: the same network on a full-resolution capture, averaged over TTA views.
pub fn classify_tta(model: &mut Classifier, frame: &Frame, scratch: &mut Vec<f32>) -> Result<Prediction, ModelError> {
    let mut p = classify_tta_batch(model, std::slice::from_ref(frame), scratch)?;
    p.pop().ok_or_else(|| ModelError::Inference("no prediction".into()))
}

/// [`classify_tta`] for several frames in one inference call (their views stacked in one batch).
pub fn classify_tta_batch(
    model: &mut Classifier,
    frames: &[Frame],
    scratch: &mut Vec<f32>,
) -> Result<Vec<Prediction>, ModelError> {
    let one = 3 * INPUT * INPUT;
    let views: Vec<Vec<View>> = frames.iter().map(|f| tta_views(f.width, f.height)).collect();
    let total: usize = views.iter().map(Vec::len).sum();
    scratch.resize(total * one, 0.0);
    let mut k = 0;
    for (f, vs) in frames.iter().zip(&views) {
        for v in vs {
            preprocess(f, *v, &mut scratch[k * one..(k + 1) * one]);
            k += 1;
        }
    }
    let probs = model.probabilities(scratch, total)?;
    let c = model.classes();
    let mut rows = probs.chunks_exact(c);
    let mut out = Vec::with_capacity(frames.len());
    for vs in &views {
        let mut mean = vec![0.0f32; c];
        for row in rows.by_ref().take(vs.len()) {
            for (m, p) in mean.iter_mut().zip(row) {
                *m += p / vs.len() as f32;
            }
        }
        out.push(top1(&mean));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn top1_gives_the_margin_over_the_runner_up() {
        let p = top1(&[0.1, 0.6, 0.3]);
        assert_eq!(p.class, 1);
        assert!((p.confidence - 0.6).abs() < 1e-7);
        assert!((p.margin.unwrap() - 0.3).abs() < 1e-7);
        // A tie leaves no margin; a single class has no runner-up.
        assert_eq!(top1(&[0.5, 0.5]).margin, Some(0.0));
        assert_eq!(top1(&[1.0]).margin, None);
    }
}
