//! The L4 client and `escalate` against real OIP v2 servers on loopback (the `ati-l4` service
//! with small test models): TTL, infeasible deadlines, a dead server, malformed answers.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::sync::Arc;
use std::time::Duration;

use ati_core::escalation::{Budget, Dropped, EscalationRequest, Payload};
use ati_core::{Clock, SimClock, SystemClock, Timestamp};
use ati_l4::Escalator;
use ati_l4::client::{BreakerConfig, L4Client, L4Error};
use ati_l4::escalate::{NoAdvice, escalate};
use ati_l4::local::LocalL4;
use ati_l4::server::{Model, Profile, Service};
use ati_l4::tensor::{encode_bytes, f32_raw};
use ati_proto::inference as pb;
use pb::model_infer_response::InferOutputTensor;

/// Answers "orange" with `confidence`, after advancing `clock` by `sim_delay` (network time in a
/// simulated world).
struct TestModel {
    confidence: f32,
    with_label: bool,
    clock: Option<(SimClock, Duration)>,
}

impl Model for TestModel {
    fn name(&self) -> &str {
        "test"
    }
    fn metadata(&self) -> pb::ModelMetadataResponse {
        pb::ModelMetadataResponse { name: "test".into(), ..Default::default() }
    }
    fn infer(&self, r: &pb::ModelInferRequest) -> Result<pb::ModelInferResponse, tonic::Status> {
        if let Some((c, d)) = &self.clock {
            c.advance(*d);
        }
        let mut outputs = vec![InferOutputTensor {
            name: "confidence".into(),
            datatype: "FP32".into(),
            shape: vec![1],
            ..Default::default()
        }];
        let mut raw = vec![f32_raw(&[self.confidence])];
        if self.with_label {
            outputs.push(InferOutputTensor {
                name: "label".into(),
                datatype: "BYTES".into(),
                shape: vec![1],
                ..Default::default()
            });
            raw.push(encode_bytes(&[b"orange"]));
        }
        Ok(pb::ModelInferResponse {
            model_name: "test".into(),
            id: r.id.clone(),
            outputs,
            raw_output_contents: raw,
            ..Default::default()
        })
    }
}

async fn serve(model: TestModel, profile: Profile) -> String {
    let addr = ati_l4::server::serve_on_loopback(Service::new(vec![Arc::new(model)], profile, 1)).await.unwrap();
    format!("grpc://{addr}")
}

fn request(clock: &dyn Clock, ttl_ms: u64, deadline_ms: u64) -> EscalationRequest {
    let now = clock.now();
    EscalationRequest {
        id: 7,
        origin: now,
        scene: 3,
        payload: Payload::Image { width: 8, height: 8, channels: 3, data: vec![128; 8 * 8 * 3] },
        budget: Budget { deadline: now.after(Duration::from_millis(deadline_ms)), max_bytes: 0 },
        ttl: Duration::from_millis(ttl_ms),
    }
}

const MS: Duration = Duration::from_millis(1);

#[tokio::test]
async fn a_fresh_answer_is_merged_and_a_late_one_is_discarded() {
    // In time: the advice carries the request's origin timestamp.
    let url = serve(TestModel { confidence: 0.8, with_label: true, clock: None }, Profile::default()).await;
    let c = L4Client::new(&url, "test", BreakerConfig::default()).unwrap();
    let clock = SystemClock::new();
    let req = request(&clock, 5_000, 5_000);
    let a = escalate(&c, &clock, &req, MS, MS, || 3).await.unwrap();
    assert_eq!((a.label.as_str(), a.request_id, a.origin), ("orange", 7, req.origin));
    // The scene moved on while L4 thought: dropped.
    let e = escalate(&c, &clock, &request(&clock, 5_000, 5_000), MS, MS, || 4).await.unwrap_err();
    assert!(matches!(e, NoAdvice::Dropped(Dropped::SceneChanged { then: 3, now: 4 })), "{e}");

    // Late in simulated time: L4 takes 500 ms of the world's time against a 100 ms TTL.
    let sim = SimClock::new(Timestamp(1_000_000_000));
    let url = serve(
        TestModel { confidence: 0.8, with_label: true, clock: Some((sim.clone(), Duration::from_millis(500))) },
        Profile::default(),
    )
    .await;
    let c = L4Client::new(&url, "test", BreakerConfig::default()).unwrap();
    let req = request(&sim, 100, 5_000);
    let e = escalate(&c, &sim, &req, MS, MS, || 3).await.unwrap_err();
    assert!(matches!(e, NoAdvice::Dropped(Dropped::Late { age_ms: 500, ttl_ms: 100 })), "{e}");

    // Late in wall time: the call is cut at the TTL, so nothing can be merged after it.
    let url = serve(
        TestModel { confidence: 0.8, with_label: true, clock: None },
        Profile { latency: Duration::from_millis(400), ..Profile::default() },
    )
    .await;
    let c = L4Client::new(&url, "test", BreakerConfig::default()).unwrap();
    let e = escalate(&c, &clock, &request(&clock, 100, 5_000), MS, MS, || 3).await.unwrap_err();
    assert!(matches!(e, NoAdvice::L4(L4Error::Deadline(_))), "{e}");
    assert_eq!(c.stats().timeouts, 1);
}

#[tokio::test]
async fn an_infeasible_deadline_means_no_escalation() {
    let url = serve(TestModel { confidence: 0.8, with_label: true, clock: None }, Profile::default()).await;
    let c = L4Client::new(&url, "test", BreakerConfig::default()).unwrap();
    let clock = SystemClock::new();
    // A 2 s round trip cannot meet a 1 s deadline (the paper's L4 at 2.22 s vs a 3 s lap).
    let e =
        escalate(&c, &clock, &request(&clock, 5_000, 1_000), Duration::from_secs(2), Duration::from_millis(220), || 3)
            .await
            .unwrap_err();
    assert_eq!(e, NoAdvice::Infeasible);
    assert_eq!(c.stats().calls, 0, "nothing was sent");
}

/// (That the daemon's loop goes on meanwhile is tested on the loop itself, in `tests/e2e/l4.rs`.)
#[tokio::test]
async fn with_the_server_down_the_breaker_fails_fast() {
    // A port nothing listens on.
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    drop(l);
    let c = L4Client::new(
        &format!("grpc://{addr}"),
        "test",
        BreakerConfig { failures: 3, backoff: Duration::from_secs(60), max_backoff: Duration::from_secs(60) },
    )
    .unwrap();
    for _ in 0..3 {
        let e = c.classify(8, 8, vec![0; 192], Duration::from_secs(2)).await.unwrap_err();
        assert!(matches!(e, L4Error::Unavailable(_) | L4Error::Deadline(_)), "{e}");
    }
    let e = c.classify(8, 8, vec![0; 192], Duration::from_secs(2)).await.unwrap_err();
    assert!(matches!(e, L4Error::CircuitOpen { failures: 3, .. }), "{e}");
    let s = c.stats();
    assert_eq!((s.calls, s.short_circuited), (3, 1));
}

#[tokio::test]
async fn malformed_answers_are_counted_and_never_merged() {
    let clock = SystemClock::new();
    for model in [
        TestModel { confidence: 7.5, with_label: true, clock: None },
        TestModel { confidence: 0.5, with_label: false, clock: None },
        TestModel { confidence: f32::NAN, with_label: true, clock: None },
    ] {
        let url = serve(model, Profile::default()).await;
        let c = L4Client::new(&url, "test", BreakerConfig::default()).unwrap();
        let e = escalate(&c, &clock, &request(&clock, 5_000, 5_000), MS, MS, || 3).await.unwrap_err();
        assert!(matches!(e, NoAdvice::L4(L4Error::Malformed(_))), "{e}");
        assert_eq!(c.stats().malformed, 1);
        // A malformed answer is not a dead server: the circuit stays closed.
        let e2 = c.classify(8, 8, vec![0; 192], Duration::from_secs(2)).await.unwrap_err();
        assert!(matches!(e2, L4Error::Malformed(_)));
    }
    // The in-process path parses answers the same way.
    let local = LocalL4::new(Arc::new(TestModel { confidence: 7.5, with_label: true, clock: None })).unwrap();
    let e = escalate(&local, &clock, &request(&clock, 5_000, 5_000), MS, MS, || 3).await.unwrap_err();
    assert!(matches!(e, NoAdvice::L4(L4Error::Malformed(_))), "{e}");
    assert_eq!(local.stats().malformed, 1);
    let ok = LocalL4::new(Arc::new(TestModel { confidence: 0.9, with_label: true, clock: None })).unwrap();
    assert_eq!(escalate(&ok, &clock, &request(&clock, 5_000, 5_000), MS, MS, || 3).await.unwrap().label, "orange");
    // Refusals (unknown model) are reported, not retried blindly.
    let url = serve(TestModel { confidence: 0.5, with_label: true, clock: None }, Profile::default()).await;
    let c = L4Client::new(&url, "nope", BreakerConfig::default()).unwrap();
    let e = c.classify(8, 8, vec![0; 192], Duration::from_secs(2)).await.unwrap_err();
    assert!(matches!(&e, L4Error::Refused(m) if m.contains("no model `nope`")), "{e}");
}

/// Every kind of L4 sits behind one trait, and each says what it takes: an image-only L4 refuses
/// audio before anything is sent, naming both.
#[tokio::test]
async fn an_image_l4_refuses_audio_before_sending_it() {
    let clock = SystemClock::new();
    let url = serve(TestModel { confidence: 0.8, with_label: true, clock: None }, Profile::default()).await;
    let remote = L4Client::new(&url, "test", BreakerConfig::default()).unwrap();
    let local = LocalL4::new(Arc::new(TestModel { confidence: 0.8, with_label: true, clock: None })).unwrap();
    let mut audio = request(&clock, 5_000, 5_000);
    audio.payload = Payload::Audio { sample_rate: 16_000, samples: vec![0; 1600] };
    for l4 in [&remote as &dyn Escalator, &local] {
        let e = escalate(l4, &clock, &audio, MS, MS, || 3).await.unwrap_err();
        assert!(
            matches!(&e, NoAdvice::Payload(m) if m.contains("3-channel images") && m.contains("audio")),
            "{}: {e}",
            l4.describe()
        );
        assert_eq!(l4.stats().calls, 0, "{}: nothing was sent", l4.describe());
        // The same L4 answers an image.
        assert_eq!(escalate(l4, &clock, &request(&clock, 5_000, 5_000), MS, MS, || 3).await.unwrap().label, "orange");
        assert_eq!((l4.stats().calls, l4.stats().answers), (1, 1), "{}", l4.describe());
    }
    assert!(
        remote.describe().starts_with("oip grpc://127.0.0.1:") && local.describe() == "local model test",
        "{} / {}",
        remote.describe(),
        local.describe()
    );
}

/// The in-process L4 runs on its own thread at nice 19, so local loops win the CPU over it.
#[cfg(target_os = "linux")]
#[test]
fn the_local_l4_thread_runs_at_the_lowest_priority() {
    let _l4 = LocalL4::new(Arc::new(TestModel { confidence: 0.9, with_label: true, clock: None })).unwrap();
    let nice_of = |name: &str| -> Option<i64> {
        std::fs::read_dir("/proc/self/task").ok()?.flatten().find_map(|t| {
            let comm = std::fs::read_to_string(t.path().join("comm")).ok()?;
            if comm.trim() != name {
                return None;
            }
            let stat = std::fs::read_to_string(t.path().join("stat")).ok()?;
            // Fields after the parenthesised command: state is field 3, nice is field 19.
            stat.rsplit_once(')')?.1.split_whitespace().nth(16)?.parse().ok()
        })
    };
    let mut nice = None;
    for _ in 0..100 {
        nice = nice_of("ati-l4-local");
        if nice == Some(19) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(nice, Some(19));
}
