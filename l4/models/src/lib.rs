//! # ati-l4-models — what the reference L4 server hosts
//!
//! `ati-l4` (the crate) speaks the protocol and knows payloads, not modalities; the models that
//! answer about a modality's payload live here, beside the crates that know them:
//! [`ImagenetL4`], the camera's higher-capacity classifier (§4.4's L4 stand-in), which the daemon
//! runs in-process as the local L4 and the `ati-l4` binary serves over OIP v2.

use std::sync::Mutex;

use ati_camera::classifier::{Classifier, Memory, ModelError, classify_tta_batch};
use ati_camera::photo::Frame;
use ati_l4::server::{Model, output, tensor_metadata};
use ati_l4::tensor::{encode_bytes, f32_raw, i64_raw};
use ati_proto::inference as pb;
use tonic::Status;

/// The higher-capacity image classifier (§4.4's L4 stand-in): EfficientNet-Lite0 over 6
/// test-time-augmented views of the full frame. One ONNX session, shared; requests take turns.
pub struct ImagenetL4 {
    clf: Mutex<Classifier>,
    labels: Vec<String>,
}

impl ImagenetL4 {
    pub const NAME: &'static str = "imagenet-l4";

    /// The model in `dir`, with ONNX Runtime's arena (a server that does nothing else).
    pub fn load(dir: &std::path::Path, threads: usize) -> Result<Self, ModelError> {
        Self::load_with(dir, threads, Memory::Arena)
    }

    /// [`ImagenetL4::load`] with a choice of memory: [`Memory::Lean`] frees the activations of
    /// each call, so an occasional advisory batch does not stay resident beside a daemon's loops.
    pub fn load_with(dir: &std::path::Path, threads: usize, memory: Memory) -> Result<Self, ModelError> {
        let clf = Classifier::load_with(
            &dir.join("efficientnet_lite0.onnx"),
            &dir.join("imagenet_labels.txt"),
            threads,
            memory,
        )?;
        let labels = clf.labels().to_vec();
        Ok(Self { clf: Mutex::new(clf), labels })
    }

    /// The daemon's in-process L4 (`[escalation] l4 = "local"`) on the model in `dir`: one
    /// thread, and lean memory, so that the TTA views run one at a time and their activations are
    /// freed after each call (an advisory model does not keep a 6-image arena resident beside the
    /// loops; `cargo run --release -p ati-l4-models --example l4_memory` measures both).
    pub fn local(dir: &std::path::Path) -> Result<ati_l4::local::LocalL4, String> {
        let m = Self::load_with(dir, 1, Memory::Lean).map_err(|e| e.to_string())?;
        ati_l4::local::LocalL4::new(std::sync::Arc::new(m)).map_err(|e| e.to_string())
    }
}

/// The frames of one `imagenet-l4` request (UINT8 `[N,H,W,3]` input `image`).
fn frames_of(r: &pb::ModelInferRequest) -> Result<Vec<Frame>, Status> {
    let (i, input) = r
        .inputs
        .iter()
        .enumerate()
        .find(|(_, t)| t.name == "image")
        .ok_or_else(|| Status::invalid_argument("input `image` (UINT8 [N,H,W,3]) is missing"))?;
    if input.datatype != "UINT8" {
        return Err(Status::invalid_argument(format!("input `image`: datatype {} (expected UINT8)", input.datatype)));
    }
    let [n, h, w, c] = <[i64; 4]>::try_from(input.shape.as_slice()).map_err(|_| {
        Status::invalid_argument(format!("input `image`: shape {:?} (expected [N,H,W,3])", input.shape))
    })?;
    if c != 3 || n < 1 || h < 8 || w < 8 || h > 8192 || w > 8192 || n > 64 {
        return Err(Status::invalid_argument(format!(
            "input `image`: shape {:?} (expected [1..64, 8..8192, 8..8192, 3])",
            input.shape
        )));
    }
    let (n, h, w) = (n as usize, h as usize, w as usize);
    let data: Vec<u8> = match (r.raw_input_contents.get(i), &input.contents) {
        (Some(raw), _) => raw.clone(),
        (None, Some(c)) => c.uint_contents.iter().map(|v| (*v).min(255) as u8).collect(),
        _ => return Err(Status::invalid_argument("input `image` has no data")),
    };
    let per = h * w * 3;
    if data.len() != n * per {
        return Err(Status::invalid_argument(format!("input `image`: {} bytes, shape needs {}", data.len(), n * per)));
    }
    Ok(data.chunks_exact(per).map(|c| Frame { width: w, height: h, rgb: c.to_vec() }).collect())
}

impl Model for ImagenetL4 {
    fn name(&self) -> &str {
        Self::NAME
    }

    fn metadata(&self) -> pb::ModelMetadataResponse {
        pb::ModelMetadataResponse {
            name: Self::NAME.into(),
            versions: vec!["1".into()],
            platform: "onnxruntime_tta".into(),
            inputs: vec![tensor_metadata("image", "UINT8", &[-1, -1, -1, 3])],
            outputs: vec![
                tensor_metadata("label", "BYTES", &[-1]),
                tensor_metadata("class_id", "INT64", &[-1]),
                tensor_metadata("confidence", "FP32", &[-1]),
            ],
        }
    }

    fn infer(&self, r: &pb::ModelInferRequest) -> Result<pb::ModelInferResponse, Status> {
        self.infer_batch(std::slice::from_ref(r)).pop().unwrap_or_else(|| Err(Status::internal("no answer")))
    }

    /// Every valid request's frames go through the network in one call; an invalid request gets
    /// its own error and does not spoil the others.
    fn infer_batch(&self, rs: &[pb::ModelInferRequest]) -> Vec<Result<pb::ModelInferResponse, Status>> {
        let parsed: Vec<Result<Vec<Frame>, Status>> = rs.iter().map(frames_of).collect();
        let frames: Vec<Frame> = parsed.iter().filter_map(|p| p.as_ref().ok()).flatten().cloned().collect();
        let mut clf = self.clf.lock().unwrap_or_else(|p| p.into_inner());
        let mut scratch = Vec::new();
        let preds = match classify_tta_batch(&mut clf, &frames, &mut scratch) {
            Ok(p) => p,
            Err(e) => return rs.iter().map(|_| Err(Status::internal(e.to_string()))).collect(),
        };
        drop(clf);
        let mut preds = preds.into_iter();
        rs.iter()
            .zip(parsed)
            .map(|(r, p)| {
                let n = p?.len();
                let (mut labels, mut ids, mut confs) = (Vec::new(), Vec::new(), Vec::new());
                for p in preds.by_ref().take(n) {
                    labels.push(self.labels.get(p.class).cloned().unwrap_or_default());
                    ids.push(p.class as i64);
                    confs.push(p.confidence);
                }
                let refs: Vec<&[u8]> = labels.iter().map(|s| s.as_bytes()).collect();
                let shape = [n as i64];
                Ok(pb::ModelInferResponse {
                    model_name: Self::NAME.into(),
                    model_version: "1".into(),
                    id: r.id.clone(),
                    outputs: vec![
                        output("label", "BYTES", &shape),
                        output("class_id", "INT64", &shape),
                        output("confidence", "FP32", &shape),
                    ],
                    raw_output_contents: vec![encode_bytes(&refs), i64_raw(&ids), f32_raw(&confs)],
                    ..Default::default()
                })
            })
            .collect()
    }
}
