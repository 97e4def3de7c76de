//! Helpers for end-to-end tests: find the `atid` binary the workspace built, run it in a temp dir.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `atid` binary: `$ATID_BIN`, or `target/debug/atid` of this workspace (`./dev test` builds it).
pub fn atid_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("ATID_BIN") {
        return PathBuf::from(p);
    }
    workspace_bin("atid")
}

/// A binary of this workspace in `target/debug` (`./dev test` builds them all).
pub fn workspace_bin(name: &str) -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root.join("target"));
    let p = target.join("debug").join(name);
    assert!(p.exists(), "{} not found: build it first (`cargo build --workspace --bins`)", p.display());
    p
}

/// `atid` in `dir` with the given arguments.
pub fn atid(dir: &std::path::Path) -> Command {
    let mut c = Command::new(atid_bin());
    // No config file of this machine (`~/.config/atid`, `/etc/atid`) may stand in for the embedded default.
    c.current_dir(dir).env("ATI_CONFIG", "embedded").env_remove("ATI_DB").env("RUST_LOG", "warn");
    c
}

pub fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// The project's Python (`$ATI_PYTHON`, or `.venv/bin/python`, which `./dev setup` installs).
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("ATI_PYTHON") {
        return PathBuf::from(p);
    }
    let p = repo().join(".venv/bin/python");
    assert!(p.exists(), "{} not found: run `./dev setup` (it installs grpcio, rerun-sdk and selenium)", p.display());
    p
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A running `atid serve` on OS-chosen loopback ports; stopped with SIGTERM on drop.
pub struct Daemon {
    pub child: std::process::Child,
    pub grpc: String,
    pub http: String,
}

impl Daemon {
    /// Starts `atid serve` in `dir` with `ATI_TOKEN=token` and extra arguments.
    pub fn start(dir: &std::path::Path, token: &str, extra: &[&str]) -> Daemon {
        let mut c = atid(dir);
        c.args(["serve", "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"]).args(extra).env("ATI_TOKEN", token);
        Daemon::spawn(c)
    }

    /// Spawns an `atid serve` command (its stdout taken here) and waits until it listens.
    pub fn spawn(mut c: Command) -> Daemon {
        use std::io::BufRead;
        let mut child = c.stdout(std::process::Stdio::piped()).spawn().expect("spawn atid");
        let out = child.stdout.take().expect("stdout");
        let mut lines = std::io::BufReader::new(out).lines();
        let line = lines
            .find_map(|l| l.ok().filter(|l| l.starts_with("atid listening")))
            .expect("atid exited before listening");
        let field =
            |k: &str| line.split_whitespace().find_map(|w| w.strip_prefix(k)).map(str::to_string).unwrap_or_default();
        let (grpc, http) = (field("grpc="), field("http="));
        // Keep draining stdout so the daemon never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Daemon { child, grpc, http }
    }

    /// SIGTERM and wait; returns whether it exited 0.
    pub fn stop(&mut self) -> bool {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        self.child.wait().map(|s| s.success()).unwrap_or(false)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.stop();
        }
    }
}

/// `GET path` on an HTTP address with a bearer token (empty: none); returns the body.
pub fn http_get(addr: &str, path: &str, token: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).expect("connect to atid's HTTP port");
    let auth = if token.is_empty() { String::new() } else { format!("Authorization: Bearer {token}\r\n") };
    write!(s, "GET {path} HTTP/1.1\r\nHost: e2e\r\n{auth}Connection: close\r\n\r\n").expect("send the request");
    let mut out = String::new();
    s.read_to_string(&mut out).expect("read the response");
    out.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or(out)
}

/// One HTTP/1.1 request with a bearer token (empty: none), `Connection: close` and 10 s timeouts:
/// (status, body); `None` if the connection or the exchange failed (the daemon is gone, or cut it).
pub fn request(addr: &str, method: &str, path: &str, body: &str, token: &str) -> Option<(u16, String)> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(10))).ok()?;
    s.set_write_timeout(Some(std::time::Duration::from_secs(10))).ok()?;
    let auth = if token.is_empty() { String::new() } else { format!("Authorization: Bearer {token}\r\n") };
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Type: application/json\r\nContent-Length: \
            {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let status = out.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, out.split_once("\r\n\r\n")?.1.to_string()))
}

/// The value of the sample `series` (name and labels, exactly as exposed) in a Prometheus text.
pub fn metric(text: &str, series: &str) -> Option<f64> {
    text.lines().find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.trim().parse().ok())
}

/// Runs a script of `tests/python` with the project's Python; panics with its output on failure.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let o =
        Command::new(python()).arg(repo().join("tests/python").join(script)).args(args).output().expect("run python");
    let (out, err) = text(&o);
    assert!(o.status.success(), "{script} failed ({}):\n{out}\n{err}", o.status);
    out
}

#[path = "support/phone.rs"]
pub mod phone;

/// A small tmpfs mounted for one test (root only), unmounted when dropped.
pub struct SmallDisk(pub std::path::PathBuf);

impl SmallDisk {
    /// Mounts `size` of tmpfs at `at`; `None` (with the reason on stderr) when this user may not mount.
    pub fn mount(at: &std::path::Path, size: &str) -> Option<SmallDisk> {
        std::fs::create_dir_all(at).expect("the mount point");
        let o = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .expect("run mount");
        if o.status.success() {
            return Some(SmallDisk(at.to_path_buf()));
        }
        let root = text(&std::process::Command::new("id").arg("-u").output().expect("run id")).0.trim() == "0";
        assert!(!root, "root could not mount a tmpfs: {}", text(&o).1);
        eprintln!("SKIPPED: a full disk needs a tmpfs mount, which only root can make here ({})", text(&o).1.trim());
        None
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
    }
}
