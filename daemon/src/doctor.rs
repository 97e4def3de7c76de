//! `atid doctor`: what this machine gives the daemon, one line per check, each OK or what to do.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::config::Config;

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Ok,
    /// Not needed by this configuration, or optional; `serve` still runs.
    Warn,
    /// `serve` with this configuration will fail.
    Fail,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Check {
    pub name: &'static str,
    pub status: Status,
    /// What was found, or what is wrong and what to do.
    pub detail: String,
}

impl Check {
    fn new(name: &'static str, status: Status, detail: impl Into<String>) -> Self {
        Self { name, status, detail: detail.into() }
    }
}

/// Every check, in the order a user would fix them. `config` names the file in use (None: embedded).
pub async fn run(cfg: &Config, config: Option<&Path>, db: &Path) -> Vec<Check> {
    let mut out = vec![Check::new(
        "config",
        Status::Ok,
        config.map_or_else(|| crate::config::DEFAULT_NAME.to_string(), |p| p.display().to_string()),
    )];
    out.push(onnxruntime());
    out.extend(assets(cfg));
    out.push(audio(cfg));
    out.push(adb(cfg).await);
    out.push(store(db).await);
    for (name, addr) in [("grpc port", &cfg.server.grpc), ("http port", &cfg.server.http)] {
        out.push(port(name, addr));
    }
    out
}

fn onnxruntime() -> Check {
    let found = match ati_onnx::find_onnxruntime() {
        Ok(f) => f,
        Err(e) => return Check::new("onnx runtime", Status::Fail, e.to_string()),
    };
    match ati_onnx::environment() {
        Ok(_) => {
            let v = found.version().unwrap_or_else(|| "version not in the file name".into());
            Check::new("onnx runtime", Status::Ok, format!("{} ({v}, {})", found.path.display(), found.origin))
        }
        Err(e) => {
            Check::new("onnx runtime", Status::Fail, format!("{e}; set ORT_DYLIB_PATH to a libonnxruntime.so 1.32"))
        }
    }
}

/// Every model and data path the configuration names, through the asset search path.
fn assets(cfg: &Config) -> Vec<Check> {
    let a = cfg.assets();
    let mut wanted: Vec<(String, PathBuf)> = Vec::new();
    for m in &cfg.modalities {
        collect(&format!("{}.source", m.name), &toml::Value::Table(m.source.clone()), &mut wanted);
    }
    if cfg.escalation.l4 == "local" || cfg.escalation.l4.starts_with("openai+") {
        wanted.push(("escalation.local_model".into(), cfg.escalation.local_model.clone()));
    }
    // Where each was found, by the place on the search path (or the cache the embedded data unpack into).
    let mut from: Vec<(String, usize)> = Vec::new();
    let mut missing = Vec::new();
    for (key, p) in &wanted {
        match a.locate(p) {
            Ok((at, found)) => {
                let place = match found {
                    Some(pl) => pl.path.display().to_string(),
                    None if p.is_absolute() => "absolute paths".to_string(),
                    None => {
                        let root = at
                            .display()
                            .to_string()
                            .strip_suffix(&p.display().to_string())
                            .unwrap_or("")
                            .trim_end_matches('/')
                            .to_string();
                        format!("the embedded data, unpacked in {root}")
                    }
                };
                match from.iter_mut().find(|(f, _)| *f == place) {
                    Some((_, n)) => *n += 1,
                    None => from.push((place, 1)),
                }
            }
            Err(e) => missing.push(format!("{key}: {e}")),
        }
    }
    if missing.is_empty() {
        let said: Vec<String> = from.iter().map(|(place, n)| format!("{n} from {place}")).collect();
        vec![Check::new("models and data", Status::Ok, format!("{} found: {}", wanted.len(), said.join("; ")))]
    } else {
        missing
            .into_iter()
            .map(|m| {
                Check::new(
                    "models and data",
                    Status::Fail,
                    format!("{m}; `atid data install` puts the shipped ones in {}", user_dir()),
                )
            })
            .collect()
    }
}

fn user_dir() -> String {
    crate::assets::user_data_dir().map_or_else(|| "a data directory".into(), |d| d.display().to_string())
}

/// Keys of a backend's source whose values are paths to models or data.
const PATH_KEYS: [&str; 7] = ["model", "scenes", "path", "dir", "noise", "keywords", "agent"];

fn collect(at: &str, v: &toml::Value, out: &mut Vec<(String, PathBuf)>) {
    let toml::Value::Table(t) = v else { return };
    for (k, v) in t {
        let key = format!("{at}.{k}");
        match v {
            toml::Value::String(s) if PATH_KEYS.contains(&k.as_str()) || at.ends_with(".keywords") => {
                out.push((key, PathBuf::from(s)))
            }
            toml::Value::Table(_) if PATH_KEYS.contains(&k.as_str()) => collect(&key, v, out),
            toml::Value::Array(items) if PATH_KEYS.contains(&k.as_str()) => {
                for (i, item) in items.iter().enumerate() {
                    if let toml::Value::String(s) = item {
                        out.push((format!("{key}[{i}]"), PathBuf::from(s)));
                    }
                }
            }
            _ => {}
        }
    }
}

fn audio(cfg: &Config) -> Check {
    let live = cfg.modalities.iter().any(|m| m.kind() == "cpal");
    let unneeded = if live { Status::Fail } else { Status::Warn };
    match ati_audio::source::describe_inputs() {
        Ok(i) if !i.devices.is_empty() => Check::new(
            "audio input",
            Status::Ok,
            format!(
                "{}: {} input device(s), default {}; `atid audio devices` lists them",
                i.host,
                i.devices.len(),
                i.default.as_deref().unwrap_or("none")
            ),
        ),
        Ok(ati_audio::source::Inputs { host, .. }) => Check::new(
            "audio input",
            unneeded,
            format!("{host} lists no input device; `serve --mic` needs one (the default config does not)"),
        ),
        Err(e) => {
            Check::new("audio input", unneeded, format!("{e}; `serve --mic` needs one (the default config does not)"))
        }
    }
}

async fn adb(cfg: &Config) -> Check {
    let live = cfg.modalities.iter().any(|m| m.kind() == "adb");
    let unneeded = if live { Status::Fail } else { Status::Warn };
    let server = ati_phone::adb::AdbServer::new(ati_phone::adb::default_server());
    let probe = async {
        let v = server.version().await?;
        let d = server.devices().await?;
        Ok::<_, ati_phone::adb::AdbError>((v, d))
    };
    match tokio::time::timeout(Duration::from_secs(3), probe).await {
        Ok(Ok((v, devices))) => {
            let list: Vec<String> = devices.iter().map(|d| format!("{} ({})", d.serial, d.state)).collect();
            let status = if live && !devices.iter().any(|d| d.state == "device") { Status::Fail } else { Status::Ok };
            Check::new(
                "adb",
                status,
                format!(
                    "server {} (protocol {v}), devices: {}",
                    server.addr(),
                    if list.is_empty() { "none".into() } else { list.join(", ") }
                ),
            )
        }
        Ok(Err(e)) => Check::new(
            "adb",
            unneeded,
            format!("{e}; `serve --camera adb` needs it and a phone (the default config does not)"),
        ),
        Err(_) => Check::new("adb", unneeded, format!("the adb server at {} did not answer within 3 s", server.addr())),
    }
}

/// An existing store is opened (its migrations applied); for a new one, its folder must take a file.
async fn store(db: &Path) -> Check {
    let shown = std::path::absolute(db).unwrap_or_else(|_| db.to_path_buf()).display().to_string();
    if db.exists() {
        return match ati_store::Store::open(db).await {
            Ok(_) => Check::new("store", Status::Ok, format!("{shown} (SQLite, opens)")),
            Err(e) => Check::new("store", Status::Fail, format!("{e}; give another path with --db or [store] path")),
        };
    }
    let dir = db.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    match tempfile::NamedTempFile::new_in(dir) {
        Ok(_) => Check::new("store", Status::Ok, format!("{shown} (new; its folder is writable)")),
        Err(e) => Check::new(
            "store",
            Status::Fail,
            format!(
                "{shown}: cannot create a file in {}: {e}; give a writable path with --db or [store] path",
                dir.display()
            ),
        ),
    }
}

fn port(name: &'static str, addr: &str) -> Check {
    if addr.is_empty() {
        return Check::new(name, Status::Ok, "disabled");
    }
    match std::net::TcpListener::bind(addr) {
        Ok(_) => Check::new(name, Status::Ok, format!("{addr} is free")),
        Err(e) => Check::new(
            name,
            Status::Fail,
            format!("{addr}: {e} (another atid running? stop it, or pass --grpc/--http with another port)"),
        ),
    }
}

/// The report as a person reads it: one aligned line per check.
pub fn render(checks: &[Check]) -> String {
    let mut s = String::new();
    for c in checks {
        let tag = match c.status {
            Status::Ok => "ok  ",
            Status::Warn => "warn",
            Status::Fail => "FAIL",
        };
        s.push_str(&format!("{tag}  {:<16} {}\n", c.name, c.detail));
    }
    s
}
