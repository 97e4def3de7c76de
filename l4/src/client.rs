//! The daemon's L4 client over OIP v2. Every call has a deadline (from the escalation budget); a
//! circuit breaker opens after consecutive failures and fails fast until its back-off has passed,
//! so a dead server costs the loop nothing. Garbage answers are errors, never panics.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use ati_proto::inference as pb;
use ati_proto::inference::grpc_inference_service_client::GrpcInferenceServiceClient;
use pb::model_infer_request::InferInputTensor;
use tonic::transport::{Channel, Endpoint};

use crate::tensor::{self, TensorError};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum L4Error {
    #[error("L4 endpoint `{0}`: {1}")]
    Endpoint(String, String),
    #[error("L4 is backing off after {failures} failures ({remaining_ms} ms left)")]
    CircuitOpen { failures: u32, remaining_ms: u64 },
    #[error("L4 deadline of {0} ms exceeded")]
    Deadline(u64),
    #[error("L4 unreachable: {0}")]
    Unavailable(String),
    #[error("L4 refused: {0}")]
    Refused(String),
    #[error("L4 answer malformed")]
    Malformed(#[from] TensorError),
}

/// One classification answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    pub label: String,
    pub class_id: Option<i64>,
    pub confidence: f32,
    pub latency: Duration,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BreakerConfig {
    /// Consecutive failures that open the circuit.
    pub failures: u32,
    /// First back-off; doubles on each failed probe, up to `max_backoff`.
    pub backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for BreakerConfig {
    fn default() -> Self {
        Self { failures: 3, backoff: Duration::from_millis(500), max_backoff: Duration::from_secs(30) }
    }
}

#[derive(Debug)]
pub(crate) struct Breaker {
    cfg: BreakerConfig,
    consecutive: u32,
    open_until: Option<Instant>,
    backoff: Duration,
}

impl Breaker {
    pub(crate) fn new(cfg: BreakerConfig) -> Self {
        Self { cfg, consecutive: 0, open_until: None, backoff: cfg.backoff }
    }
    pub(crate) fn check(&self, now: Instant) -> Result<(), L4Error> {
        match self.open_until {
            Some(t) if now < t => Err(L4Error::CircuitOpen { failures: self.consecutive, remaining_ms: (t - now).as_millis() as u64 }),
            _ => Ok(()),
        }
    }
    pub(crate) fn success(&mut self) {
        self.consecutive = 0;
        self.open_until = None;
        self.backoff = self.cfg.backoff;
    }
    pub(crate) fn failure(&mut self, now: Instant) {
        self.consecutive += 1;
        if self.consecutive >= self.cfg.failures {
            self.open_until = Some(now + self.backoff);
            self.backoff = (self.backoff * 2).min(self.cfg.max_backoff);
        }
    }
}

/// Counters a caller can export.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct ClientStats {
    pub calls: u64,
    pub answers: u64,
    pub timeouts: u64,
    pub unavailable: u64,
    pub malformed: u64,
    pub refused: u64,
    pub short_circuited: u64,
}

pub struct L4Client {
    client: GrpcInferenceServiceClient<Channel>,
    pub model: String,
    breaker: Mutex<Breaker>,
    stats: Mutex<ClientStats>,
}

impl L4Client {
    /// A lazily connecting client for `url` (`http://HOST:PORT` or `grpc://HOST:PORT`) and `model`.
    /// Call it inside a Tokio runtime (the channel's connection task is spawned on it).
    pub fn new(url: &str, model: &str, breaker: BreakerConfig) -> Result<Self, L4Error> {
        let http = url.strip_prefix("grpc://").map(|r| format!("http://{r}")).unwrap_or_else(|| url.to_string());
        let ep = Endpoint::from_shared(http.clone())
            .map_err(|e| L4Error::Endpoint(url.into(), e.to_string()))?
            .connect_timeout(Duration::from_secs(2))
            .tcp_nodelay(true)
            // Room for a whole frame per stream without waiting for window updates.
            .initial_stream_window_size(4 << 20)
            .initial_connection_window_size(8 << 20);
        let client = GrpcInferenceServiceClient::new(ep.connect_lazy()).max_decoding_message_size(16 << 20).max_encoding_message_size(64 << 20);
        Ok(Self { client, model: model.into(), breaker: Mutex::new(Breaker::new(breaker)), stats: Mutex::new(ClientStats::default()) })
    }

    pub fn stats(&self) -> ClientStats {
        *self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn count(&self, f: impl FnOnce(&mut ClientStats)) {
        f(&mut self.stats.lock().unwrap_or_else(|p| p.into_inner()));
    }

    /// Runs `call` under the breaker and `deadline`, classifying failures.
    async fn guarded<T, F>(&self, deadline: Duration, call: F) -> Result<T, L4Error>
    where
        F: std::future::Future<Output = Result<T, tonic::Status>>,
    {
        self.breaker.lock().unwrap_or_else(|p| p.into_inner()).check(Instant::now()).inspect_err(|_| self.count(|s| s.short_circuited += 1))?;
        self.count(|s| s.calls += 1);
        let r = tokio::time::timeout(deadline, call).await;
        let now = Instant::now();
        let mut b = self.breaker.lock().unwrap_or_else(|p| p.into_inner());
        match r {
            Ok(Ok(v)) => {
                b.success();
                Ok(v)
            }
            Ok(Err(st)) => {
                use tonic::Code;
                // tonic reports its own client-side timeout as CANCELLED "Timeout expired".
                let timed_out = st.code() == Code::DeadlineExceeded || (st.code() == Code::Cancelled && st.message().contains("Timeout"));
                if timed_out {
                    b.failure(now);
                    self.count(|s| s.timeouts += 1);
                    return Err(L4Error::Deadline(deadline.as_millis() as u64));
                }
                match st.code() {
                    Code::Unavailable | Code::Unknown | Code::Internal | Code::ResourceExhausted | Code::Cancelled => {
                        b.failure(now);
                        self.count(|s| s.unavailable += 1);
                        Err(L4Error::Unavailable(st.message().to_string()))
                    }
                    _ => {
                        // The server is up and said no: not a reason to back off.
                        self.count(|s| s.refused += 1);
                        Err(L4Error::Refused(format!("{:?}: {}", st.code(), st.message())))
                    }
                }
            }
            Err(_) => {
                b.failure(now);
                self.count(|s| s.timeouts += 1);
                Err(L4Error::Deadline(deadline.as_millis() as u64))
            }
        }
    }

    pub async fn live(&self, deadline: Duration) -> Result<bool, L4Error> {
        let mut c = self.client.clone();
        self.guarded(deadline, async move { c.server_live(pb::ServerLiveRequest {}).await.map(|r| r.into_inner().live) }).await
    }

    pub async fn model_ready(&self, deadline: Duration) -> Result<bool, L4Error> {
        let mut c = self.client.clone();
        let name = self.model.clone();
        self.guarded(deadline, async move { c.model_ready(pb::ModelReadyRequest { name, version: String::new() }).await.map(|r| r.into_inner().ready) }).await
    }

    pub async fn metadata(&self, deadline: Duration) -> Result<pb::ModelMetadataResponse, L4Error> {
        let mut c = self.client.clone();
        let name = self.model.clone();
        self.guarded(deadline, async move { c.model_metadata(pb::ModelMetadataRequest { name, version: String::new() }).await.map(|r| r.into_inner()) }).await
    }

    /// Classifies one RGB8 image (`width × height × 3` bytes) as UINT8 `[1, H, W, 3]` input `image`;
    /// reads `label` (BYTES) or `class_id`, and `confidence`.
    pub async fn classify(&self, width: usize, height: usize, rgb: Vec<u8>, deadline: Duration) -> Result<Answer, L4Error> {
        let started = Instant::now();
        let req = pb::ModelInferRequest {
            model_name: self.model.clone(),
            inputs: vec![InferInputTensor {
                name: "image".into(),
                datatype: "UINT8".into(),
                shape: vec![1, height as i64, width as i64, 3],
                ..Default::default()
            }],
            raw_input_contents: vec![rgb],
            ..Default::default()
        };
        let mut c = self.client.clone();
        let mut grpc_req = tonic::Request::new(req);
        grpc_req.set_timeout(deadline);
        let resp = self.guarded(deadline, async move { c.model_infer(grpc_req).await.map(|r| r.into_inner()) }).await?;
        let parsed = parse_answer(&resp).inspect_err(|_| self.count(|s| s.malformed += 1))?;
        self.count(|s| s.answers += 1);
        Ok(Answer { latency: started.elapsed(), ..parsed })
    }
}

/// Reads the first element of `label`/`class_id` and `confidence`.
pub fn parse_answer(r: &pb::ModelInferResponse) -> Result<Answer, L4Error> {
    let conf = tensor::output(r, "confidence")?.f32s()?;
    let label = tensor::output(r, "label").ok().map(|o| o.strings()).transpose()?;
    let class_id = tensor::output(r, "class_id").ok().map(|o| o.i64s()).transpose()?;
    let confidence = *conf.first().ok_or_else(|| TensorError::Bad { name: "confidence".into(), reason: "empty".into() })?;
    if !(confidence.is_finite() && (0.0..=1.0).contains(&confidence)) {
        return Err(TensorError::Bad { name: "confidence".into(), reason: format!("{confidence} is not in [0, 1]") }.into());
    }
    let label = label.and_then(|l| l.into_iter().next());
    let class_id = class_id.and_then(|c| c.into_iter().next());
    if label.is_none() && class_id.is_none() {
        return Err(TensorError::Missing("label or class_id".into()).into());
    }
    Ok(Answer { label: label.unwrap_or_default(), class_id, confidence, latency: Duration::ZERO })
}

/// Where escalations go: a remote OIP v2 server, a vision-language model behind an
/// OpenAI-compatible endpoint, or a model in this process (the same model code `ati-l4` serves,
/// called with the same protocol messages, so both paths parse answers alike).
pub enum L4 {
    Remote(L4Client),
    Vlm(crate::vlm::VlmClient),
    Local { model: std::sync::Arc<dyn crate::server::Model>, stats: Mutex<ClientStats>, worker: LocalWorker },
}

type LocalJob = (pb::ModelInferRequest, tokio::sync::oneshot::Sender<Result<pb::ModelInferResponse, tonic::Status>>);

/// The thread an in-process L4 runs on: one, at the lowest CPU priority (nice 19 on Linux), so that
/// on a small machine the local loops (L1–L3) always win the CPU over advisory L4 work. Jobs whose
/// caller has given up (deadline passed) are skipped, not run.
pub struct LocalWorker {
    jobs: std::sync::mpsc::Sender<LocalJob>,
}

impl LocalWorker {
    fn spawn(model: std::sync::Arc<dyn crate::server::Model>) -> Result<Self, L4Error> {
        let (jobs, rx) = std::sync::mpsc::channel::<LocalJob>();
        std::thread::Builder::new()
            .name("ati-l4-local".into())
            .spawn(move || {
                lower_priority();
                for (req, reply) in rx {
                    if reply.is_closed() {
                        continue;
                    }
                    let _ = reply.send(model.infer(&req));
                }
            })
            .map_err(|e| L4Error::Unavailable(format!("cannot start the local L4 thread: {e}")))?;
        Ok(Self { jobs })
    }
}

/// Nice 19 for the calling thread (Linux priorities are per thread); elsewhere a no-op.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: setpriority on the calling thread (who = 0) has no memory-safety preconditions.
        let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) };
        if r != 0 {
            tracing::warn!(error = %std::io::Error::last_os_error(), "local L4 runs at normal priority");
        }
    }
}

impl L4 {
    /// An in-process L4 on its own low-priority thread.
    pub fn local(model: std::sync::Arc<dyn crate::server::Model>) -> Result<Self, L4Error> {
        let worker = LocalWorker::spawn(model.clone())?;
        Ok(L4::Local { model, stats: Mutex::new(ClientStats::default()), worker })
    }

    pub fn stats(&self) -> ClientStats {
        match self {
            L4::Remote(c) => c.stats(),
            L4::Vlm(c) => c.stats(),
            L4::Local { stats, .. } => *stats.lock().unwrap_or_else(|p| p.into_inner()),
        }
    }

    pub async fn classify(&self, width: usize, height: usize, rgb: Vec<u8>, deadline: Duration) -> Result<Answer, L4Error> {
        match self {
            L4::Remote(c) => c.classify(width, height, rgb, deadline).await,
            L4::Vlm(c) => c.classify(width, height, rgb, deadline).await,
            L4::Local { model, stats, worker } => {
                let count = |f: &dyn Fn(&mut ClientStats)| f(&mut stats.lock().unwrap_or_else(|p| p.into_inner()));
                count(&|s| s.calls += 1);
                let started = Instant::now();
                let req = pb::ModelInferRequest {
                    model_name: model.name().to_string(),
                    inputs: vec![InferInputTensor {
                        name: "image".into(),
                        datatype: "UINT8".into(),
                        shape: vec![1, height as i64, width as i64, 3],
                        ..Default::default()
                    }],
                    raw_input_contents: vec![rgb],
                    ..Default::default()
                };
                let (tx, rx) = tokio::sync::oneshot::channel();
                if worker.jobs.send((req, tx)).is_err() {
                    return Err(L4Error::Unavailable("the local L4 thread has stopped".into()));
                }
                let resp = match tokio::time::timeout(deadline, rx).await {
                    Err(_) => {
                        count(&|s| s.timeouts += 1);
                        return Err(L4Error::Deadline(deadline.as_millis() as u64));
                    }
                    Ok(Err(_)) => return Err(L4Error::Unavailable("the local L4 thread has stopped".into())),
                    Ok(Ok(Err(st))) => {
                        count(&|s| s.refused += 1);
                        return Err(L4Error::Refused(st.message().to_string()));
                    }
                    Ok(Ok(Ok(r))) => r,
                };
                let a = parse_answer(&resp).inspect_err(|_| count(&|s| s.malformed += 1))?;
                count(&|s| s.answers += 1);
                Ok(Answer { latency: started.elapsed(), ..a })
            }
        }
    }
}
