//! A small async client of the adb server (the `adb` host daemon, 127.0.0.1:5037 unless
//! `ANDROID_ADB_SERVER_PORT` says otherwise), after AOSP `packages/modules/adb` `docs/dev/`
//! (`overview.md`, `services.md`, `sync.md`) and `shell_protocol.h`.
//!
//! A request is 4 hex digits of length and the ASCII request; the server answers `OKAY` or `FAIL`
//! plus a hex-length message. `host:transport:SERIAL` turns the connection into a pipe to that
//! device, on which one service is opened (`shell,v2,raw:…`, `sync:`, `localabstract:NAME`).
//! Why not the `adb_client` crate: it blocks, opens no `localabstract:` stream in server mode,
//! starts `adb` by itself, and pulls a TLS and RSA stack that a client of the local server
//! never uses; what is needed here is a few hundred lines on tokio.

mod shell;
mod sync;

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

pub use shell::{Shell, ShellEvent};
pub use sync::Stat;

#[derive(Debug, thiserror::Error)]
pub enum AdbError {
    #[error("no adb server at {addr}: {source} (start one with `adb start-server`)")]
    NoServer { addr: String, source: std::io::Error },
    #[error("adb server refused `{request}`: {reason}")]
    Refused { request: String, reason: String },
    #[error("adb protocol: {0}")]
    Protocol(String),
    #[error("I/O with the adb server: {0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Device(String),
    #[error("`{request}` timed out after {after:?}")]
    Timeout { request: String, after: Duration },
}

/// The adb server's default port.
pub const DEFAULT_PORT: u16 = 5037;
/// How long one request may take before it is abandoned (a wedged server must not wedge us).
const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);

/// Where the adb server listens: `ANDROID_ADB_SERVER_PORT` on loopback, else 127.0.0.1:5037.
pub fn default_server() -> String {
    let port =
        std::env::var("ANDROID_ADB_SERVER_PORT").ok().and_then(|p| p.parse::<u16>().ok()).unwrap_or(DEFAULT_PORT);
    format!("127.0.0.1:{port}")
}

/// One device as `host:devices` lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Device {
    pub serial: String,
    /// `device`, `offline`, `unauthorized`, …
    pub state: String,
}

/// The adb server at one address. Every call opens its own connection (as `adb` itself does).
#[derive(Debug, Clone)]
pub struct AdbServer {
    addr: String,
}

async fn timed<T>(request: &str, f: impl Future<Output = Result<T, AdbError>>) -> Result<T, AdbError> {
    tokio::time::timeout(REQUEST_TIMEOUT, f)
        .await
        .map_err(|_| AdbError::Timeout { request: request.into(), after: REQUEST_TIMEOUT })?
}

/// Sends one request and reads the status; `FAIL` becomes [`AdbError::Refused`].
pub(crate) async fn request(s: &mut TcpStream, req: &str) -> Result<(), AdbError> {
    if req.len() > 0xffff {
        return Err(AdbError::Protocol(format!("request of {} bytes is over adb's 65535", req.len())));
    }
    s.write_all(format!("{:04x}{req}", req.len()).as_bytes()).await?;
    let mut status = [0u8; 4];
    s.read_exact(&mut status).await?;
    match &status {
        b"OKAY" => Ok(()),
        b"FAIL" => Err(AdbError::Refused { request: req.into(), reason: read_hex_string(s).await? }),
        other => {
            Err(AdbError::Protocol(format!("`{req}` answered {:?}, not OKAY or FAIL", String::from_utf8_lossy(other))))
        }
    }
}

/// A 4-hex-digit length and that many bytes.
pub(crate) async fn read_hex_string(s: &mut TcpStream) -> Result<String, AdbError> {
    let mut len = [0u8; 4];
    s.read_exact(&mut len).await?;
    let n = std::str::from_utf8(&len)
        .ok()
        .and_then(|l| usize::from_str_radix(l, 16).ok())
        .ok_or_else(|| AdbError::Protocol(format!("bad length {:?}", String::from_utf8_lossy(&len))))?;
    let mut buf = vec![0u8; n];
    s.read_exact(&mut buf).await?;
    Ok(String::from_utf8_lossy(&buf).into_owned())
}

fn transport_request(serial: Option<&str>) -> String {
    match serial {
        Some(s) if !s.is_empty() => format!("host:transport:{s}"),
        _ => "host:transport-any".into(),
    }
}

impl AdbServer {
    pub fn new(addr: impl Into<String>) -> Self {
        Self { addr: addr.into() }
    }

    pub fn addr(&self) -> &str {
        &self.addr
    }

    async fn open(&self) -> Result<TcpStream, AdbError> {
        let s = TcpStream::connect(&self.addr)
            .await
            .map_err(|source| AdbError::NoServer { addr: self.addr.clone(), source })?;
        s.set_nodelay(true)?;
        Ok(s)
    }

    /// A host request whose answer is one hex-length string.
    async fn host_query(&self, req: &str) -> Result<String, AdbError> {
        timed(req, async {
            let mut s = self.open().await?;
            request(&mut s, req).await?;
            read_hex_string(&mut s).await
        })
        .await
    }

    /// The server's protocol version (`host:version`).
    pub async fn version(&self) -> Result<u32, AdbError> {
        let v = self.host_query("host:version").await?;
        u32::from_str_radix(v.trim(), 16).map_err(|_| AdbError::Protocol(format!("host:version answered {v:?}")))
    }

    /// The devices the server knows (`host:devices`).
    pub async fn devices(&self) -> Result<Vec<Device>, AdbError> {
        let list = self.host_query("host:devices").await?;
        Ok(list
            .lines()
            .filter_map(|l| {
                let (serial, state) = l.split_once('\t')?;
                Some(Device { serial: serial.into(), state: state.trim().into() })
            })
            .collect())
    }

    /// `adb connect ADDR`: asks the server to reach a device over TCP (Wi-Fi debugging, an
    /// emulator). An address that was already connected is fine.
    pub async fn connect_device(&self, addr: &str) -> Result<String, AdbError> {
        let req = format!("host:connect:{addr}");
        let answer = self.host_query(&req).await?;
        if answer.starts_with("connected to") || answer.starts_with("already connected") {
            Ok(answer)
        } else {
            Err(AdbError::Refused { request: req, reason: answer })
        }
    }

    /// `adb disconnect ADDR`.
    pub async fn disconnect_device(&self, addr: &str) -> Result<String, AdbError> {
        self.host_query(&format!("host:disconnect:{addr}")).await
    }

    /// The device's features (`shell_v2`, `cmd`, …), from `host-serial:SERIAL:features`.
    pub async fn features(&self, serial: &str) -> Result<Vec<String>, AdbError> {
        let req = format!("host-serial:{serial}:features");
        Ok(self.host_query(&req).await?.split(',').map(str::to_string).filter(|f| !f.is_empty()).collect())
    }

    /// A connection switched to `serial` (any single device if `None`) with `service` open on it.
    pub async fn service(&self, serial: Option<&str>, service: &str) -> Result<TcpStream, AdbError> {
        timed(service, async {
            let mut s = self.open().await?;
            request(&mut s, &transport_request(serial)).await?;
            request(&mut s, service).await?;
            Ok(s)
        })
        .await
    }

    /// A byte stream to the device's abstract unix socket `name` (the agent's socket).
    pub async fn localabstract(&self, serial: Option<&str>, name: &str) -> Result<TcpStream, AdbError> {
        self.service(serial, &format!("localabstract:{name}")).await
    }

    /// Starts `cmd` in the device's shell (shell protocol v2: stdout, stderr and the exit code
    /// apart), keeping the stream for its output.
    pub async fn shell(&self, serial: Option<&str>, cmd: &str) -> Result<Shell, AdbError> {
        Ok(Shell::new(self.service(serial, &format!("shell,v2,raw:{cmd}")).await?))
    }

    /// Runs `cmd` to its end: (stdout, stderr, exit code).
    pub async fn run(
        &self,
        serial: Option<&str>,
        cmd: &str,
        limit: Duration,
    ) -> Result<(String, String, u8), AdbError> {
        let mut sh = self.shell(serial, cmd).await?;
        tokio::time::timeout(limit, sh.collect())
            .await
            .map_err(|_| AdbError::Timeout { request: cmd.into(), after: limit })?
    }

    /// Pushes `data` to `remote` with unix `mode` (e.g. 0o644).
    pub async fn push(
        &self,
        serial: Option<&str>,
        data: &[u8],
        remote: &str,
        mode: u32,
        mtime: u32,
    ) -> Result<(), AdbError> {
        let mut s = self.service(serial, "sync:").await?;
        timed("sync SEND", sync::send(&mut s, data, remote, mode, mtime)).await
    }

    /// `STAT` of a file on the device (`None`: not there).
    pub async fn stat(&self, serial: Option<&str>, remote: &str) -> Result<Option<Stat>, AdbError> {
        let mut s = self.service(serial, "sync:").await?;
        timed("sync STAT", sync::stat(&mut s, remote)).await
    }
}
