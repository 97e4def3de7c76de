//! L3 (and the in-process L4): ImageNet classification with EfficientNet-Lite0 through ONNX Runtime
//! (`ort`, load-dynamic). Preprocessing as the model was trained: resize the short side to 256,
//! centre-crop 224, value = (pixel − 127) / 128, NCHW RGB.

use std::path::Path;

use ort::session::Session;
use ort::value::TensorRef;

use crate::photo::Frame;

pub const INPUT: usize = 224;
const RESIZE: f32 = 256.0;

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

/// A region of a frame to classify: `side`×`side` source pixels at (x, y), optionally mirrored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub x: f32,
    pub y: f32,
    pub side: f32,
    pub flip: bool,
}

impl View {
    /// The model's own preprocessing: short side → 256, centre crop 224.
    pub fn centre(width: usize, height: usize) -> View {
        let short = width.min(height) as f32;
        let side = short * INPUT as f32 / RESIZE;
        View { x: (width as f32 - side) / 2.0, y: (height as f32 - side) / 2.0, side, flip: false }
    }
}

/// Resampling taps of a triangle filter (PIL's antialiased bilinear): for each of `n_out` outputs
/// starting at source coordinate `start` with `scale` source pixels per output, `k` consecutive
/// source indices from `first[o]` with weights `w[o·k..][..k]` (normalised, zero-padded; taps past
/// the edges fold onto the border pixel). The support widens with the scale when downscaling.
struct Taps {
    k: usize,
    first: Vec<usize>,
    w: Vec<f32>,
}

impl Taps {
    fn new(start: f32, scale: f32, n_out: usize, n_src: usize) -> Taps {
        let support = scale.max(1.0);
        let k = (2.0 * support).ceil() as usize + 1;
        let mut first = Vec::with_capacity(n_out);
        let mut w = vec![0.0f32; n_out * k];
        for o in 0..n_out {
            let c = start + (o as f32 + 0.5) * scale;
            let lo = (c - support).floor() as i64;
            // Clamp the window into the source; weights of clamped taps land on the border.
            let base = lo.clamp(0, n_src.saturating_sub(k) as i64) as usize;
            first.push(base);
            let ws = &mut w[o * k..(o + 1) * k];
            let mut total = 0.0;
            for i in lo..lo + k as i64 + 1 {
                let d = ((i as f32 + 0.5 - c) / support).abs();
                let wt = (1.0 - d).max(0.0);
                if wt <= 0.0 {
                    continue;
                }
                let idx = (i.clamp(0, n_src as i64 - 1) as usize).clamp(base, base + k - 1);
                ws[idx - base] += wt;
                total += wt;
            }
            ws.iter_mut().for_each(|x| *x /= total.max(f32::MIN_POSITIVE));
        }
        Taps { k, first, w }
    }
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
/// triangle filter (antialiased when downscaling, like PIL's bilinear resize).
pub fn preprocess(frame: &Frame, v: View, out: &mut [f32]) {
    // The intermediate rows (≈ 0.6 MB for a 240-row view) are kept per thread: allocating them per
    // call costs a fresh mapping and its page faults every frame.
    thread_local! {
        static ROWS: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    ROWS.with_borrow_mut(|tmp| preprocess_with(frame, v, out, tmp));
}

fn preprocess_with(frame: &Frame, v: View, out: &mut [f32], tmp: &mut Vec<f32>) {
    let (w, h) = (frame.width, frame.height);
    let plane = INPUT * INPUT;
    let scale = v.side / INPUT as f32;
    let tx = Taps::new(v.x, scale, INPUT, w);
    let ty = Taps::new(v.y, scale, INPUT, h);
    let y_lo = ty.first.iter().copied().min().unwrap_or(0);
    let y_hi = (ty.first.iter().copied().max().unwrap_or(0) + ty.k).min(h);
    // Horizontal pass over the rows the view needs, into planar rows.
    let rows = y_hi - y_lo;
    tmp.clear();
    tmp.resize(3 * rows * INPUT, 0.0);
    for (r, y) in (y_lo..y_hi).enumerate() {
        let src = &frame.rgb[y * w * 3..(y + 1) * w * 3];
        for ox in 0..INPUT {
            let (b, ws) = (tx.first[ox], &tx.w[ox * tx.k..(ox + 1) * tx.k]);
            let (mut r0, mut g0, mut b0) = (0.0f32, 0.0f32, 0.0f32);
            // `Taps` keeps every window inside the row (for rows of at least k pixels).
            for (px, wt) in src[b * 3..].chunks_exact(3).zip(ws) {
                r0 += wt * f32::from(px[0]);
                g0 += wt * f32::from(px[1]);
                b0 += wt * f32::from(px[2]);
            }
            let oxx = if v.flip { INPUT - 1 - ox } else { ox };
            let o = r * INPUT + oxx;
            tmp[o] = r0;
            tmp[rows * INPUT + o] = g0;
            tmp[2 * rows * INPUT + o] = b0;
        }
    }
    // Vertical pass, whole output rows at a time, normalising into CHW.
    for c in 0..3 {
        let t = &tmp[c * rows * INPUT..(c + 1) * rows * INPUT];
        let dst = &mut out[c * plane..(c + 1) * plane];
        for (oy, row) in dst.chunks_exact_mut(INPUT).enumerate() {
            row.iter_mut().for_each(|x| *x = 0.0);
            let (b, ws) = (ty.first[oy], &ty.w[oy * ty.k..(oy + 1) * ty.k]);
            for (j, wt) in ws.iter().enumerate() {
                if *wt == 0.0 {
                    continue;
                }
                let r = (b + j).min(y_hi - 1) - y_lo;
                for (o, s) in row.iter_mut().zip(&t[r * INPUT..(r + 1) * INPUT]) {
                    *o += wt * s;
                }
            }
            row.iter_mut().for_each(|x| *x = (*x - 127.0) / 128.0);
        }
    }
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
