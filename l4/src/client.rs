//! The daemon's L4 client over OIP v2. Every call has a deadline (from the escalation budget); a
//! circuit breaker opens after consecutive failures and fails fast until its back-off has passed,
//! so a dead server costs the loop nothing. Garbage answers are errors, never panics.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ati_core::Clock;
use ati_proto::inference as pb;
use ati_proto::inference::grpc_inference_service_client::GrpcInferenceServiceClient;
use pb::model_infer_request::InferInputTensor;
use tonic::transport::{Channel, Endpoint};

pub use crate::answer::{Answer, ClientStats, L4Error};
pub use crate::breaker::{Breaker, BreakerConfig};
use crate::escalator::{Asked, ImageL4};
use crate::tensor::{self, TensorError};

pub struct L4Client {
    client: GrpcInferenceServiceClient<Channel>,
    url: String,
    pub model: String,
    breaker: Breaker,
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
        let client = GrpcInferenceServiceClient::new(ep.connect_lazy())
            .max_decoding_message_size(16 << 20)
            .max_encoding_message_size(64 << 20);
        Ok(Self {
            client,
            url: url.into(),
            model: model.into(),
            breaker: Breaker::new(breaker),
            stats: Mutex::new(ClientStats::default()),
        })
    }

    /// Puts the breaker on `clock` (the daemon's injected clock) instead of the wall clock.
    pub fn with_clock(mut self, clock: Arc<dyn Clock>) -> Self {
        self.breaker = Breaker::on(self.breaker.config(), clock);
        self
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
        self.breaker.check().inspect_err(|_| self.count(|s| s.short_circuited += 1))?;
        self.count(|s| s.calls += 1);
        let r = match tokio::time::timeout(deadline, call).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(st)) => {
                use tonic::Code;
                // tonic reports its own client-side timeout as CANCELLED "Timeout expired".
                let timed_out = st.code() == Code::DeadlineExceeded
                    || (st.code() == Code::Cancelled && st.message().contains("Timeout"));
                Err(match st.code() {
                    _ if timed_out => L4Error::Deadline(deadline.as_millis() as u64),
                    Code::Unavailable | Code::Unknown | Code::Internal | Code::ResourceExhausted | Code::Cancelled => {
                        L4Error::Unavailable(st.message().to_string())
                    }
                    // The server is up and said no: not a reason to back off.
                    _ => L4Error::Refused(format!("{:?}: {}", st.code(), st.message())),
                })
            }
            Err(_) => Err(L4Error::Deadline(deadline.as_millis() as u64)),
        };
        self.breaker.record(&r);
        if r.is_err() {
            self.count(|s| s.count(&r));
        }
        r
    }

    pub async fn live(&self, deadline: Duration) -> Result<bool, L4Error> {
        let mut c = self.client.clone();
        self.guarded(
            deadline,
            async move { c.server_live(pb::ServerLiveRequest {}).await.map(|r| r.into_inner().live) },
        )
        .await
    }

    pub async fn model_ready(&self, deadline: Duration) -> Result<bool, L4Error> {
        let mut c = self.client.clone();
        let name = self.model.clone();
        self.guarded(deadline, async move {
            c.model_ready(pb::ModelReadyRequest { name, version: String::new() }).await.map(|r| r.into_inner().ready)
        })
        .await
    }

    pub async fn metadata(&self, deadline: Duration) -> Result<pb::ModelMetadataResponse, L4Error> {
        let mut c = self.client.clone();
        let name = self.model.clone();
        self.guarded(deadline, async move {
            c.model_metadata(pb::ModelMetadataRequest { name, version: String::new() }).await.map(|r| r.into_inner())
        })
        .await
    }

    /// Classifies one RGB8 image (`width × height × 3` bytes) as UINT8 `[1, H, W, 3]` input `image`;
    /// reads `label` (BYTES) or `class_id`, and `confidence`.
    pub async fn classify(
        &self,
        width: usize,
        height: usize,
        rgb: Vec<u8>,
        deadline: Duration,
    ) -> Result<Answer, L4Error> {
        let started = Instant::now();
        let mut c = self.client.clone();
        let mut grpc_req = tonic::Request::new(image_request(&self.model, width, height, rgb));
        grpc_req.set_timeout(deadline);
        let resp = self.guarded(deadline, async move { c.model_infer(grpc_req).await.map(|r| r.into_inner()) }).await?;
        let parsed = parse_answer(&resp);
        self.count(|s| s.count(&parsed));
        Ok(Answer { latency: started.elapsed(), ..parsed? })
    }
}

impl ImageL4 for L4Client {
    fn describe(&self) -> String {
        format!("oip {} model {}", self.url, self.model)
    }

    fn classify_rgb(&self, width: usize, height: usize, rgb: Vec<u8>, deadline: Duration) -> Asked<'_> {
        Box::pin(self.classify(width, height, rgb, deadline))
    }

    fn stats(&self) -> ClientStats {
        L4Client::stats(self)
    }
}

/// The OIP request for one RGB8 image: UINT8 `[1, H, W, 3]` input `image`.
pub fn image_request(model: &str, width: usize, height: usize, rgb: Vec<u8>) -> pb::ModelInferRequest {
    pb::ModelInferRequest {
        model_name: model.to_string(),
        inputs: vec![InferInputTensor {
            name: "image".into(),
            datatype: "UINT8".into(),
            shape: vec![1, height as i64, width as i64, 3],
            ..Default::default()
        }],
        raw_input_contents: vec![rgb],
        ..Default::default()
    }
}

/// Reads the first element of `label`/`class_id` and `confidence`.
pub fn parse_answer(r: &pb::ModelInferResponse) -> Result<Answer, L4Error> {
    let conf = tensor::output(r, "confidence")?.f32s()?;
    let label = tensor::output(r, "label").ok().map(|o| o.strings()).transpose()?;
    let class_id = tensor::output(r, "class_id").ok().map(|o| o.i64s()).transpose()?;
    let confidence =
        *conf.first().ok_or_else(|| TensorError::Bad { name: "confidence".into(), reason: "empty".into() })?;
    if !(confidence.is_finite() && (0.0..=1.0).contains(&confidence)) {
        return Err(
            TensorError::Bad { name: "confidence".into(), reason: format!("{confidence} is not in [0, 1]") }.into()
        );
    }
    let label = label.and_then(|l| l.into_iter().next());
    let class_id = class_id.and_then(|c| c.into_iter().next());
    if label.is_none() && class_id.is_none() {
        return Err(TensorError::Missing("label or class_id".into()).into());
    }
    Ok(Answer { label: label.unwrap_or_default(), class_id, confidence, latency: Duration::ZERO })
}
