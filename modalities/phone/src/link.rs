//! The phone link: one thread with its own small runtime that keeps a bridge session to the
//! agent alive (find the device, start the agent if its socket is not there, hello, stream),
//! reconnecting with backoff. The loop never waits on it: it reads the latest readings and frame
//! from [`Shared`] and leaves the setting it wants in a watch channel.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::io::AsyncWriteExt;
use tokio::sync::watch;

use crate::adb::{AdbError, AdbServer, ShellEvent};
use crate::bridge::{self, Applied, Body, BridgeError, Camera, Control, Decoder, Frame};

/// Where the agent jar goes on the phone.
pub const REMOTE_JAR: &str = "/data/local/tmp/ati-agent.jar";
/// The agent's main class.
pub const AGENT_CLASS: &str = "org.ati.agent.Agent";

#[derive(Debug, Clone)]
pub struct LinkConfig {
    pub server: String,
    pub serial: String,
    pub connect: String,
    pub socket: String,
    pub agent: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Adb(#[from] AdbError),
    #[error("bridge: {0}")]
    Bridge(#[from] BridgeError),
    #[error("{0}")]
    Device(String),
}

/// The exposure and ISO the loop wants applied, or the phone's own auto exposure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wanted {
    pub exposure_ns: i64,
    pub iso: i32,
    /// The phone's AE (`CONTROL_AE_MODE_ON`) instead: exposure and ISO are not sent (the AE
    /// baseline of `atid bench laps --camera adb`).
    pub ae: bool,
}

impl Wanted {
    /// The control that asks for it.
    pub fn control(self, id: u64) -> Control {
        if self.ae {
            Control { id, ae: Some(true), ..Control::default() }
        } else {
            Control {
                id,
                exposure_ns: Some(self.exposure_ns),
                iso: Some(self.iso),
                ae: Some(false),
                ..Control::default()
            }
        }
    }
}

/// `want` within the ranges the camera reported (a sub-range of L1's envelope stays inside it);
/// a range the camera left empty or inverted is not applied.
pub fn narrow(want: Wanted, c: &Camera) -> Wanted {
    let mut w = want;
    if c.exposure_min_ns > 0 && c.exposure_min_ns <= c.exposure_max_ns {
        w.exposure_ns = w.exposure_ns.clamp(c.exposure_min_ns, c.exposure_max_ns);
    }
    if c.iso_min > 0 && c.iso_min <= c.iso_max {
        w.iso = w.iso.clamp(c.iso_min, c.iso_max);
    }
    w
}

/// The phone's latest readings.
#[derive(Debug, Clone, Copy, Default)]
pub struct Readings {
    /// |a − gravity|, gravity isolated by a low-pass filter (α = 0.8, as in Android's
    /// "motion sensors" guide), m/s².
    pub acc: Option<f64>,
    pub gyro: Option<f64>,
    pub lux: Option<f64>,
    pub at: Option<Instant>,
    /// The latest 3-axis sample: [t s, ωx, ωy, ωz, ax, ay, az] (the bus's `imu_sample` layout).
    pub imu: Option<[f64; 7]>,
}

/// What the link and the loop share. Locks are held only to copy values.
pub struct Shared {
    /// The time base of the published IMU samples (one for every session, so they keep rising).
    pub epoch: Instant,
    pub readings: Mutex<Readings>,
    pub frame: Mutex<Option<Frame>>,
    /// Frames replaced before the loop took them.
    pub dropped: AtomicU64,
    pub frames: AtomicU64,
    pub connected: AtomicBool,
    pub sessions: AtomicU64,
    /// The camera the agent opened (its ranges refine L1's envelope).
    pub camera: Mutex<Option<Camera>>,
    /// Settings-to-frame latency: from sending a control to the first frame that applied it.
    pub round_trip: ati_runtime::Histogram,
    /// The capture result of the last frame the loop measured (what the phone applied).
    pub applied: Mutex<Option<Applied>>,
}

impl ati_runtime::Gauges for Shared {
    fn read(&self) -> Vec<ati_runtime::Gauge> {
        use ati_runtime::Gauge;
        let g = |name, counter, help, value| Gauge { name, counter, help, value };
        let mut v = vec![
            g(
                "phone_connected",
                false,
                "1 while a bridge session to the phone's agent is up.",
                f64::from(u8::from(self.connected.load(Ordering::Relaxed))),
            ),
            g(
                "phone_sessions_total",
                true,
                "Bridge sessions opened (each reconnect is one more).",
                self.sessions.load(Ordering::Relaxed) as f64,
            ),
            g(
                "phone_frames_total",
                true,
                "Frames received from the phone.",
                self.frames.load(Ordering::Relaxed) as f64,
            ),
        ];
        if let Some(a) = *lock(&self.applied) {
            v.push(g(
                ati_runtime::gauge::APPLIED_EXPOSURE_SECONDS,
                false,
                "Exposure time of the last measured frame, from its capture result.",
                a.exposure_ns as f64 * 1e-9,
            ));
            v.push(g(
                ati_runtime::gauge::APPLIED_ISO,
                false,
                "Sensitivity of the last measured frame, from its capture result.",
                f64::from(a.iso),
            ));
            v.push(g(
                "phone_applied_ae",
                false,
                "1 when the last measured frame was exposed by the phone's own AE.",
                f64::from(u8::from(a.ae)),
            ));
        }
        v
    }

    fn link_up(&self) -> Option<bool> {
        Some(self.connected.load(Ordering::Relaxed))
    }

    fn readings_age(&self) -> Option<Duration> {
        lock(&self.readings).at.map(|t| t.elapsed())
    }

    fn histograms(&self) -> Vec<ati_runtime::NamedHistogram> {
        vec![ati_runtime::NamedHistogram {
            name: "phone_settings_round_trip_seconds",
            help: "From sending a setting to the phone to the first frame whose capture result applied it.",
            snapshot: self.round_trip.snapshot(),
        }]
    }
}

impl Default for Shared {
    fn default() -> Self {
        Self {
            epoch: Instant::now(),
            readings: Mutex::default(),
            frame: Mutex::default(),
            dropped: AtomicU64::default(),
            frames: AtomicU64::default(),
            connected: AtomicBool::default(),
            sessions: AtomicU64::default(),
            camera: Mutex::default(),
            round_trip: ati_runtime::Histogram::new(ati_runtime::histogram::buckets::ROUND_TRIP),
            applied: Mutex::default(),
        }
    }
}

/// Starts the link thread; it runs until `stop` is set.
pub fn spawn(
    cfg: LinkConfig,
    shared: Arc<Shared>,
    wanted: watch::Receiver<Option<Wanted>>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("ati-phone-link".into()).spawn(move || {
        let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
            Ok(rt) => rt,
            Err(e) => {
                tracing::error!("phone link: cannot start its runtime: {e}");
                return;
            }
        };
        rt.block_on(run(cfg, shared, wanted, stop));
    })
}

async fn run(cfg: LinkConfig, shared: Arc<Shared>, mut wanted: watch::Receiver<Option<Wanted>>, stop: Arc<AtomicBool>) {
    let mut backoff = Duration::from_millis(250);
    let mut last_error = String::new();
    let mut sessions = 0;
    while !stop.load(Ordering::Relaxed) {
        let outcome = session(&cfg, &shared, &mut wanted, &stop).await;
        shared.connected.store(false, Ordering::Relaxed);
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let msg = match outcome {
            Ok(()) => "the agent closed the stream".to_string(),
            Err(e) => e.to_string(),
        };
        let opened = shared.sessions.load(Ordering::Relaxed);
        if opened > sessions {
            // A session was up: this is a loss (one warning), and the retries start afresh.
            sessions = opened;
            backoff = Duration::from_millis(250);
            tracing::warn!(
                "phone link ({}) lost: {msg}; the loop goes on with held readings, reconnecting",
                cfg.serial_label()
            );
        } else if sessions == 0 && msg != last_error {
            // Never up yet: say why, once per cause.
            tracing::warn!("phone link ({}): {msg}; retrying", cfg.serial_label());
        } else if msg != last_error {
            tracing::debug!("phone link ({}): {msg}; retrying", cfg.serial_label());
        }
        last_error = msg;
        let until = Instant::now() + backoff;
        while Instant::now() < until && !stop.load(Ordering::Relaxed) {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        backoff = (backoff * 2).min(Duration::from_secs(4));
    }
}

impl LinkConfig {
    fn serial_label(&self) -> &str {
        if self.serial.is_empty() {
            if self.connect.is_empty() { "any device" } else { &self.connect }
        } else {
            &self.serial
        }
    }
}

/// The device to use: the configured serial, or the only one attached. A device that is still
/// coming up (`offline` or `connecting` just after `adb connect` or a replug) gets 3 s.
async fn pick_device(adb: &AdbServer, cfg: &LinkConfig) -> Result<String, LinkError> {
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        match pick_device_once(adb, cfg).await {
            Err(LinkError::Device(m))
                if (m.ends_with(" is offline") || m.ends_with(" is connecting")) && Instant::now() < deadline =>
            {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            other => return other,
        }
    }
}

async fn pick_device_once(adb: &AdbServer, cfg: &LinkConfig) -> Result<String, LinkError> {
    let want = if cfg.serial.is_empty() { cfg.connect.as_str() } else { cfg.serial.as_str() };
    let devices = adb.devices().await?;
    let ready: Vec<_> = devices.iter().filter(|d| d.state == "device").collect();
    if !want.is_empty() {
        return match devices.iter().find(|d| d.serial == want) {
            Some(d) if d.state == "device" => Ok(d.serial.clone()),
            Some(d) => Err(LinkError::Device(format!("device {want} is {}", d.state))),
            None => Err(LinkError::Device(format!("no device {want} (adb lists: {})", list(&devices)))),
        };
    }
    match ready.as_slice() {
        [d] => Ok(d.serial.clone()),
        [] => Err(LinkError::Device(format!("no device attached (adb lists: {})", list(&devices)))),
        _ => {
            Err(LinkError::Device(format!("{} devices attached ({}); set source.serial", ready.len(), list(&devices))))
        }
    }
}

fn list(d: &[crate::adb::Device]) -> String {
    if d.is_empty() {
        return "none".into();
    }
    d.iter().map(|d| format!("{} {}", d.serial, d.state)).collect::<Vec<_>>().join(", ")
}

/// Opens the agent's socket, pushing and starting the agent first if nobody listens on it.
async fn open_agent(adb: &AdbServer, serial: &str, cfg: &LinkConfig) -> Result<tokio::net::TcpStream, LinkError> {
    match adb.localabstract(Some(serial), &cfg.socket).await {
        Ok(s) => return Ok(s),
        Err(AdbError::Refused { .. }) => {}
        Err(e) => return Err(e.into()),
    }
    let Some(jar) = &cfg.agent else {
        return Err(LinkError::Device(format!(
            "no agent listens on localabstract:{} and source.agent (a jar to push) is not set",
            cfg.socket
        )));
    };
    let bytes = std::fs::read(jar).map_err(|e| LinkError::Device(format!("agent jar {}: {e}", jar.display())))?;
    adb.push(Some(serial), &bytes, REMOTE_JAR, 0o644, 0).await?;
    let cmd = format!("CLASSPATH={REMOTE_JAR} app_process / {AGENT_CLASS} --socket {}", cfg.socket);
    let mut shell = adb.shell(Some(serial), &cmd).await?;
    tracing::info!("phone {serial}: pushed {} ({} bytes) and started `{cmd}`", jar.display(), bytes.len());
    // The shell stream lives as long as the agent: it carries the agent's log and exit code.
    let (exit_tx, mut exit_rx) = tokio::sync::oneshot::channel::<String>();
    let tag = serial.to_string();
    tokio::spawn(async move {
        let mut err = String::new();
        let why = loop {
            match shell.next().await {
                Ok(Some(ShellEvent::Stdout(d))) => {
                    for l in String::from_utf8_lossy(&d).lines() {
                        tracing::info!("phone {tag} agent: {l}");
                    }
                }
                Ok(Some(ShellEvent::Stderr(d))) => {
                    let s = String::from_utf8_lossy(&d).trim().to_string();
                    tracing::warn!("phone {tag} agent (stderr): {s}");
                    err = s;
                }
                Ok(Some(ShellEvent::Exit(c))) => {
                    break format!(
                        "the agent exited with code {c}{}",
                        if err.is_empty() { String::new() } else { format!(": {err}") }
                    );
                }
                Ok(None) => break "the agent's shell stream ended".into(),
                Err(e) => break format!("the agent's shell stream: {e}"),
            }
        };
        let _ = exit_tx.send(why);
    });
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Ok(why) = exit_rx.try_recv() {
            return Err(LinkError::Device(why));
        }
        match adb.localabstract(Some(serial), &cfg.socket).await {
            Ok(s) => return Ok(s),
            Err(AdbError::Refused { .. }) if Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(100)).await
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// A session whose agent sends nothing for this many of the camera's longest frame durations
/// (SENSOR_INFO_MAX_FRAME_DURATION, which it reports) is stalled: an agent streams its sensors'
/// samples and a frame every frame duration.
pub const STALL_FRAMES: u32 = 8;
/// Never sooner than this (a camera may report no longest frame duration).
pub const STALL_MIN: Duration = Duration::from_secs(1);

/// How long the agent may be silent before the session is dropped as stalled.
pub fn stalled_after(c: &Camera) -> Duration {
    let longest = Duration::from_nanos(u64::try_from(c.max_frame_duration_ns).unwrap_or(0));
    (longest * STALL_FRAMES).max(STALL_MIN)
}

/// Finds the device and opens the agent's socket on it: (serial, stream).
pub(crate) async fn reach(cfg: &LinkConfig) -> Result<(String, tokio::net::TcpStream), LinkError> {
    let adb = AdbServer::new(cfg.server.clone());
    if !cfg.connect.is_empty() {
        adb.connect_device(&cfg.connect).await?;
    }
    let serial = match pick_device(&adb, cfg).await {
        // A network device that went away and came back stays `offline` in the adb server until the
        // server's own retry; disconnecting and connecting it again brings it back at once.
        Err(LinkError::Device(m)) if !cfg.connect.is_empty() && m.ends_with(" is offline") => {
            let _ = adb.disconnect_device(&cfg.connect).await;
            adb.connect_device(&cfg.connect).await?;
            pick_device(&adb, cfg).await?
        }
        other => other?,
    };
    let stream = open_agent(&adb, &serial, cfg).await?;
    Ok((serial, stream))
}

async fn session(
    cfg: &LinkConfig,
    shared: &Shared,
    wanted: &mut watch::Receiver<Option<Wanted>>,
    stop: &AtomicBool,
) -> Result<(), LinkError> {
    let (serial, stream) = reach(cfg).await?;
    let (mut r, mut w) = stream.into_split();
    converse(shared, wanted, stop, &serial, &mut r, &mut w).await
}

/// Sends this side's hello and checks the agent's: this protocol version, a described camera
/// with manual exposure.
pub(crate) async fn handshake<R, W>(r: &mut R, w: &mut W) -> Result<(bridge::Hello, Camera), LinkError>
where
    R: tokio::io::AsyncRead + Unpin,
    W: tokio::io::AsyncWrite + Unpin,
{
    bridge::write(w, Body::Hello(bridge::hello("host", concat!("atid ", env!("CARGO_PKG_VERSION")), 0))).await?;
    let first = tokio::time::timeout(Duration::from_secs(5), bridge::read(r, bridge::MAX_MESSAGE))
        .await
        .map_err(|_| LinkError::Device("the agent sent no hello within 5 s".into()))??;
    let hello = bridge::expect_hello(first)?;
    let camera = hello.cameras.iter().find(|c| c.id == hello.camera_id).cloned().ok_or_else(|| {
        LinkError::Device(format!("the agent opened camera `{}` but did not describe it", hello.camera_id))
    })?;
    if !camera.manual_sensor {
        return Err(LinkError::Device(format!(
            "camera {} has no MANUAL_SENSOR capability: exposure and ISO cannot be set",
            camera.id
        )));
    }
    Ok((hello, camera))
}

/// One bridge session on an open stream to the agent: hellos, then frames and sensor samples in,
/// controls out, until either side ends it.
pub(crate) async fn converse<R, W>(
    shared: &Shared,
    wanted: &mut watch::Receiver<Option<Wanted>>,
    stop: &AtomicBool,
    serial: &str,
    r: &mut R,
    w: &mut W,
) -> Result<(), LinkError>
where
    R: tokio::io::AsyncRead + Unpin,
    W: tokio::io::AsyncWrite + Unpin,
{
    let (hello, camera) = handshake(r, w).await?;
    let limit = hello.max_message.clamp(1024, bridge::MAX_MESSAGE);
    tracing::info!(
        "phone {serial}: {} (Android {}), {}: camera {} {}×{}, exposure {:.3}–{:.1} ms, ISO {}–{}, pipeline depth {}",
        hello.model,
        hello.android,
        hello.software,
        camera.id,
        camera.width,
        camera.height,
        camera.exposure_min_ns as f64 * 1e-6,
        camera.exposure_max_ns as f64 * 1e-6,
        camera.iso_min,
        camera.iso_max,
        camera.pipeline_depth
    );
    *lock(&shared.camera) = Some(camera.clone());
    shared.connected.store(true, Ordering::Relaxed);
    let n = shared.sessions.fetch_add(1, Ordering::Relaxed) + 1;
    if n > 1 {
        tracing::info!("phone {serial}: link back (session {n})");
    }

    // The shared counters run over every session: this session's figures are their increase.
    let (frames0, lat0) = (shared.frames.load(Ordering::Relaxed), shared.round_trip.snapshot());
    let outcome = pump(shared, wanted, stop, serial, r, w, limit, &camera).await;
    let l = shared.round_trip.snapshot();
    let (count, total) = (l.count - lat0.count, Duration::from_secs_f64((l.sum_seconds - lat0.sum_seconds).max(0.0)));
    tracing::info!(
        "phone {serial}: session {n} ended after {} frames; settings-to-frame latency over {count} controls: mean {}",
        shared.frames.load(Ordering::Relaxed) - frames0,
        if count > 0 { format!("{:.0} ms", total.as_secs_f64() * 1e3 / count as f64) } else { "none applied".into() }
    );
    outcome
}

#[allow(clippy::too_many_arguments)]
async fn pump<R, W>(
    shared: &Shared,
    wanted: &mut watch::Receiver<Option<Wanted>>,
    stop: &AtomicBool,
    serial: &str,
    r: &mut R,
    w: &mut W,
    limit: u32,
    camera: &Camera,
) -> Result<(), LinkError>
where
    R: tokio::io::AsyncRead + Unpin,
    W: tokio::io::AsyncWrite + Unpin,
{
    let mut next_id = 1u64;
    let mut sent: std::collections::VecDeque<(u64, Instant)> = Default::default();
    let mut gravity: Option<[f64; 3]> = None;
    let mut last_gyro = [0.0; 3];
    let mut decoder = Decoder::new(limit);
    let mut buf = vec![0u8; 64 * 1024];
    wanted.mark_changed();
    let mut out = Vec::new();
    let silent_limit = stalled_after(camera);
    let mut heard = tokio::time::Instant::now();
    loop {
        if heard.elapsed() > silent_limit {
            // A hung agent (socket open, nothing sent) would hold the link forever: drop the session
            // and reach the agent afresh.
            return Err(LinkError::Device(format!(
                "the agent sent nothing for {:.1} s (stalled)",
                heard.elapsed().as_secs_f64()
            )));
        }
        if stop.load(Ordering::Relaxed) {
            out.clear();
            bridge::encode(Body::Goodbye(bridge::Goodbye { reason: "atid stopping".into() }), &mut out);
            let _ = w.write_all(&out).await;
            return Ok(());
        }
        tokio::select! {
            n = tokio::io::AsyncReadExt::read(r, &mut buf) => {
                let n = n.map_err(BridgeError::Io)?;
                if n == 0 {
                    decoder.finish()?;
                    return Ok(());
                }
                heard = tokio::time::Instant::now();
                decoder.extend(&buf[..n]);
                while let Some(body) = decoder.decode()? {
                    match body {
                        Body::Sensor(s) => on_sensor(shared, &s, &mut gravity, &mut last_gyro),
                        Body::Frame(f) => {
                            let applied = f.applied.as_ref().map_or(0, |a| a.control_id);
                            while sent.front().is_some_and(|(id, _)| *id <= applied) {
                                if let Some((_, at)) = sent.pop_front() {
                                    shared.round_trip.observe(at.elapsed());
                                }
                            }
                            shared.frames.fetch_add(1, Ordering::Relaxed);
                            if lock(&shared.frame).replace(f).is_some() {
                                shared.dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Body::Ack(a) if !a.ok => tracing::warn!("phone {serial}: control {} refused: \
                            {}", a.control_id, a.error),
                        Body::Ack(_) => {}
                        Body::Goodbye(g) => return Err(BridgeError::Goodbye(g.reason).into()),
                        other => return Err(BridgeError::Unexpected { expected: "sensor, frame or \
                            ack", got: bridge::body_name(&other) }.into()),
                    }
                }
            }
            changed = wanted.changed() => {
                if changed.is_err() {
                    return Ok(());
                }
                let want = *wanted.borrow_and_update();
                if let Some(want) = want.map(|x| narrow(x, camera)) {
                    out.clear();
                    bridge::encode(Body::Control(want.control(next_id)), &mut out);
                    w.write_all(&out).await.map_err(BridgeError::Io)?;
                    sent.push_back((next_id, Instant::now()));
                    if sent.len() > 256 {
                        sent.pop_front();
                    }
                    next_id += 1;
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
    }
}

fn on_sensor(shared: &Shared, s: &bridge::SensorSample, gravity: &mut Option<[f64; 3]>, last_gyro: &mut [f64; 3]) {
    use crate::bridge::SensorKind as Kind;
    let v: Vec<f64> = s.values.iter().map(|&x| f64::from(x)).collect();
    if v.iter().any(|x| !x.is_finite()) {
        return; // a bad reading: the loop holds the last good one
    }
    let mut r = lock(&shared.readings);
    match Kind::try_from(s.kind) {
        Ok(Kind::Accelerometer) if v.len() >= 3 => {
            let a = [v[0], v[1], v[2]];
            let g = gravity.get_or_insert(a);
            for k in 0..3 {
                g[k] = 0.8 * g[k] + 0.2 * a[k];
            }
            let lin = ((a[0] - g[0]).powi(2) + (a[1] - g[1]).powi(2) + (a[2] - g[2]).powi(2)).sqrt();
            r.acc = Some(lin);
            let t = shared.epoch.elapsed().as_secs_f64();
            r.imu = Some([t, last_gyro[0], last_gyro[1], last_gyro[2], a[0], a[1], a[2]]);
        }
        Ok(Kind::Gyroscope) if v.len() >= 3 => {
            *last_gyro = [v[0], v[1], v[2]];
            r.gyro = Some((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt());
        }
        Ok(Kind::Light) if !v.is_empty() => r.lux = Some(v[0].max(0.0)),
        _ => return,
    }
    r.at = Some(Instant::now());
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge::{Applied, Format, Frame};

    fn agent_hello() -> bridge::Hello {
        let mut h = bridge::hello("agent", "test agent", 0);
        h.cameras = vec![Camera {
            id: "0".into(),
            manual_sensor: true,
            exposure_min_ns: 100_000,
            exposure_max_ns: 20_000_000,
            iso_min: 100,
            iso_max: 800,
            pipeline_depth: 3,
            width: 4,
            height: 2,
            ..Camera::default()
        }];
        h.camera_id = "0".into();
        h
    }

    fn framed(bodies: Vec<Body>) -> Vec<u8> {
        let mut out = Vec::new();
        for b in bodies {
            bridge::encode(b, &mut out);
        }
        out
    }

    /// Runs a session against an agent that sends `agent` and then closes its side.
    async fn against(agent: Vec<u8>) -> (Result<(), LinkError>, Shared) {
        let shared = Shared::default();
        let (_tx, mut rx) = watch::channel(None);
        let stop = AtomicBool::new(false);
        let mut r: &[u8] = &agent;
        let mut w = Vec::new();
        let out =
            tokio::time::timeout(Duration::from_secs(10), converse(&shared, &mut rx, &stop, "test", &mut r, &mut w))
                .await
                .expect("the session ends by itself");
        (out, shared)
    }

    fn frame(n: u64) -> Body {
        Body::Frame(Frame {
            frame_number: n,
            width: 4,
            height: 2,
            format: Format::Y8 as i32,
            data: vec![9; 8],
            applied: Some(Applied { exposure_ns: 1_000_000, iso: 100, ..Applied::default() }),
            ..Frame::default()
        })
    }

    #[tokio::test]
    async fn a_good_agent_delivers_frames_and_its_ranges() {
        let (out, shared) = against(framed(vec![Body::Hello(agent_hello()), frame(1), frame(2)])).await;
        out.expect("a clean end");
        assert_eq!(shared.frames.load(Ordering::Relaxed), 2);
        assert_eq!(lock(&shared.camera).as_ref().map(|c| c.iso_max), Some(800));
    }

    #[tokio::test]
    async fn hostile_agents_end_the_session_with_the_cause() {
        let mut old = agent_hello();
        old.protocol = 7;
        let (e, _) = against(framed(vec![Body::Hello(old)])).await;
        assert_eq!(
            e.expect_err("version").to_string(),
            "bridge: protocol version 7 from the agent, this side speaks 1"
        );

        let mut bytes = framed(vec![Body::Hello(agent_hello())]);
        bytes.extend_from_slice(&(bridge::MAX_MESSAGE + 1).to_be_bytes());
        let (e, _) = against(bytes).await;
        assert_eq!(
            e.expect_err("oversized").to_string(),
            format!(
                "bridge: message of {} bytes is over the limit of {}",
                bridge::MAX_MESSAGE + 1,
                bridge::MAX_MESSAGE
            )
        );

        let mut bytes = framed(vec![Body::Hello(agent_hello())]);
        bytes.extend_from_slice(&[0, 0, 0, 2, 0xff, 0xff]);
        let (e, _) = against(bytes).await;
        assert!(e.expect_err("malformed").to_string().starts_with("bridge: malformed message of 2 bytes"));

        let mut bytes = framed(vec![Body::Hello(agent_hello()), frame(1)]);
        let whole = bytes.len();
        bytes.extend(framed(vec![frame(2)]));
        bytes.truncate(whole + 10);
        let (e, shared) = against(bytes).await;
        assert!(
            e.expect_err("stops mid-frame").to_string().starts_with("bridge: the stream ended inside a message (10 of")
        );
        assert_eq!(shared.frames.load(Ordering::Relaxed), 1, "the whole frame before it was taken");

        let (e, _) = against(framed(vec![frame(0)])).await;
        assert_eq!(e.expect_err("no hello").to_string(), "bridge: expected hello first, got frame");

        let mut auto = agent_hello();
        auto.cameras[0].manual_sensor = false;
        let (e, _) = against(framed(vec![Body::Hello(auto)])).await;
        assert_eq!(
            e.expect_err("no manual sensor").to_string(),
            "camera 0 has no MANUAL_SENSOR capability: exposure and ISO cannot be set"
        );
    }

    #[tokio::test]
    async fn the_link_sends_settings_narrowed_to_the_phones_ranges() {
        let shared = Shared::default();
        // L1 enforced 50 ms at ISO 3200; the phone reports 0.1–20 ms and ISO 100–800.
        let (_tx, mut rx) = watch::channel(Some(Wanted { exposure_ns: 50_000_000, iso: 3200, ae: false }));
        let stop = AtomicBool::new(false);
        let (host, agent) = tokio::io::duplex(1 << 16);
        let (mut hr, mut hw) = tokio::io::split(host);
        let (mut ar, mut aw) = tokio::io::split(agent);
        let phone = tokio::spawn(async move {
            bridge::write(&mut aw, Body::Hello(agent_hello())).await.expect("hello");
            let host_hello = bridge::read(&mut ar, bridge::MAX_MESSAGE).await.expect("read").expect("a hello");
            assert!(matches!(host_hello, Body::Hello(_)));
            let control = bridge::read(&mut ar, bridge::MAX_MESSAGE).await.expect("read").expect("a control");
            drop(aw); // the phone goes away: the session ends
            control
        });
        let out =
            tokio::time::timeout(Duration::from_secs(10), converse(&shared, &mut rx, &stop, "test", &mut hr, &mut hw))
                .await
                .expect("ends");
        out.expect("a clean end");
        let Body::Control(c) = phone.await.expect("phone") else { panic!("not a control") };
        assert_eq!((c.exposure_ns, c.iso, c.ae), (Some(20_000_000), Some(800), Some(false)));
    }

    #[tokio::test(start_paused = true)]
    async fn a_silent_agent_is_dropped_as_stalled_after_eight_longest_frames() {
        let mut hello = agent_hello();
        hello.cameras[0].max_frame_duration_ns = 250_000_000;
        assert_eq!(stalled_after(&hello.cameras[0]), Duration::from_secs(2));
        assert_eq!(stalled_after(&Camera::default()), STALL_MIN, "a camera that reports none");
        let shared = Shared::default();
        let (_tx, mut rx) = watch::channel(None);
        let stop = AtomicBool::new(false);
        let (host, agent) = tokio::io::duplex(1 << 16);
        let (mut hr, mut hw) = tokio::io::split(host);
        let (mut ar, mut aw) = tokio::io::split(agent);
        let phone = tokio::spawn(async move {
            bridge::write(&mut aw, Body::Hello(hello)).await.expect("hello");
            bridge::write(&mut aw, frame(1)).await.expect("frame");
            let _ = bridge::read(&mut ar, bridge::MAX_MESSAGE).await;
            // Then nothing, with the stream open.
            std::future::pending::<()>().await;
        });
        let e = converse(&shared, &mut rx, &stop, "test", &mut hr, &mut hw).await.expect_err("stalled");
        assert!(e.to_string().starts_with("the agent sent nothing for 2."), "{e}");
        assert_eq!(shared.frames.load(Ordering::Relaxed), 1);
        phone.abort();
    }

    #[test]
    fn ae_is_asked_for_without_a_setting_and_manual_with_one() {
        let manual = Wanted { exposure_ns: 10_000_000, iso: 400, ae: false }.control(3);
        assert_eq!(
            (manual.id, manual.exposure_ns, manual.iso, manual.ae),
            (3, Some(10_000_000), Some(400), Some(false))
        );
        // Under AE the phone picks exposure and ISO: sending L1's would only be ignored.
        let ae = Wanted { ae: true, ..Wanted { exposure_ns: 10_000_000, iso: 400, ae: false } }.control(4);
        assert_eq!((ae.id, ae.exposure_ns, ae.iso, ae.ae), (4, None, None, Some(true)));
    }

    #[tokio::test]
    async fn non_finite_sensor_values_are_ignored() {
        let s = |kind: crate::bridge::SensorKind, v: Vec<f32>| {
            Body::Sensor(crate::bridge::SensorSample { kind: kind as i32, timestamp_ns: 1, values: v })
        };
        let (out, shared) = against(framed(vec![
            Body::Hello(agent_hello()),
            s(crate::bridge::SensorKind::Light, vec![120.0]),
            s(crate::bridge::SensorKind::Light, vec![f32::NAN]),
            s(crate::bridge::SensorKind::Gyroscope, vec![0.3, 0.4, f32::INFINITY]),
        ]))
        .await;
        out.expect("clean end");
        let r = *lock(&shared.readings);
        assert_eq!((r.lux, r.gyro), (Some(120.0), None));
    }
}
