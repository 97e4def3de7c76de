//! L4 through a vision-language model behind an OpenAI-compatible chat-completions endpoint
//! (what llama.cpp's server, vLLM and Ollama serve). As in the paper's Gemini L4 (§4.4), a
//! structured prompt asks for the main ImageNet-1K object as JSON `{"label", "confidence"}`;
//! an answer that names no ImageNet class (background, a near miss) is kept with confidence 0, so
//! the router never prefers it. Calls share the OIP client's deadline, breaker and counters.

use std::io::Cursor;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde::Deserialize;

use crate::answer::{Answer, ClientStats, L4Error};
use crate::breaker::{Breaker, BreakerConfig};
use crate::escalator::{Asked, ImageL4};
use crate::tensor::TensorError;

/// The instruction sent with every image.
pub const PROMPT: &str = "Identify the main object in this image as one ImageNet-1K class. \
Reply with JSON only, no prose: {\"label\": \"<ImageNet class name>\", \"confidence\": <number from 0 to 1>}. \
If no ImageNet object is visible, use the label \"background\".";

/// ImageNet class names: every comma-separated synonym on each line of the label file, lower-case.
#[derive(Debug, Clone)]
pub struct Labels {
    /// `(synonym, class id)`, sorted by synonym.
    names: Vec<(String, i64)>,
    first: Vec<String>,
}

impl Labels {
    pub fn load(path: &Path) -> Result<Self, L4Error> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| L4Error::Endpoint(path.display().to_string(), format!("cannot read labels: {e}")))?;
        Ok(Self::parse(&text))
    }

    pub fn parse(text: &str) -> Self {
        let mut names = Vec::new();
        let mut first = Vec::new();
        for (i, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
            for (k, n) in line.split(',').map(normalise).filter(|n| !n.is_empty()).enumerate() {
                if k == 0 {
                    first.push(line.split(',').next().unwrap_or_default().trim().to_string());
                }
                names.push((n, i as i64));
            }
        }
        names.sort();
        names.dedup_by(|a, b| a.0 == b.0);
        Self { names, first }
    }

    /// The class a free-text label names, if any (case, spaces, hyphens and underscores ignored).
    pub fn class_of(&self, label: &str) -> Option<i64> {
        let n = normalise(label);
        self.names.binary_search_by(|(k, _)| k.as_str().cmp(&n)).ok().map(|i| self.names[i].1)
    }

    /// The first name on the class's line (the label ATI reports).
    pub fn name(&self, class: i64) -> Option<&str> {
        usize::try_from(class).ok().and_then(|c| self.first.get(c)).map(String::as_str)
    }
}

fn normalise(s: &str) -> String {
    s.trim()
        .to_lowercase()
        .split(|c: char| c.is_whitespace() || c == '-' || c == '_')
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

#[derive(Deserialize)]
struct ChatResponse {
    choices: Vec<Choice>,
}
#[derive(Deserialize)]
struct Choice {
    message: Message,
}
#[derive(Deserialize)]
struct Message {
    content: Option<String>,
}
#[derive(Deserialize)]
struct Verdict {
    label: String,
    confidence: f64,
}

/// Parses a chat-completions body into an answer: the message's JSON (bare, or in a ``` fence),
/// its label mapped to an ImageNet class; a label that is no ImageNet class gets confidence 0.
pub fn parse_reply(body: &[u8], labels: &Labels) -> Result<Answer, L4Error> {
    let bad = |what: String| L4Error::Malformed(TensorError::Missing(what));
    let r: ChatResponse = serde_json::from_slice(body).map_err(|e| bad(format!("chat-completions JSON ({e})")))?;
    let content = r
        .choices
        .into_iter()
        .next()
        .and_then(|c| c.message.content)
        .ok_or_else(|| bad("choices[0].message.content".into()))?;
    let json = extract_json(&content).ok_or_else(|| bad(format!("a JSON object in the reply {content:?}")))?;
    let v: Verdict =
        serde_json::from_str(json).map_err(|e| bad(format!("{{label, confidence}} in the reply ({e})")))?;
    if !v.confidence.is_finite() {
        return Err(bad("a finite confidence".into()));
    }
    let class_id = labels.class_of(&v.label);
    let (label, confidence) = match class_id.and_then(|c| labels.name(c)) {
        Some(name) => (name.to_string(), v.confidence.clamp(0.0, 1.0) as f32),
        None => (v.label.trim().to_string(), 0.0),
    };
    Ok(Answer { label, class_id, confidence, latency: Duration::ZERO })
}

fn extract_json(s: &str) -> Option<&str> {
    let (a, b) = (s.find('{')?, s.rfind('}')?);
    (a < b).then(|| &s[a..=b])
}

/// A client for `POST <base>/chat/completions`.
pub struct VlmClient {
    http: reqwest::Client,
    url: String,
    pub model: String,
    api_key: Option<String>,
    labels: Labels,
    breaker: Breaker,
    stats: Mutex<ClientStats>,
}

impl VlmClient {
    /// `base` is the API root, e.g. `http://127.0.0.1:8080/v1`; `api_key` is sent as a bearer token.
    pub fn new(
        base: &str,
        model: &str,
        api_key: Option<String>,
        labels: Labels,
        breaker: BreakerConfig,
    ) -> Result<Self, L4Error> {
        let base = base.trim_end_matches('/');
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            return Err(L4Error::Endpoint(base.into(), "expected an http:// or https:// API root".into()));
        }
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(2))
            .tcp_nodelay(true)
            .build()
            .map_err(|e| L4Error::Endpoint(base.into(), e.to_string()))?;
        Ok(Self {
            http,
            url: format!("{base}/chat/completions"),
            model: model.into(),
            api_key,
            labels,
            breaker: Breaker::new(breaker),
            stats: Mutex::new(ClientStats::default()),
        })
    }

    pub fn stats(&self) -> ClientStats {
        *self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn count(&self, f: impl FnOnce(&mut ClientStats)) {
        f(&mut self.stats.lock().unwrap_or_else(|p| p.into_inner()));
    }

    /// The request body for one RGB image.
    pub fn request_body(&self, width: usize, height: usize, rgb: Vec<u8>) -> Result<serde_json::Value, L4Error> {
        let img = image::RgbImage::from_raw(width as u32, height as u32, rgb)
            .ok_or_else(|| L4Error::Refused(format!("{width}x{height} RGB needs {} bytes", width * height * 3)))?;
        let mut png = Vec::new();
        img.write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .map_err(|e| L4Error::Refused(format!("PNG encoding: {e}")))?;
        let url = format!("data:image/png;base64,{}", base64::engine::general_purpose::STANDARD.encode(&png));
        Ok(serde_json::json!({
            "model": self.model,
            "temperature": 0,
            "max_tokens": 64,
            "messages": [{
                "role": "user",
                "content": [
                    {"type": "text", "text": PROMPT},
                    {"type": "image_url", "image_url": {"url": url}},
                ],
            }],
        }))
    }

    /// Puts the breaker on `clock` (the daemon's injected clock) instead of the wall clock.
    pub fn with_clock(mut self, clock: std::sync::Arc<dyn ati_core::Clock>) -> Self {
        self.breaker = Breaker::on(self.breaker.config(), clock);
        self
    }

    /// One classification within `deadline`.
    pub async fn classify(
        &self,
        width: usize,
        height: usize,
        rgb: Vec<u8>,
        deadline: Duration,
    ) -> Result<Answer, L4Error> {
        self.count(|s| s.calls += 1);
        let started = Instant::now();
        if let Err(e) = self.breaker.check() {
            self.count(|s| s.short_circuited += 1);
            return Err(e);
        }
        let body = self.request_body(width, height, rgb)?;
        let mut req = self.http.post(&self.url).timeout(deadline).json(&body);
        if let Some(k) = &self.api_key {
            req = req.bearer_auth(k);
        }
        let result = async {
            let resp = req.send().await.map_err(|e| {
                if e.is_timeout() {
                    L4Error::Deadline(deadline.as_millis() as u64)
                } else {
                    L4Error::Unavailable(e.to_string())
                }
            })?;
            let status = resp.status();
            let bytes = resp.bytes().await.map_err(|e| {
                if e.is_timeout() {
                    L4Error::Deadline(deadline.as_millis() as u64)
                } else {
                    L4Error::Unavailable(e.to_string())
                }
            })?;
            if !status.is_success() {
                let text = String::from_utf8_lossy(&bytes[..bytes.len().min(200)]).to_string();
                return Err(if status.is_server_error() {
                    L4Error::Unavailable(format!("HTTP {status}: {text}"))
                } else {
                    L4Error::Refused(format!("HTTP {status}: {text}"))
                });
            }
            parse_reply(&bytes, &self.labels)
        };
        let r = match tokio::time::timeout(deadline, result).await {
            Ok(r) => r,
            Err(_) => Err(L4Error::Deadline(deadline.as_millis() as u64)),
        };
        self.breaker.record(&r);
        self.count(|s| s.count(&r));
        r.map(|a| Answer { latency: started.elapsed(), ..a })
    }
}

impl ImageL4 for VlmClient {
    fn describe(&self) -> String {
        format!("vlm {} model {}", self.url, self.model)
    }

    fn classify_rgb(&self, width: usize, height: usize, rgb: Vec<u8>, deadline: Duration) -> Asked<'_> {
        Box::pin(self.classify(width, height, rgb, deadline))
    }

    fn stats(&self) -> ClientStats {
        VlmClient::stats(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels() -> Labels {
        Labels::parse("tench, Tinca tinca\ngolf ball\nping-pong ball\norange\nGranny Smith\n")
    }

    fn body(content: &str) -> Vec<u8> {
        serde_json::to_vec(&serde_json::json!({"choices": [{"message": {"role": "assistant", "content": content}}]}))
            .unwrap()
    }

    #[test]
    fn imagenet_answers_map_to_their_class() {
        let a = parse_reply(&body("{\"label\": \"Ping Pong Ball\", \"confidence\": 0.9}"), &labels()).unwrap();
        assert_eq!((a.label.as_str(), a.class_id, a.confidence), ("ping-pong ball", Some(2), 0.9));
        let a =
            parse_reply(&body("```json\n{\"label\": \"granny_smith\", \"confidence\": 1.4}\n```"), &labels()).unwrap();
        assert_eq!((a.label.as_str(), a.class_id, a.confidence), ("Granny Smith", Some(4), 1.0));
        let a = parse_reply(&body("{\"label\": \"tinca tinca\", \"confidence\": 0.5}"), &labels()).unwrap();
        assert_eq!(a.class_id, Some(0));
    }

    #[test]
    fn non_imagenet_answers_score_zero() {
        let a = parse_reply(&body("{\"label\": \"background\", \"confidence\": 0.99}"), &labels()).unwrap();
        assert_eq!((a.label.as_str(), a.class_id, a.confidence), ("background", None, 0.0));
    }

    #[test]
    fn garbage_is_malformed() {
        for b in [
            b"not json".to_vec(),
            body("I think it is an orange."),
            body("{\"label\": 3}"),
            br#"{"choices": []}"#.to_vec(),
        ] {
            assert!(
                matches!(parse_reply(&b, &labels()), Err(L4Error::Malformed(_))),
                "{}",
                String::from_utf8_lossy(&b)
            );
        }
    }
}
