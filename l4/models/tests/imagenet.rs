//! `imagenet-l4` on real photos: batched classification equals one-by-one, and an invalid request
//! in a batch spoils nothing.

#![allow(clippy::unwrap_used)] // test code: a failed unwrap is a failed run

use ati_camera::photo::Frame;
use ati_l4::server::Model;
use ati_l4_models::ImagenetL4;
use ati_proto::inference as pb;
use pb::model_infer_request::InferInputTensor;

fn request(f: &Frame) -> pb::ModelInferRequest {
    pb::ModelInferRequest {
        model_name: ImagenetL4::NAME.into(),
        inputs: vec![InferInputTensor {
            name: "image".into(),
            datatype: "UINT8".into(),
            shape: vec![1, f.height as i64, f.width as i64, 3],
            ..Default::default()
        }],
        raw_input_contents: vec![f.rgb.clone()],
        ..Default::default()
    }
}

#[test]
fn batched_imagenet_answers_equal_one_by_one_answers_on_real_photos() {
    let root = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    let m = ImagenetL4::load(&root.join("models/efficientnet-lite0"), 1).unwrap();
    let photos: Vec<Frame> = ["orange.jpg", "apple.jpg", "baboon.jpg"]
        .iter()
        .map(|p| Frame::load(&root.join("data/scenes").join(p)).unwrap())
        .collect();
    let mut reqs: Vec<pb::ModelInferRequest> = photos.iter().map(request).collect();
    // An invalid request in the batch gets its own error and spoils nothing.
    let mut broken = request(&photos[0]);
    broken.inputs[0].datatype = "FP32".into();
    reqs.insert(1, broken);
    let batched = m.infer_batch(&reqs);
    assert_eq!(batched.len(), 4);
    assert_eq!(batched[1].as_ref().unwrap_err().code(), tonic::Code::InvalidArgument);
    for (i, r) in reqs.iter().enumerate().filter(|(i, _)| *i != 1) {
        let alone = ati_l4::client::parse_answer(&m.infer(r).unwrap()).unwrap();
        let together = ati_l4::client::parse_answer(batched[i].as_ref().unwrap()).unwrap();
        assert_eq!(alone.label, together.label, "request {i}");
        assert!(
            (alone.confidence - together.confidence).abs() < 1e-4,
            "request {i}: {} vs {}",
            alone.confidence,
            together.confidence
        );
    }
    let first = ati_l4::client::parse_answer(batched[0].as_ref().unwrap()).unwrap();
    assert_eq!(first.label, "orange");
}

#[test]
fn the_lean_session_answers_what_the_arena_session_answers() {
    // Lean runs the six TTA views one at a time without ONNX Runtime's arena (what `atid serve`
    // hosts in-process); the answers must not change with it.
    let root = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    let dir = root.join("models/efficientnet-lite0");
    let arena = ImagenetL4::load(&dir, 1).unwrap();
    let lean = ImagenetL4::load_with(&dir, 1, ati_camera::classifier::Memory::Lean).unwrap();
    for p in ["orange.jpg", "apple.jpg", "baboon.jpg", "chelsea.png"] {
        let r = request(&Frame::load(&root.join("data/scenes").join(p)).unwrap());
        let a = ati_l4::client::parse_answer(&arena.infer(&r).unwrap()).unwrap();
        let l = ati_l4::client::parse_answer(&lean.infer(&r).unwrap()).unwrap();
        assert_eq!(a.label, l.label, "{p}");
        assert!((a.confidence - l.confidence).abs() < 1e-4, "{p}: arena {} vs lean {}", a.confidence, l.confidence);
    }
}
