//! `ati-l4`: a reference Open Inference Protocol (KServe v2) gRPC server hosting ATI's
//! higher-capacity classifier as model `imagenet-l4`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use ati_l4::server::{Batching, Model, Profile, Service};
use ati_l4_models::ImagenetL4;
use ati_proto::inference::grpc_inference_service_server::GrpcInferenceServiceServer;
use clap::Parser;

#[derive(Parser)]
#[command(
    name = "ati-l4",
    version,
    about = "Reference OIP v2 server: model `imagenet-l4` (UINT8 [N,H,W,3] RGB → label, class_id, confidence)"
)]
struct Args {
    /// Listen address (port 0: the OS picks; the chosen one is printed).
    #[arg(long, default_value = "127.0.0.1:8001")]
    grpc: SocketAddr,
    /// Folder with efficientnet_lite0.onnx and imagenet_labels.txt (default: the shipped model).
    #[arg(long)]
    models: Option<PathBuf>,
    /// ONNX Runtime threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Added latency per ModelInfer, ms.
    #[arg(long, default_value_t = 0.0)]
    latency_ms: f64,
    /// Uniform jitter on top of the latency, up to this, ms.
    #[arg(long, default_value_t = 0.0)]
    jitter_ms: f64,
    /// Probability of answering UNAVAILABLE instead.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Most concurrent requests run as one batch (1: no batching).
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// How long a batch waits for more requests after its first, ms (0: it takes only those
    /// already queued, so a lone request never waits).
    #[arg(long, default_value_t = 0.0)]
    batch_delay_ms: f64,
}

fn ms(v: f64, what: &str) -> Result<Duration> {
    anyhow::ensure!(v.is_finite() && v >= 0.0, "--{what} must be >= 0, got {v}");
    Ok(Duration::from_secs_f64(v / 1e3))
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let a = Args::parse();
    anyhow::ensure!((0.0..=1.0).contains(&a.loss), "--loss must be in [0, 1], got {}", a.loss);
    let dir = a.models.clone().unwrap_or_else(|| {
        let here = PathBuf::from("models/efficientnet-lite0");
        if here.exists() {
            here
        } else {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/efficientnet-lite0"))
        }
    });
    let model = ImagenetL4::load(&dir, a.threads).with_context(|| format!("loading {}", dir.display()))?;
    let models: Vec<Arc<dyn Model>> = vec![Arc::new(model)];
    let profile =
        Profile { latency: ms(a.latency_ms, "latency-ms")?, jitter: ms(a.jitter_ms, "jitter-ms")?, loss: a.loss };
    anyhow::ensure!(a.batch >= 1, "--batch must be at least 1");
    let svc = Service::new(models, profile, a.seed)
        .with_batching(Batching { max_batch: a.batch, max_delay: ms(a.batch_delay_ms, "batch-delay-ms")? });
    let listener = tokio::net::TcpListener::bind(a.grpc).await.with_context(|| format!("binding {}", a.grpc))?;
    let local = listener.local_addr()?;
    println!("ati-l4 listening grpc={local} model={}", ImagenetL4::NAME);
    let incoming = tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
    tonic::transport::Server::builder()
        .initial_stream_window_size(4 << 20)
        .initial_connection_window_size(8 << 20)
        .add_service(GrpcInferenceServiceServer::new(svc).max_decoding_message_size(64 << 20))
        .serve_with_incoming_shutdown(incoming, async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await?;
    Ok(())
}
