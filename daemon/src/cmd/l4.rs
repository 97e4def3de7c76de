//! `atid l4 probe`: an L4 server over the Open Inference Protocol (v2), end to end.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use ati_l4::client::{BreakerConfig, L4Client};

#[derive(clap::Subcommand)]
pub enum L4Op {
    /// ServerLive, ModelReady, ModelMetadata, then ModelInfer on an image; prints JSON.
    Probe {
        /// `grpc://HOST:PORT` (or `http://HOST:PORT`).
        #[arg(long)]
        url: String,
        #[arg(long, default_value = "imagenet-l4")]
        model: String,
        /// A PNG or JPEG to classify.
        #[arg(long)]
        image: PathBuf,
        /// Deadline per call, ms.
        #[arg(long, default_value_t = 5000)]
        deadline_ms: u64,
    },
}

pub async fn run(op: L4Op) -> Result<()> {
    let L4Op::Probe { url, model, image, deadline_ms } = op;
    let frame = ati_camera::photo::Frame::load(&image)?;
    let c = L4Client::new(&url, &model, BreakerConfig::default())?;
    let d = Duration::from_millis(deadline_ms);
    let live = c.live(d).await?;
    let ready = c.model_ready(d).await?;
    let md = c.metadata(d).await?;
    let a = c.classify(frame.width, frame.height, frame.rgb, d).await?;
    let inputs: Vec<_> = md
        .inputs
        .iter()
        .map(|t| serde_json::json!({"name": t.name, "datatype": t.datatype, "shape": t.shape}))
        .collect();
    println!(
        "{}",
        serde_json::json!({
            "live": live, "ready": ready, "model": md.name, "platform": md.platform, "inputs": inputs,
            "label": a.label, "class_id": a.class_id, "confidence": a.confidence,
                "latency_ms": a.latency.as_secs_f64() * 1e3,
        })
    );
    Ok(())
}
