//! The simulated camera agent: the phone's half of the bridge, on the camera simulator.
//!
//! Per connection: it sends its hello (one back camera with the configured exposure and ISO
//! ranges and pipeline depth), waits for the host's, then streams at the frame rate: the
//! accelerometer (gravity included), gyroscope and light readings of the frame, and the frame
//! itself (I420), rendered with the exposure and ISO in force. A control is clamped to the
//! ranges, acknowledged at once, and reaches the sensor `pipeline_depth` frames later (as Camera2
//! applies a request a few frames after it was queued); each frame echoes what it was rendered
//! with and the id of the control that set it. One host at a time: a new connection waits.
//!
//! `ae = true` in a control hands exposure to the phone's own auto exposure (Camera2's
//! `CONTROL_AE_MODE_ON`), which the simulator models with the lap bench's AE baseline
//! (`ati_camera::ae::AutoExposure`, the phone profile, its gain limited to the reported ISO
//! range): each frame is metered and the next one exposed for it; frames say `ae` while it runs.
//! A control with `ae = false` is manual again, at the last exposure and ISO a control asked for.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ati_bridge::yuv;
use ati_bridge::{self as bridge, Applied, Body, BridgeError, Camera, Decoder, Frame, Goodbye, SensorSample};
use ati_bridge::{Format, SensorKind as Kind};
use ati_camera::ae::{AeProfile, AutoExposure};
use ati_camera::experiment::{Rig, RigConfig, Sensing, frame_seed};
use ati_camera::scene::{Scene, load_scenes};
use ati_camera::sensor::Capture;
use ati_camera::track::{Lap, Light};
use ati_core::devices;

use crate::faults::{Faults, Next};

/// The agent's class, as `app_process` is asked to start it.
pub const MAIN_CLASS: &str = "org.ati.agent.Agent";

#[derive(Debug, Clone)]
pub struct AgentConfig {
    pub scenes: PathBuf,
    /// Show only this scene, every lap (a phone pointed at one object); `None`: each scene in
    /// turn, one per lap.
    pub scene: Option<String>,
    pub light: Light,
    pub fps: f64,
    /// SENSOR_INFO_EXPOSURE_TIME_RANGE, ns (Samsung caps Camera2 near 0.1 s).
    pub exposure_ns: (i64, i64),
    /// SENSOR_INFO_SENSITIVITY_RANGE.
    pub iso: (i32, i32),
    /// Frames between a control and the first frame it applies to.
    pub pipeline_depth: u32,
    pub seed: u64,
    pub model: String,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            scenes: PathBuf::from("data/scenes"),
            scene: None,
            light: Light::Alternating,
            fps: 30.0,
            exposure_ns: (20_000, 100_000_000),
            iso: (50, 3200),
            pipeline_depth: 3,
            seed: 1,
            model: "SM-S931B (ati-phone-sim)".into(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("scenes: {0}")]
    Scenes(String),
    #[error("device spec: {0}")]
    Spec(String),
    #[error("cannot listen on {addr}: {source}")]
    Listen { addr: String, source: std::io::Error },
}

/// The simulator the agent renders with, shared by its sessions.
pub struct World {
    cfg: AgentConfig,
    rig: Rig,
    scenes: Vec<Scene>,
    camera: Camera,
    /// Faults injected into its agents' sessions.
    pub faults: Arc<Faults>,
}

impl World {
    pub fn new(cfg: AgentConfig) -> Result<Self, AgentError> {
        let mut scenes = load_scenes(&cfg.scenes, &[], 480).map_err(|e| AgentError::Scenes(e.to_string()))?;
        if let Some(name) = &cfg.scene {
            scenes.retain(|s| &s.name == name);
            if scenes.is_empty() {
                return Err(AgentError::Scenes(format!("{} has no scene `{name}`", cfg.scenes.display())));
            }
        }
        if scenes.is_empty() {
            return Err(AgentError::Scenes(format!("{} has no scenes", cfg.scenes.display())));
        }
        let reflex = ati_camera::rule::reflex("<embedded s25-camera.toml>", devices::S25_CAMERA)
            .map_err(|e| AgentError::Spec(e.to_string()))?;
        let rig = Rig::new(RigConfig { seed: cfg.seed, ..RigConfig::default() }, reflex);
        let camera = Camera {
            id: "0".into(),
            facing: "back".into(),
            manual_sensor: true,
            exposure_min_ns: cfg.exposure_ns.0,
            exposure_max_ns: cfg.exposure_ns.1,
            iso_min: cfg.iso.0,
            iso_max: cfg.iso.1,
            max_frame_duration_ns: 250_000_000,
            pipeline_depth: cfg.pipeline_depth,
            width: rig.cfg.width as u32,
            height: rig.cfg.height as u32,
        };
        Ok(Self { cfg, rig, scenes, camera, faults: Arc::default() })
    }
}

/// A running agent; dropping it stops it (its sessions end within a frame).
pub struct Agent {
    stop: Arc<AtomicBool>,
    killed: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Agent {
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }
    /// Whether it died of an injected `kill-agent` rather than stopping.
    pub fn was_killed(&self) -> bool {
        self.killed.load(Ordering::Relaxed)
    }
}

impl Drop for Agent {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Where the agent listens: `@NAME` is the abstract unix socket NAME (the phone's way), anything
/// else a TCP address.
pub enum Listener {
    Abstract(std::os::unix::net::UnixListener),
    Tcp(std::net::TcpListener),
}

impl Listener {
    pub fn bind(addr: &str) -> Result<Self, AgentError> {
        let err = |source| AgentError::Listen { addr: addr.into(), source };
        let l = if let Some(name) = addr.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            let a = std::os::unix::net::SocketAddr::from_abstract_name(name).map_err(err)?;
            Listener::Abstract(std::os::unix::net::UnixListener::bind_addr(&a).map_err(err)?)
        } else {
            Listener::Tcp(std::net::TcpListener::bind(addr).map_err(err)?)
        };
        match &l {
            Listener::Abstract(u) => u.set_nonblocking(true).map_err(err)?,
            Listener::Tcp(t) => t.set_nonblocking(true).map_err(err)?,
        }
        Ok(l)
    }

    fn accept(&self) -> std::io::Result<Box<dyn Conn>> {
        match self {
            Listener::Abstract(u) => {
                let (s, _) = u.accept()?;
                s.set_nonblocking(false)?;
                Ok(Box::new(s))
            }
            Listener::Tcp(t) => {
                let (s, _) = t.accept()?;
                s.set_nonblocking(false)?;
                s.set_nodelay(true)?;
                Ok(Box::new(s))
            }
        }
    }
}

trait Conn: Read + Write + Send {
    fn split(&self) -> std::io::Result<Box<dyn Read + Send>>;
    fn read_timeout(&self, t: Option<Duration>) -> std::io::Result<()>;
}
impl Conn for std::os::unix::net::UnixStream {
    fn split(&self) -> std::io::Result<Box<dyn Read + Send>> {
        Ok(Box::new(self.try_clone()?))
    }
    fn read_timeout(&self, t: Option<Duration>) -> std::io::Result<()> {
        self.set_read_timeout(t)
    }
}
impl Conn for std::net::TcpStream {
    fn split(&self) -> std::io::Result<Box<dyn Read + Send>> {
        Ok(Box::new(self.try_clone()?))
    }
    fn read_timeout(&self, t: Option<Duration>) -> std::io::Result<()> {
        self.set_read_timeout(t)
    }
}

/// Starts serving on `listener`; `log` gets one line per event (the shell's stdout on a phone).
pub fn spawn(world: Arc<World>, listener: Listener, log: impl Fn(String) + Send + 'static) -> Agent {
    let stop = Arc::new(AtomicBool::new(false));
    let killed = Arc::new(AtomicBool::new(false));
    let (s, k) = (stop.clone(), killed.clone());
    let thread = std::thread::Builder::new()
        .name("ati-agent".into())
        .spawn(move || {
            log(format!("ati-agent (simulated): camera 0, {} fps, listening", world.cfg.fps));
            let born = world.faults.kills();
            let dead = || world.faults.kills() != born;
            while !s.load(Ordering::Relaxed) {
                if dead() {
                    k.store(true, Ordering::Relaxed);
                    log("ati-agent killed".into());
                    return;
                }
                match listener.accept() {
                    Ok(conn) => match session(&world, conn, &s, &dead, &log) {
                        Ok(reason) => log(format!("session ended: {reason}")),
                        Err(e) => log(format!("session ended: {e}")),
                    },
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    Err(e) => {
                        log(format!("accept: {e}"));
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            }
            log("ati-agent stopped".into());
        })
        .ok();
    Agent { stop, killed, thread }
}

fn blocking_read(r: &mut dyn Read, d: &mut Decoder) -> Result<Option<Body>, BridgeError> {
    let mut buf = [0u8; 16 * 1024];
    loop {
        if let Some(b) = d.decode()? {
            return Ok(Some(b));
        }
        let n = r.read(&mut buf)?;
        if n == 0 {
            d.finish()?;
            return Ok(None);
        }
        d.extend(&buf[..n]);
    }
}

fn send(w: &mut dyn Write, body: Body, scratch: &mut Vec<u8>) -> std::io::Result<()> {
    scratch.clear();
    bridge::encode(body, scratch);
    w.write_all(scratch)
}

/// A control on its way to the sensor.
struct Pending {
    at_frame: u64,
    id: u64,
    capture: Capture,
    /// The phone's AE on (`Some(true)`) or off from this frame on.
    ae: Option<bool>,
}

fn session(
    world: &World,
    mut conn: Box<dyn Conn>,
    stop: &AtomicBool,
    dead: &dyn Fn() -> bool,
    log: &dyn Fn(String),
) -> Result<String, BridgeError> {
    let t0 = Instant::now();
    let clock = || t0.elapsed().as_nanos() as i64;
    let mut scratch = Vec::new();
    let mut hello = bridge::hello("agent", concat!("ati-phone-sim ", env!("CARGO_PKG_VERSION")), clock());
    hello.model = world.cfg.model.clone();
    hello.android = "15".into();
    hello.cameras = vec![world.camera.clone()];
    hello.camera_id = world.camera.id.clone();
    send(&mut *conn, Body::Hello(hello), &mut scratch)?;

    conn.read_timeout(Some(Duration::from_secs(5)))?;
    let mut reader = conn.split()?;
    let mut d = Decoder::new(bridge::MAX_MESSAGE);
    let host = bridge::expect_hello(blocking_read(&mut *reader, &mut d)?)?;
    d.set_limit(host.max_message.clamp(1024, bridge::MAX_MESSAGE));
    conn.read_timeout(None)?;

    // Controls arrive on their own thread so that a slow host never delays a frame.
    let (tx, rx) = mpsc::channel::<Result<Body, BridgeError>>();
    std::thread::spawn(move || {
        loop {
            match blocking_read(&mut *reader, &mut d) {
                Ok(Some(b)) => {
                    if tx.send(Ok(b)).is_err() {
                        return;
                    }
                }
                Ok(None) => return,
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        }
    });

    let cam = &world.camera;
    let period = Duration::from_secs_f64(1.0 / world.cfg.fps.max(1.0));
    let fpl = u64::from(world.rig.track.frames_per_lap().max(1));
    let mut current = (0u64, Capture { exposure_s: 1.0 / 60.0, iso: 100.0 });
    // The phone's AE while it is on: the phone profile inside the reported ranges.
    let profile = AeProfile {
        base_iso: f64::from(cam.iso_min.max(1)),
        max_iso: f64::from(cam.iso_max.max(cam.iso_min.max(1))),
        min_exposure_s: cam.exposure_min_ns as f64 * 1e-9,
        ..AeProfile::PHONE
    };
    let max_exposure_s = cam.exposure_max_ns as f64 * 1e-9;
    let mut ae: Option<AutoExposure> = None;
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let mut lap: Option<(usize, Lap)> = None;
    let mut gravity_noise = ati_core::rng::Rng::seed(world.cfg.seed ^ 0x9e37);
    let mut n = 0u64;
    let mut start = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            let _ = send(&mut *conn, Body::Goodbye(Goodbye { reason: "agent stopping".into() }), &mut scratch);
            return Ok("agent stopped".into());
        }
        // A killed process says no goodbye: its socket just closes.
        if dead() {
            return Ok("killed".into());
        }
        let next = world.faults.next();
        if next == Next::Stall {
            std::thread::sleep(Duration::from_millis(10));
            // Frames resume at the frame rate, not in a burst that makes up for the stall.
            start = Instant::now().checked_sub(period.mul_f64(n as f64)).unwrap_or(start);
            continue;
        }
        loop {
            match rx.try_recv() {
                Ok(Ok(Body::Control(c))) => {
                    let mut next = pending.back().map_or(current.1, |p| p.capture);
                    // A control lands whole or not at all: one that asks for what this agent does
                    // not apply is refused, and nothing of it is applied.
                    let refused = [("roi", c.roi.is_some()), ("hdr", c.hdr.is_some())]
                        .into_iter()
                        .find(|(_, set)| *set)
                        .map(|(what, _)| what);
                    if refused.is_none() {
                        let exp = c.exposure_ns.map(|e| e.clamp(cam.exposure_min_ns, cam.exposure_max_ns));
                        let iso = c.iso.map(|i| i.clamp(cam.iso_min, cam.iso_max));
                        if exp != c.exposure_ns || iso != c.iso {
                            // Camera2 would clamp silently; the simulator says so, so that a host
                            // that ignores the reported ranges is seen.
                            log(format!(
                                "control {} out of the reported ranges (exposure {:?} ns, ISO {:?}): clamped",
                                c.id, c.exposure_ns, c.iso
                            ));
                        }
                        if let Some(e) = exp {
                            next.exposure_s = e as f64 * 1e-9;
                        }
                        if let Some(i) = iso {
                            next.iso = f64::from(i);
                        }
                        // Under AE a manual exposure or ISO is kept for when AE goes off (Camera2
                        // ignores it meanwhile), as the Java agent does.
                        pending.push_back(Pending {
                            at_frame: n + u64::from(cam.pipeline_depth),
                            id: c.id,
                            capture: next,
                            ae: c.ae,
                        });
                    }
                    let ack = bridge::Ack {
                        control_id: c.id,
                        ok: refused.is_none(),
                        error: refused
                            .map(|what| {
                                format!("{what} is not applied by this agent; nothing of control {} was applied", c.id)
                            })
                            .unwrap_or_default(),
                        exposure_ns: (next.exposure_s * 1e9).round() as i64,
                        iso: next.iso as i32,
                    };
                    send(&mut *conn, Body::Ack(ack), &mut scratch)?;
                }
                Ok(Ok(Body::Goodbye(g))) => return Ok(format!("host said goodbye: {}", g.reason)),
                Ok(Ok(other)) => {
                    let reason = format!("unexpected {} from the host", bridge::body_name(&other));
                    let _ = send(&mut *conn, Body::Goodbye(Goodbye { reason: reason.clone() }), &mut scratch);
                    return Ok(reason);
                }
                Ok(Err(e)) => {
                    let _ = send(&mut *conn, Body::Goodbye(Goodbye { reason: e.to_string() }), &mut scratch);
                    return Err(e);
                }
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => return Ok("the host closed the stream".into()),
            }
        }
        while pending.front().is_some_and(|p| p.at_frame <= n) {
            if let Some(p) = pending.pop_front() {
                match p.ae {
                    // AE starts from the exposure in force, as a phone's does.
                    Some(true) if ae.is_none() => {
                        ae = Some(AutoExposure {
                            profile,
                            total: current.1.exposure_s * current.1.iso / profile.base_iso,
                        });
                        log(format!("control {}: AE on", p.id));
                    }
                    Some(false) if ae.is_some() => {
                        ae = None;
                        log(format!("control {}: AE off", p.id));
                    }
                    _ => {}
                }
                current = (p.id, if ae.is_some() { current.1 } else { p.capture });
            }
        }

        let (lap_no, i) = (n / fpl, (n % fpl) as usize);
        let scene = (lap_no % world.scenes.len() as u64) as usize;
        if lap.as_ref().is_none_or(|(_, l)| l.lap != lap_no) {
            lap = Some((scene, world.rig.lap_of(scene, world.cfg.light, lap_no)));
        }
        let Some((scene, l)) = lap.as_ref() else { continue };
        let f = l.frames[i];
        let ts = clock();
        // The phone's sensors: gravity on z, the track's acceleration on x; the rates as in the
        // simulated IMU (roll carries the vibration), so that |ω| is the track's gyro reading.
        let base = f.yaw_rate * f.yaw_rate + f.pitch_rate * f.pitch_rate;
        let roll = (f.gyro * f.gyro - base).max(0.0).sqrt();
        let g = 9.80665 + 0.02 * gravity_noise.normal();
        for (kind, values) in [
            (Kind::Accelerometer, vec![f.acc as f32, 0.0, g as f32]),
            (Kind::Gyroscope, vec![roll as f32, f.pitch_rate as f32, f.yaw_rate as f32]),
            (Kind::Light, vec![f.lux_reading as f32]),
        ] {
            send(&mut *conn, Body::Sensor(SensorSample { kind: kind as i32, timestamp_ns: ts, values }), &mut scratch)?;
        }
        let seed = frame_seed(world.cfg.seed, *scene, lap_no, f.index);
        let (img, _) = world.rig.render(l, &f, &world.scenes[*scene], Sensing::L1L2, current.1, 1, seed);
        let applied = Applied {
            exposure_ns: (current.1.exposure_s * 1e9).round() as i64,
            iso: current.1.iso.round() as i32,
            frame_duration_ns: period.as_nanos() as i64,
            ae: ae.is_some(),
            control_id: current.0,
        };
        if let Some(a) = ae.as_mut() {
            // The next frame is exposed for this one's metered luminance.
            let (s, iso) = a.update(world.rig.meter(l, &f, &world.scenes[*scene], Sensing::L1L2, current.1));
            current.1 = Capture { exposure_s: s.min(max_exposure_s), iso };
        }
        let frame = Frame {
            frame_number: n,
            sensor_timestamp_ns: ts,
            width: img.width as u32,
            height: img.height as u32,
            format: Format::I420 as i32,
            data: yuv::rgb_to_i420(&img.rgb, img.width, img.height),
            applied: Some(applied),
        };
        match next {
            Next::Truncate => {
                scratch.clear();
                bridge::encode(Body::Frame(frame), &mut scratch);
                conn.write_all(&scratch[..scratch.len() / 2])?;
                return Ok("cut a frame off halfway (injected)".into());
            }
            Next::Oversize => {
                conn.write_all(&crate::faults::OVERSIZE.to_be_bytes())?;
                send(&mut *conn, Body::Frame(frame), &mut scratch)?;
            }
            _ => send(&mut *conn, Body::Frame(frame), &mut scratch)?,
        }
        n += 1;
        let due = start + period.mul_f64(n as f64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
}
