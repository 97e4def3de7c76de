//! `atid load`: a bounded load against a running `atid serve` on this machine, after watching it
//! idle; prints a Markdown report (`--json`: JSON).

use anyhow::Result;

#[derive(clap::Args)]
pub struct LoadArgs {
    /// The daemon's gRPC address (loopback only).
    #[arg(long, default_value = "127.0.0.1:50051")]
    grpc: std::net::SocketAddr,
    /// The daemon's HTTP address (loopback only).
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: std::net::SocketAddr,
    /// Bearer token, if the daemon's reads need one (`ATI_TOKEN`).
    #[arg(long, env = "ATI_TOKEN", default_value = "")]
    token: String,
    /// The daemon's pid, to sample its memory and descriptors.
    #[arg(long)]
    pid: Option<u32>,
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Idle seconds watched before the load.
    #[arg(long, default_value_t = 20.0)]
    baseline_seconds: f64,
    /// Closed-loop Decide callers.
    #[arg(long, default_value_t = 32)]
    callers: usize,
    /// gRPC connections the callers, streams and subscribers share.
    #[arg(long, default_value_t = 4)]
    connections: usize,
    #[arg(long, default_value_t = 16)]
    streams: usize,
    #[arg(long, default_value_t = 100.0)]
    stream_hz: f64,
    #[arg(long, default_value_t = 8)]
    subscribers: usize,
    /// Dashboard pollers (what an open page asks: the live cards, the camera frame, table, QV, /metrics).
    #[arg(long, default_value_t = 4)]
    pollers: usize,
    #[arg(long, default_value_t = 5.0)]
    poll_hz: f64,
    #[arg(long)]
    json: bool,
}

pub async fn run(a: LoadArgs) -> Result<()> {
    let LoadArgs {
        grpc,
        http,
        token,
        pid,
        seconds,
        baseline_seconds,
        callers,
        connections,
        streams,
        stream_hz,
        subscribers,
        pollers,
        poll_hz,
        json,
    } = a;
    let spec = atid::load::LoadSpec {
        grpc,
        http,
        token,
        pid,
        seconds,
        baseline_seconds,
        callers,
        connections,
        streams,
        stream_hz,
        subscribers,
        pollers,
        poll_hz,
    };
    let r = atid::load::run(&spec).await?;
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", r.markdown(&spec));
    }
    Ok(())
}
