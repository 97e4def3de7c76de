//! The emulated phone's rig for end-to-end tests: a private adb server (Debian's `adb`), the
//! emulated phone (`ati-phone-sim device`), the agent jar, and waits on logs and gRPC health.

// Helpers of tests: a failed step is a failed test.
#![allow(clippy::unwrap_used)]

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::{python, repo, text, workspace_bin};

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `adb` on PATH (Debian's, which `./dev setup` installs) with its server on `port`.
pub fn adb(port: u16) -> Command {
    let mut c = Command::new("adb");
    c.args(["-P", &port.to_string()]).env_remove("ANDROID_SERIAL");
    c
}

/// An adb server of the test's own; killed on drop.
pub struct AdbServer(pub u16);

impl AdbServer {
    pub fn start() -> Self {
        let port = free_port();
        let o = adb(port)
            .arg("start-server")
            .output()
            .expect("`adb` not found: run ./dev setup (it installs Debian's adb)");
        assert!(o.status.success(), "adb start-server: {:?}", text(&o));
        AdbServer(port)
    }
}

impl Drop for AdbServer {
    fn drop(&mut self) {
        let _ = adb(self.0).arg("kill-server").output();
    }
}

pub struct Killed(pub Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The emulated phone on `port`, with the camera's reported ranges narrower than L1's envelope.
pub fn phone(port: u16, sandbox: &Path, log: &Path) -> Killed {
    phone_with(port, sandbox, log, &[])
}

/// The same with more of `ati-phone-sim device`'s options.
pub fn phone_with(port: u16, sandbox: &Path, log: &Path, extra: &[&str]) -> Killed {
    let log = std::fs::OpenOptions::new().create(true).append(true).open(log).unwrap();
    let child = Command::new(workspace_bin("ati-phone-sim"))
        .args(["device", "--listen", &format!("127.0.0.1:{port}"), "--sandbox"])
        .arg(sandbox)
        .arg("--scenes")
        .arg(repo().join("data/scenes"))
        .args(["--exposure-us", "100,20000", "--iso", "100,800"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let t = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t.elapsed() < Duration::from_secs(30), "the emulated phone did not listen");
        std::thread::sleep(Duration::from_millis(50));
    }
    Killed(child)
}

/// The agent, built by `phone/build.sh` into `out` (javac against the stubs; no d8 exists here,
/// so the jar holds JVM classes, which the emulated phone's `app_process` accepts).
pub fn build_agent(out: &Path) -> PathBuf {
    let o = Command::new("bash").arg(repo().join("phone/build.sh")).arg(out).output().unwrap();
    assert!(o.status.success(), "phone/build.sh: {:?}", text(&o));
    out.join("ati-agent-classes.jar")
}

/// `atid --config CFG` in `dir`, logging at info, deaf to the environment's config and store.
pub fn atid_with(dir: &Path, cfg: &Path) -> Command {
    let mut c = Command::new(crate::atid_bin());
    c.current_dir(dir).env_remove("ATI_CONFIG").env_remove("ATI_DB").env("RUST_LOG", "info").arg("--config").arg(cfg);
    c
}

pub fn wait_for(file: &Path, needle: &str, limit: Duration) -> String {
    let t = Instant::now();
    loop {
        let s = std::fs::read_to_string(file).unwrap_or_default();
        if s.contains(needle) {
            return s;
        }
        assert!(t.elapsed() < limit, "no `{needle}` within {limit:?} in:\n{s}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Polls gRPC health's `service` (a stock grpcio client) until it reports `want`: the seconds it
/// took, or the last status seen after `limit_s`.
pub fn health_until(grpc: &str, service: &str, want: &str, limit_s: f64) -> Result<f64, String> {
    let script = r#"
import grpc, sys, time
from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g
stub = g.HealthStub(grpc.insecure_channel(sys.argv[1]))
t0, last = time.monotonic(), None
while time.monotonic() - t0 < float(sys.argv[4]):
    reply = stub.Check(h.HealthCheckRequest(service=sys.argv[2]), timeout=5)
    last = h.HealthCheckResponse.ServingStatus.Name(reply.status)
    if last == sys.argv[3]:
        print(f"{time.monotonic() - t0:.3f}")
        sys.exit(0)
    time.sleep(0.05)
print(last)
sys.exit(1)
"#;
    let o = Command::new(python()).args(["-c", script, grpc, service, want, &limit_s.to_string()]).output().unwrap();
    let (out, err) = text(&o);
    if o.status.success() {
        out.trim().parse().map_err(|_| format!("{out}{err}"))
    } else {
        Err(format!("{}{err}", out.trim()))
    }
}

/// The config's `[store]` and the camera on the emulated phone at `phone_port`, reached through the
/// adb server on `adb_port` (the agent jar pushed from `jar`); the caller adds the rest.
pub fn camera_config(dir: &Path, adb_port: u16, phone_port: u16, jar: &Path) -> String {
    format!(
        r#"
[store]
path = "{db}"

[[modality]]
name = "camera"
device = "embedded:s25-camera"
seed = 1
mode = "learn"
strategy = {{ kind = "lucb", uniform = 0.05 }}
source.kind = "adb"
source.server = "127.0.0.1:{adb_port}"
source.connect = "127.0.0.1:{phone_port}"
source.socket = "ati-camera-{phone_port}"
source.agent = "{jar}"
source.model = "{models}"
source.episode_frames = 15
"#,
        db = dir.join("atid.db").display(),
        jar = jar.display(),
        models = repo().join("models/efficientnet-lite0").display(),
    )
}
