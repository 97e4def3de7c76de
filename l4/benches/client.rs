//! The L4 client's own cost: ModelInfer round trips over loopback to a model that does no work
//! (so what is measured is the client, tonic/h2 and loopback, an upper bound on the client's
//! overhead beyond the network), for a 320×240 RGB payload; and tensor encoding alone.

use std::sync::Arc;
use std::time::Duration;

use ati_l4::client::{BreakerConfig, L4Client, parse_answer};
use ati_l4::server::{Model, Profile, Service};
use ati_l4::tensor::{encode_bytes, f32_raw};
use ati_proto::inference as pb;
use criterion::{Criterion, criterion_group, criterion_main};

struct Null;

impl Model for Null {
    fn name(&self) -> &str {
        "null"
    }
    fn metadata(&self) -> pb::ModelMetadataResponse {
        pb::ModelMetadataResponse::default()
    }
    fn infer(&self, _: &pb::ModelInferRequest) -> Result<pb::ModelInferResponse, tonic::Status> {
        Ok(answer())
    }
}

fn answer() -> pb::ModelInferResponse {
    use pb::model_infer_response::InferOutputTensor;
    pb::ModelInferResponse {
        outputs: vec![
            InferOutputTensor { name: "label".into(), datatype: "BYTES".into(), shape: vec![1], ..Default::default() },
            InferOutputTensor {
                name: "confidence".into(),
                datatype: "FP32".into(),
                shape: vec![1],
                ..Default::default()
            },
        ],
        raw_output_contents: vec![encode_bytes(&[b"orange"]), f32_raw(&[0.7])],
        ..Default::default()
    }
}

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let addr = rt
        .block_on(ati_l4::server::serve_on_loopback(Service::new(vec![Arc::new(Null)], Profile::default(), 1)))
        .expect("serve");
    let url = format!("grpc://{addr}");
    let _guard = rt.enter();
    let client = L4Client::new(&url, "null", BreakerConfig::default()).expect("client");
    let rgb = vec![100u8; 320 * 240 * 3];
    c.bench_function("classify_roundtrip_320x240_null_model", |b| {
        b.iter(|| rt.block_on(client.classify(320, 240, rgb.clone(), Duration::from_secs(2))).expect("answer"))
    });
    let resp = answer();
    c.bench_function("parse_answer", |b| b.iter(|| parse_answer(std::hint::black_box(&resp)).expect("parse")));
}

criterion_group!(benches, bench);
criterion_main!(benches);
