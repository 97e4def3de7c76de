//! The L4 path against MLServer: the daemon's own L4 client (`ati_l4::client::L4Client`, what
//! `[escalation] l4 = "grpc://…"` runs) sends the same photo to `ati-l4`'s service hosting
//! `imagenet-l4` and to MLServer hosting the same computation in Python
//! (`peers/mlserver/imagenet_tta.py`: the same ONNX file, the same six TTA views, onnxruntime at
//! the same thread count), alternating between them round by round:
//! - one request at a time (the daemon's case: an escalation is one frame), the round trip;
//! - eight closed-loop clients with each server's batching on (ati-l4: up to 8 requests, those
//!   already queued; MLServer: adaptive batching, up to 8 within 10 ms), images per second.
//!
//! The floor of each is the model alone, called in this process without a network.
//!
//! `ati-l4`'s service runs here on its own two-thread runtime, as the `ati-l4` binary runs it;
//! MLServer runs as `mlserver start` with `parallel_workers = 0` (its worker pool fails to start
//! with the uvloop it installs: "There is no current event loop in thread 'MainThread'").

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::{PeersError, Row};
use ati_camera::photo::Frame;
use ati_l4::client::{BreakerConfig, L4Client, image_request};
use ati_l4::server::{Batching, Model, Profile, Service};
use ati_l4_models::ImagenetL4;

use ati_runtime::histogram::quantile;

use super::control::{ControlOptions, Server, err, free_port};

/// ONNX Runtime threads on both servers (the `ati-l4` binary's default).
const THREADS: usize = 2;
/// Clients and batch size of the batched load point.
const CLIENTS: usize = 8;
/// MLServer's adaptive batching window.
const ML_BATCH_WINDOW_S: f64 = 0.010;
/// The photo sent (its native 535 × 426).
const PHOTO: &str = "data/scenes/squirrel_cls.jpg";
const DEADLINE: Duration = Duration::from_secs(60);

/// `ati-l4`'s service on its own runtime thread; stopped when dropped.
struct Host {
    addr: std::net::SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Host {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn host(model: Arc<ImagenetL4>) -> Result<Host, PeersError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("ati-l4".into())
        .spawn(move || {
            let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
                Ok(rt) => rt,
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            rt.block_on(async move {
                let svc = Service::new(vec![model], Profile::default(), 1)
                    .with_batching(Batching { max_batch: CLIENTS, max_delay: Duration::ZERO });
                let r = ati_l4::server::serve_on_loopback(svc).await;
                let ok = r.is_ok();
                let _ = tx.send(r);
                if ok {
                    let _ = stopped.await;
                }
            });
        })
        .map_err(err)?;
    let addr = rx.recv().map_err(err)?.map_err(|e| PeersError::Ati(format!("ati-l4 service: {e}")))?;
    Ok(Host { addr, stop: Some(stop), thread: Some(thread) })
}

/// MLServer with `imagenet-l4` (no batching) and `imagenet-l4-batched`, in `dir`.
fn start_mlserver(o: &ControlOptions, dir: &Path, grpc: u16, http: u16) -> Result<Server, PeersError> {
    let _ = std::fs::remove_dir_all(dir);
    let models = o.root.join("models/efficientnet-lite0");
    let code = o.root.join("daemon/bench/peers/mlserver/imagenet_tta.py");
    for (name, batch) in [("imagenet-l4", 0), ("imagenet-l4-batched", CLIENTS)] {
        let m = dir.join(name);
        std::fs::create_dir_all(&m).map_err(err)?;
        std::fs::copy(&code, m.join("imagenet_tta.py")).map_err(|e| err(format!("{}: {e}", code.display())))?;
        let settings = serde_json::json!({
            "name": name,
            "implementation": "imagenet_tta.ImagenetTta",
            "max_batch_size": batch,
            "max_batch_time": if batch > 0 { ML_BATCH_WINDOW_S } else { 0.0 },
            "parameters": {"version": "1", "extra": {
                "model": models.join("efficientnet_lite0.onnx"),
                "labels": models.join("imagenet_labels.txt"),
                "threads": THREADS,
            }},
        });
        std::fs::write(m.join("model-settings.json"), settings.to_string()).map_err(err)?;
    }
    let settings = serde_json::json!({"grpc_port": grpc, "http_port": http, "host": "127.0.0.1", "parallel_workers": 0,
        "metrics_endpoint": null});
    std::fs::write(dir.join("settings.json"), settings.to_string()).map_err(err)?;
    let log = std::fs::File::create(o.out.join("peers-mlserver.log")).map_err(err)?;
    // Absolute: the server starts in `dir`.
    let exe = std::path::absolute(o.python.with_file_name("mlserver")).map_err(err)?;
    let child = Command::new(&exe)
        .arg("start")
        .arg(dir)
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map_err(|e| PeersError::Python(format!("starting mlserver ({}): {e}", exe.display())))?;
    Ok(Server { child, what: "MLServer" })
}

/// Waits until `client`'s model is ready (MLServer loads for several seconds).
/// `log`: the server's log, named in the error.
async fn ready(client: &L4Client, server: &mut Server, within: Duration, log: &Path) -> Result<(), PeersError> {
    let t = Instant::now();
    loop {
        if let Ok(true) = client.model_ready(Duration::from_secs(2)).await {
            return Ok(());
        }
        if let Ok(Some(st)) = server.child.try_wait() {
            return Err(PeersError::Python(format!(
                "{} exited with {st} before it served; see {}",
                server.what,
                log.display()
            )));
        }
        if t.elapsed() > within {
            return Err(PeersError::Python(format!(
                "{}'s model `{}` was not ready within {within:?}; see {}",
                server.what,
                client.model,
                log.display()
            )));
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
}

/// Round trips (ms) and the answers' labels and confidences.
#[derive(Default)]
struct Trips {
    ms: Vec<f64>,
    answers: Vec<(String, f32)>,
    errors: Vec<String>,
    seconds: f64,
}

impl Trips {
    fn merge(&mut self, o: Trips) {
        self.ms.extend(o.ms);
        self.answers.extend(o.answers);
        self.errors.extend(o.errors);
        self.seconds += o.seconds;
    }
    fn ips(&self) -> f64 {
        self.answers.len() as f64 / self.seconds.max(1e-9)
    }
}

async fn one(client: &L4Client, photo: &Frame, t: &mut Trips) {
    let s = Instant::now();
    match client.classify(photo.width, photo.height, photo.rgb.clone(), DEADLINE).await {
        Ok(a) => {
            t.ms.push(s.elapsed().as_secs_f64() * 1e3);
            t.answers.push((a.label, a.confidence));
        }
        Err(e) => t.errors.push(e.to_string()),
    }
}

/// One request at a time for `seconds` (at least 3).
async fn sequential(client: &L4Client, photo: &Frame, seconds: f64) -> Trips {
    let mut t = Trips::default();
    let start = Instant::now();
    while t.ms.len() + t.errors.len() < 3 || start.elapsed().as_secs_f64() < seconds {
        one(client, photo, &mut t).await;
    }
    t.seconds = start.elapsed().as_secs_f64();
    t
}

/// [`CLIENTS`] closed-loop clients for `seconds` (each at least one request); the throughput
/// counts until the last answer.
async fn concurrent(client: &Arc<L4Client>, photo: &Arc<Frame>, seconds: f64) -> Trips {
    let start = Instant::now();
    let mut set = tokio::task::JoinSet::new();
    for _ in 0..CLIENTS {
        let (c, p) = (client.clone(), photo.clone());
        set.spawn(async move {
            let mut t = Trips::default();
            loop {
                one(&c, &p, &mut t).await;
                if start.elapsed().as_secs_f64() >= seconds {
                    break t;
                }
            }
        });
    }
    let mut all = Trips::default();
    while let Some(r) = set.join_next().await {
        match r {
            Ok(t) => all.merge(t),
            Err(e) => all.errors.push(e.to_string()),
        }
    }
    all.seconds = start.elapsed().as_secs_f64();
    all
}

/// The model alone, in this process: ms per single-image request, and images/s for a batch of
/// [`CLIENTS`] requests.
fn in_process(model: &ImagenetL4, photo: &Frame) -> Result<(f64, f64), PeersError> {
    let req = image_request(ImagenetL4::NAME, photo.width, photo.height, photo.rgb.clone());
    let mut ms = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        model.infer(&req).map_err(|s| PeersError::Ati(format!("imagenet-l4: {}", s.message())))?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let batch = vec![req; CLIENTS];
    let t = Instant::now();
    for a in model.infer_batch(&batch) {
        a.map_err(|s| PeersError::Ati(format!("imagenet-l4 batch: {}", s.message())))?;
    }
    Ok((quantile(&ms, 0.5), CLIENTS as f64 / t.elapsed().as_secs_f64()))
}

fn labels(t: &Trips) -> String {
    let mut seen: Vec<(&str, usize)> = Vec::new();
    for (l, _) in &t.answers {
        match seen.iter_mut().find(|(s, _)| s == l) {
            Some(e) => e.1 += 1,
            None => seen.push((l, 1)),
        }
    }
    seen.iter().map(|(l, n)| format!("{n}× “{}”", l.split(',').next().unwrap_or(l))).collect::<Vec<_>>().join(", ")
}

fn confidence(t: &Trips) -> f64 {
    quantile(&t.answers.iter().map(|a| f64::from(a.1)).collect::<Vec<_>>(), 0.5)
}

/// The L4 rows: the round trip one request at a time, and the batched throughput.
pub async fn run(o: &ControlOptions) -> Result<Vec<Row>, PeersError> {
    let photo = Frame::load(&o.root.join(PHOTO)).map_err(|e| PeersError::Ati(format!("{PHOTO}: {e}")))?;
    let model = Arc::new(
        ImagenetL4::load(&o.root.join("models/efficientnet-lite0"), THREADS)
            .map_err(|e| PeersError::Ati(format!("imagenet-l4: {e}")))?,
    );
    let (grpc, http) = (free_port()?, free_port()?);
    let mut ml = start_mlserver(o, &o.out.join("peers-inputs/mlserver"), grpc, http)?;
    let ati_host = host(model.clone())?;
    let breaker = BreakerConfig { failures: u32::MAX, ..BreakerConfig::default() };
    let client = |url: &str, m: &str| L4Client::new(url, m, breaker).map_err(|e| PeersError::Ati(e.to_string()));
    let ati = Arc::new(client(&format!("grpc://{}", ati_host.addr), ImagenetL4::NAME)?);
    let ml_one = client(&format!("grpc://127.0.0.1:{grpc}"), "imagenet-l4")?;
    let ml_batched = Arc::new(client(&format!("grpc://127.0.0.1:{grpc}"), "imagenet-l4-batched")?);
    let log = o.out.join("peers-mlserver.log");
    ready(&ml_one, &mut ml, Duration::from_secs(180), &log).await?;
    ready(&ml_batched, &mut ml, Duration::from_secs(60), &log).await?;
    let photo = Arc::new(photo);
    // Warm-up: each path's first calls (sessions, connections, allocator).
    let _ = sequential(&ati, &photo, 0.0).await;
    let _ = sequential(&ml_one, &photo, 0.0).await;
    let _ = concurrent(&ati, &photo, 0.0).await;
    let _ = concurrent(&ml_batched, &photo, 0.0).await;

    let (mut a1, mut m1, mut a8, mut m8) = (Trips::default(), Trips::default(), Trips::default(), Trips::default());
    let (mut floor_ms, mut floor_ips) = (Vec::new(), Vec::new());
    for _ in 0..o.rounds.max(1) {
        let (f1, f8) = tokio::task::block_in_place(|| in_process(&model, &photo))?;
        floor_ms.push(f1);
        floor_ips.push(f8);
        a1.merge(sequential(&ati, &photo, o.seconds).await);
        m1.merge(sequential(&ml_one, &photo, o.seconds).await);
        a8.merge(concurrent(&ati, &photo, 2.0 * o.seconds).await);
        m8.merge(concurrent(&ml_batched, &photo, 2.0 * o.seconds).await);
    }
    let ml_alive = ml.child.try_wait().ok().flatten().is_none();
    drop(ml);
    drop(ati_host);
    if !ml_alive {
        return Err(PeersError::Python("MLServer exited during the load; see target/bench/peers-mlserver.log".into()));
    }
    let errors = |t: &Trips| {
        if t.errors.is_empty() {
            "no errors".to_string()
        } else {
            format!("{} errors (first: {})", t.errors.len(), t.errors[0])
        }
    };
    let peer = format!(
        "MLServer, a custom MLModel (onnxruntime, {THREADS} threads, the same TTA; peers/mlserver/imagenet_tta.py)"
    );
    let same = !a1.answers.is_empty()
        && a1
            .answers
            .iter()
            .chain(&m1.answers)
            .chain(&a8.answers)
            .chain(&m8.answers)
            .all(|(l, _)| *l == a1.answers[0].0);

    let mut r = Row::new(
        "L4",
        &format!("ModelInfer round trip, one request at a time ({}×{} photo, 6 views)", photo.width, photo.height),
        "ms",
    );
    r.ati = quantile(&a1.ms, 0.5);
    r.ati_p10 = quantile(&a1.ms, 0.1);
    r.ati_p90 = quantile(&a1.ms, 0.9);
    let r = r
        .peer(&peer, Some(quantile(&m1.ms, 0.5)))
        .bound(quantile(&floor_ms, 0.5), "the model alone in this process (no network)");
    let mut rows = vec![
        r.outputs(format!(
            "{} answers, ATI {}, MLServer {}; median confidence ATI {:.4}, MLServer {:.4}; {}; ATI {}, MLServer {}",
            a1.answers.len() + m1.answers.len(),
            labels(&a1),
            labels(&m1),
            confidence(&a1),
            confidence(&m1),
            if same { "the same label everywhere" } else { "LABELS DIFFER" },
            errors(&a1),
            errors(&m1)
        ))
        .note(
            "Both through the daemon's L4 client (`L4Client::classify`, UINT8 [1,H,W,3] as raw_input_contents over \
                gRPC). ati-l4's service (batching on, a lone request never waits) on a two-thread runtime in this \
                process, as the `ati-l4` binary runs it; MLServer's model without adaptive batching.",
        ),
    ];
    let mut r =
        Row::new("L4", &format!("ModelInfer throughput, {CLIENTS} closed-loop clients, server batching"), "images/s");
    r.ati = a8.ips();
    let r = r
        .peer(&peer, Some(m8.ips()))
        .bound(quantile(&floor_ips, 0.5), "the model alone on a batch of 8 in this process");
    rows.push(
        r.outputs(format!(
            "{} images ATI, {} MLServer; ATI {}, MLServer {}",
            a8.answers.len(),
            m8.answers.len(),
            errors(&a8),
            errors(&m8)
        ))
        .note(format!(
            "Images per second until the last answer. ati-l4: up to {CLIENTS} requests per batch, those \
                queued while the previous batch ran; MLServer: adaptive batching, max_batch_size {CLIENTS}, \
                max_batch_time {:.0} ms. Both run the batch's 6 × N views in one onnxruntime call.",
            ML_BATCH_WINDOW_S * 1e3
        )),
    );
    Ok(rows)
}
