//! Cross-request batching in `ati-l4`'s service: concurrent ModelInfer calls run as one batch and
//! each gets its own answer.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::sync::{Arc, Mutex};
use std::time::Duration;

use ati_l4::client::{BreakerConfig, L4Client};
use ati_l4::server::{Batching, Model, Profile, Service, serve_on_loopback};
use ati_l4::tensor::{encode_bytes, f32_raw};
use ati_proto::inference as pb;
use pb::model_infer_response::InferOutputTensor;

/// Answers each request with its image's first byte as the label; records batch sizes.
struct Echo {
    batches: Mutex<Vec<usize>>,
}

impl Model for Echo {
    fn name(&self) -> &str {
        "echo"
    }
    fn metadata(&self) -> pb::ModelMetadataResponse {
        pb::ModelMetadataResponse { name: "echo".into(), ..Default::default() }
    }
    fn infer(&self, r: &pb::ModelInferRequest) -> Result<pb::ModelInferResponse, tonic::Status> {
        let first = r
            .raw_input_contents
            .first()
            .and_then(|c| c.first())
            .copied()
            .ok_or_else(|| tonic::Status::invalid_argument("no data"))?;
        let label = format!("v{first}");
        Ok(pb::ModelInferResponse {
            model_name: "echo".into(),
            outputs: vec![
                InferOutputTensor {
                    name: "label".into(),
                    datatype: "BYTES".into(),
                    shape: vec![1],
                    ..Default::default()
                },
                InferOutputTensor {
                    name: "confidence".into(),
                    datatype: "FP32".into(),
                    shape: vec![1],
                    ..Default::default()
                },
            ],
            raw_output_contents: vec![encode_bytes(&[label.as_bytes()]), f32_raw(&[0.5])],
            ..Default::default()
        })
    }
    fn infer_batch(&self, rs: &[pb::ModelInferRequest]) -> Vec<Result<pb::ModelInferResponse, tonic::Status>> {
        self.batches.lock().unwrap().push(rs.len());
        rs.iter().map(|r| self.infer(r)).collect()
    }
}

#[tokio::test]
async fn concurrent_requests_run_as_one_batch_and_each_gets_its_own_answer() {
    let echo = Arc::new(Echo { batches: Mutex::new(Vec::new()) });
    // The batch waits (up to 30 s) for six requests: deterministic whatever the machine's speed.
    let svc = Service::new(vec![echo.clone()], Profile::default(), 1)
        .with_batching(Batching { max_batch: 6, max_delay: Duration::from_secs(30) });
    let stats = svc.batch_stats();
    let addr = serve_on_loopback(svc).await.unwrap();
    let client = Arc::new(L4Client::new(&format!("grpc://{addr}"), "echo", BreakerConfig::default()).unwrap());
    let calls: Vec<_> = (0..6u8)
        .map(|k| {
            let c = client.clone();
            tokio::spawn(async move { c.classify(8, 8, vec![k * 10; 8 * 8 * 3], Duration::from_secs(60)).await })
        })
        .collect();
    for (k, call) in calls.into_iter().enumerate() {
        let a = call.await.unwrap().unwrap();
        assert_eq!(a.label, format!("v{}", k * 10));
    }
    assert_eq!(*echo.batches.lock().unwrap(), vec![6]);
    let s = *stats.lock().unwrap();
    assert_eq!((s.batches, s.requests, s.largest), (1, 6, 6));
}

#[tokio::test]
async fn without_a_delay_a_lone_request_does_not_wait() {
    let echo = Arc::new(Echo { batches: Mutex::new(Vec::new()) });
    let svc = Service::new(vec![echo.clone()], Profile::default(), 1)
        .with_batching(Batching { max_batch: 8, max_delay: Duration::ZERO });
    let addr = serve_on_loopback(svc).await.unwrap();
    let client = L4Client::new(&format!("grpc://{addr}"), "echo", BreakerConfig::default()).unwrap();
    for k in 0..3u8 {
        assert_eq!(client.classify(8, 8, vec![k; 192], Duration::from_secs(10)).await.unwrap().label, format!("v{k}"));
    }
    assert_eq!(*echo.batches.lock().unwrap(), vec![1, 1, 1]);
}
