//! `ati-l4`'s inference service: models behind OIP v2's `GRPCInferenceService`, with a latency and
//! loss profile applied to every ModelInfer (for experiments on routing under a varying network).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use ati_core::rng::Rng;
use ati_proto::inference as pb;
use ati_proto::inference::grpc_inference_service_server::GrpcInferenceService;
use pb::model_infer_response::InferOutputTensor;
use pb::model_metadata_response::TensorMetadata;
use tonic::{Request, Response, Status};

/// One hosted model.
pub trait Model: Send + Sync + 'static {
    fn name(&self) -> &str;
    fn metadata(&self) -> pb::ModelMetadataResponse;
    fn infer(&self, r: &pb::ModelInferRequest) -> Result<pb::ModelInferResponse, Status>;
    /// Several requests at once (the server's batcher calls this); one answer per request, in
    /// order. The default runs them one by one; a model that batches better overrides it.
    fn infer_batch(&self, rs: &[pb::ModelInferRequest]) -> Vec<Result<pb::ModelInferResponse, Status>> {
        rs.iter().map(|r| self.infer(r)).collect()
    }
}

/// Cross-request batching: concurrent ModelInfer calls for one model are queued and run
/// together — up to `max_batch` requests: those queued while the previous batch ran
/// (`max_delay` zero), or those arriving within `max_delay` of the first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Batching {
    pub max_batch: usize,
    pub max_delay: Duration,
}

impl Batching {
    /// No batching: each request runs alone, at once.
    pub const OFF: Batching = Batching { max_batch: 1, max_delay: Duration::ZERO };
}

type Job = (pb::ModelInferRequest, tokio::sync::oneshot::Sender<Result<pb::ModelInferResponse, Status>>);

/// The queue in front of one model, drained by a batching task.
struct Queue {
    tx: tokio::sync::mpsc::Sender<Job>,
}

impl Queue {
    fn start(model: Arc<dyn Model>, b: Batching, stats: Arc<Mutex<BatchStats>>) -> Self {
        let (tx, mut rx) = tokio::sync::mpsc::channel::<Job>(1024);
        tokio::spawn(async move {
            while let Some(first) = rx.recv().await {
                let mut jobs = vec![first];
                let until = tokio::time::Instant::now() + b.max_delay;
                while jobs.len() < b.max_batch {
                    // With no delay, take what is already queued (requests that arrived while the
                    // previous batch ran): a lone request never waits.
                    let next = if b.max_delay.is_zero() {
                        rx.try_recv().ok()
                    } else {
                        tokio::time::timeout_at(until, rx.recv()).await.ok().flatten()
                    };
                    match next {
                        Some(j) => jobs.push(j),
                        None => break,
                    }
                }
                let (reqs, replies): (Vec<_>, Vec<_>) = jobs.into_iter().unzip();
                {
                    let mut s = stats.lock().unwrap_or_else(|p| p.into_inner());
                    s.batches += 1;
                    s.requests += reqs.len() as u64;
                    s.largest = s.largest.max(reqs.len());
                }
                let m = model.clone();
                let n = reqs.len();
                let answers = tokio::task::spawn_blocking(move || m.infer_batch(&reqs))
                    .await
                    .unwrap_or_else(|e| (0..n).map(|_| Err(Status::internal(e.to_string()))).collect());
                for (tx, a) in replies.into_iter().zip(answers) {
                    let _ = tx.send(a);
                }
            }
        });
        Self { tx }
    }
}

/// What the batchers did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BatchStats {
    pub batches: u64,
    pub requests: u64,
    pub largest: usize,
}

/// Added latency and loss per ModelInfer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Profile {
    pub latency: Duration,
    /// Uniform jitter added on top, up to this.
    pub jitter: Duration,
    /// Probability that a request gets UNAVAILABLE instead of an answer.
    pub loss: f64,
}

pub struct Service {
    models: Vec<Arc<dyn Model>>,
    profile: Profile,
    rng: Mutex<Rng>,
    queues: Vec<Queue>,
    batch_stats: Arc<Mutex<BatchStats>>,
}

impl Service {
    pub fn new(models: Vec<Arc<dyn Model>>, profile: Profile, seed: u64) -> Self {
        Self { models, profile, rng: Mutex::new(Rng::seed(seed)), queues: Vec::new(), batch_stats: Arc::default() }
    }

    /// Batches concurrent requests per model (call inside a Tokio runtime: the batchers are tasks).
    pub fn with_batching(mut self, b: Batching) -> Self {
        if b.max_batch > 1 {
            self.queues = self.models.iter().map(|m| Queue::start(m.clone(), b, self.batch_stats.clone())).collect();
        }
        self
    }

    pub fn batch_stats(&self) -> Arc<Mutex<BatchStats>> {
        self.batch_stats.clone()
    }

    fn model(&self, name: &str) -> Result<&Arc<dyn Model>, Status> {
        self.models.iter().find(|m| m.name() == name).ok_or_else(|| {
            let have: Vec<&str> = self.models.iter().map(|m| m.name()).collect();
            Status::not_found(format!("no model `{name}` (have: {})", have.join(", ")))
        })
    }
}

#[tonic::async_trait]
impl GrpcInferenceService for Service {
    async fn server_live(&self, _: Request<pb::ServerLiveRequest>) -> Result<Response<pb::ServerLiveResponse>, Status> {
        Ok(Response::new(pb::ServerLiveResponse { live: true }))
    }

    async fn server_ready(
        &self,
        _: Request<pb::ServerReadyRequest>,
    ) -> Result<Response<pb::ServerReadyResponse>, Status> {
        Ok(Response::new(pb::ServerReadyResponse { ready: !self.models.is_empty() }))
    }

    async fn model_ready(&self, r: Request<pb::ModelReadyRequest>) -> Result<Response<pb::ModelReadyResponse>, Status> {
        Ok(Response::new(pb::ModelReadyResponse { ready: self.model(&r.get_ref().name).is_ok() }))
    }

    async fn server_metadata(
        &self,
        _: Request<pb::ServerMetadataRequest>,
    ) -> Result<Response<pb::ServerMetadataResponse>, Status> {
        Ok(Response::new(pb::ServerMetadataResponse {
            name: "ati-l4".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            extensions: Vec::new(),
        }))
    }

    async fn model_metadata(
        &self,
        r: Request<pb::ModelMetadataRequest>,
    ) -> Result<Response<pb::ModelMetadataResponse>, Status> {
        Ok(Response::new(self.model(&r.get_ref().name)?.metadata()))
    }

    async fn model_infer(&self, r: Request<pb::ModelInferRequest>) -> Result<Response<pb::ModelInferResponse>, Status> {
        let (extra, lost) = {
            let mut rng = self.rng.lock().unwrap_or_else(|p| p.into_inner());
            let j = self.profile.jitter.mul_f64(rng.f64());
            (self.profile.latency + j, rng.f64() < self.profile.loss)
        };
        if !extra.is_zero() {
            tokio::time::sleep(extra).await;
        }
        if lost {
            return Err(Status::unavailable("dropped by the loss profile"));
        }
        let req = r.into_inner();
        let m = self.model(&req.model_name)?.clone();
        if let Some(q) = self.models.iter().position(|x| Arc::ptr_eq(x, &m)).and_then(|i| self.queues.get(i)) {
            let (tx, rx) = tokio::sync::oneshot::channel();
            q.tx.send((req, tx)).await.map_err(|_| Status::unavailable("the batcher stopped"))?;
            return rx.await.map_err(|_| Status::internal("the batcher dropped the request"))?.map(Response::new);
        }
        // Inference is CPU-bound: off the async workers.
        let resp =
            tokio::task::spawn_blocking(move || m.infer(&req)).await.map_err(|e| Status::internal(e.to_string()))??;
        Ok(Response::new(resp))
    }
}

/// Serves `svc` on an OS-chosen loopback port in a task of the current runtime; returns the
/// address (tests, benches, and in-process experiments).
pub async fn serve_on_loopback(svc: Service) -> std::io::Result<std::net::SocketAddr> {
    use ati_proto::inference::grpc_inference_service_server::GrpcInferenceServiceServer;
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = l.local_addr()?;
    tokio::spawn(async move {
        let r = tonic::transport::Server::builder()
            .initial_stream_window_size(4 << 20)
            .initial_connection_window_size(8 << 20)
            .add_service(GrpcInferenceServiceServer::new(svc))
            .serve_with_incoming(tonic::transport::server::TcpIncoming::from(l).with_nodelay(Some(true)))
            .await;
        if let Err(e) = r {
            tracing::warn!(error = %e, "L4 server stopped");
        }
    });
    Ok(addr)
}

/// Metadata of one tensor (for a model's `metadata()`).
pub fn tensor_metadata(name: &str, datatype: &str, shape: &[i64]) -> TensorMetadata {
    TensorMetadata { name: name.into(), datatype: datatype.into(), shape: shape.to_vec() }
}

/// An output tensor's header (its contents go in `raw_output_contents`, in the same order).
pub fn output(name: &str, datatype: &str, shape: &[i64]) -> InferOutputTensor {
    InferOutputTensor { name: name.into(), datatype: datatype.into(), shape: shape.to_vec(), ..Default::default() }
}
