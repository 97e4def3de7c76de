//! The VLM adapter against a loopback server speaking the OpenAI chat-completions wire format
//! (what llama.cpp, vLLM and Ollama serve). The server checks each request the way such a server
//! would read it — a user message with the prompt and a base64 PNG data URL — and answers per
//! model name: an ImageNet label, a background answer, prose, slowly, or HTTP 503.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use ati_core::escalation::{Budget, EscalationRequest, Payload};
use ati_core::{Clock, SystemClock};
use ati_l4::client::{BreakerConfig, L4Error};
use ati_l4::escalate::escalate;
use ati_l4::vlm::{Labels, VlmClient};
use axum::Json;
use axum::http::StatusCode;
use base64::Engine as _;

#[derive(Default)]
struct Seen {
    requests: AtomicUsize,
}

async fn chat(
    seen: Arc<Seen>,
    Json(body): Json<serde_json::Value>,
) -> Result<Json<serde_json::Value>, (StatusCode, String)> {
    seen.requests.fetch_add(1, Ordering::SeqCst);
    let bad = |m: &str| (StatusCode::BAD_REQUEST, m.to_string());
    let model = body["model"].as_str().ok_or_else(|| bad("no model"))?;
    let content = body["messages"][0]["content"].as_array().ok_or_else(|| bad("no content parts"))?;
    let text = content
        .iter()
        .find(|p| p["type"] == "text")
        .and_then(|p| p["text"].as_str())
        .ok_or_else(|| bad("no text part"))?;
    if !text.contains("ImageNet") || !text.contains("\"confidence\"") {
        return Err(bad("the prompt does not ask for ImageNet JSON"));
    }
    let url = content
        .iter()
        .find(|p| p["type"] == "image_url")
        .and_then(|p| p["image_url"]["url"].as_str())
        .ok_or_else(|| bad("no image"))?;
    let b64 = url.strip_prefix("data:image/png;base64,").ok_or_else(|| bad("not a PNG data URL"))?;
    let png = base64::engine::general_purpose::STANDARD.decode(b64).map_err(|_| bad("bad base64"))?;
    let img =
        image::load_from_memory_with_format(&png, image::ImageFormat::Png).map_err(|_| bad("not a PNG"))?.to_rgb8();
    if (img.width(), img.height()) != (32, 24) || img.get_pixel(5, 5).0 != [250, 140, 20] {
        return Err(bad("the image is not the one sent"));
    }
    let reply = match model {
        "good" => "```json\n{\"label\": \"Orange\", \"confidence\": 0.87}\n```".to_string(),
        "background" => "{\"label\": \"background\", \"confidence\": 0.95}".to_string(),
        "prose" => "It looks like a piece of fruit, probably an orange.".to_string(),
        "slow" => {
            tokio::time::sleep(Duration::from_secs(3)).await;
            "{\"label\": \"orange\", \"confidence\": 0.9}".to_string()
        }
        "down" => return Err((StatusCode::SERVICE_UNAVAILABLE, "loading model".into())),
        _ => return Err((StatusCode::NOT_FOUND, format!("model {model} not found"))),
    };
    Ok(Json(serde_json::json!({
        "id": "chatcmpl-1", "object": "chat.completion", "model": model,
        "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": reply}}],
        "usage": {"prompt_tokens": 90, "completion_tokens": 12, "total_tokens": 102},
    })))
}

async fn server() -> (String, Arc<Seen>) {
    let seen = Arc::new(Seen::default());
    let s = seen.clone();
    let app = axum::Router::new().route("/v1/chat/completions", axum::routing::post(move |b| chat(s.clone(), b)));
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(l, app).await.unwrap() });
    (format!("http://{addr}/v1"), seen)
}

fn labels() -> Labels {
    Labels::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/efficientnet-lite0/imagenet_labels.txt"
    )))
    .unwrap()
}

fn image() -> Vec<u8> {
    [250u8, 140, 20].repeat(32 * 24)
}

fn client(base: &str, model: &str) -> VlmClient {
    VlmClient::new(
        base,
        model,
        Some("test-key".into()),
        labels(),
        BreakerConfig { failures: 2, backoff: Duration::from_secs(60), max_backoff: Duration::from_secs(60) },
    )
    .unwrap()
}

const SECOND: Duration = Duration::from_secs(1);

#[tokio::test]
async fn an_imagenet_answer_maps_to_its_class() {
    let (base, seen) = server().await;
    let a = client(&base, "good").classify(32, 24, image(), SECOND).await.unwrap();
    assert_eq!((a.label.as_str(), a.class_id, a.confidence), ("orange", Some(950), 0.87));
    assert_eq!(seen.requests.load(Ordering::SeqCst), 1);
}

#[tokio::test]
async fn non_imagenet_answers_score_zero_and_prose_is_malformed() {
    let (base, _) = server().await;
    let a = client(&base, "background").classify(32, 24, image(), SECOND).await.unwrap();
    assert_eq!((a.class_id, a.confidence), (None, 0.0));
    let c = client(&base, "prose");
    assert!(matches!(c.classify(32, 24, image(), SECOND).await, Err(L4Error::Malformed(_))));
    assert_eq!(c.stats().malformed, 1);
}

#[tokio::test]
async fn a_slow_model_hits_the_deadline_and_a_down_one_opens_the_breaker() {
    let (base, seen) = server().await;
    let slow = client(&base, "slow");
    let t = std::time::Instant::now();
    assert_eq!(slow.classify(32, 24, image(), Duration::from_millis(200)).await, Err(L4Error::Deadline(200)));
    assert!(t.elapsed() < Duration::from_secs(2), "the deadline bounds the call");
    let down = client(&base, "down");
    for _ in 0..2 {
        assert!(matches!(down.classify(32, 24, image(), SECOND).await, Err(L4Error::Unavailable(_))));
    }
    let before = seen.requests.load(Ordering::SeqCst);
    assert!(matches!(down.classify(32, 24, image(), SECOND).await, Err(L4Error::CircuitOpen { .. })));
    assert_eq!(seen.requests.load(Ordering::SeqCst), before, "an open breaker sends nothing");
    assert_eq!(down.stats().short_circuited, 1);
    let unknown = client(&base, "nope");
    assert!(matches!(unknown.classify(32, 24, image(), SECOND).await, Err(L4Error::Refused(m)) if m.contains("404")));
}

#[tokio::test]
async fn escalate_merges_a_vlm_answer() {
    let (base, _) = server().await;
    let l4 = client(&base, "good");
    let clock = SystemClock::new();
    let now = clock.now();
    let req = EscalationRequest {
        id: 1,
        origin: now,
        scene: 4,
        payload: Payload::Image { width: 32, height: 24, channels: 3, data: image() },
        budget: Budget { deadline: now.after(Duration::from_secs(2)), max_bytes: 0 },
        ttl: Duration::from_secs(2),
    };
    let advice = escalate(&l4, &clock, &req, Duration::from_millis(10), Duration::from_millis(10), || 4).await.unwrap();
    assert_eq!((advice.label.as_str(), advice.confidence), ("orange", f64::from(0.87f32)));
}
