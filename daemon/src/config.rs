//! The daemon's configuration: TOML, with an embedded default so `atid` runs with no file. A bad
//! config is rejected with the file, the key and the reason.

use std::path::{Path, PathBuf};

use ati_camera::lap::LapRule;
use ati_core::calibration::{Consolidation, Mode, Strategy};
use ati_core::{Reflex, SpecError, devices};
use serde::{Deserialize, Serialize};

pub const DEFAULT: &str = include_str!("../config/atid.toml");
pub const DEFAULT_NAME: &str = "<embedded atid.toml>";

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub store: StoreConfig,
    #[serde(default)]
    pub log: LogConfig,
    #[serde(rename = "modality")]
    pub modalities: Vec<ModalityConfig>,
    #[serde(default)]
    pub router: LapRule,
    #[serde(default)]
    pub server: ServerConfig,
    #[serde(default)]
    pub escalation: EscalationConfig,
    #[serde(default)]
    pub rerun: RerunConfig,
    #[serde(default)]
    pub paths: PathsConfig,
    /// The folder the config came from: relative asset paths resolve against it.
    #[serde(skip)]
    pub base: PathBuf,
}

/// `[server]`: where the control plane listens, and its limits.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// gRPC (Decision, Policy, Telemetry, health, reflection); "" disables it.
    pub grpc: String,
    /// REST + dashboard + /metrics; "" disables it.
    pub http: String,
    /// Bearer token for mutating calls; `ATI_TOKEN` overrides. Empty (and no `tokens`): a random
    /// one per start.
    pub token: String,
    /// More tokens, each `read` or `write`, held as the SHA-256 of the token (`atid token`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tokens: Vec<crate::token::HashedToken>,
    /// TLS on both listeners (`[server.tls] cert`, `key`, optional `client_ca`); reloaded on SIGHUP.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls: Option<crate::tls::TlsConfig>,
    /// Listen off loopback without TLS (tokens and decisions in the clear): only when this says so.
    pub insecure: bool,
    pub max_request_bytes: usize,
    pub request_timeout_ms: u64,
    /// An HTTP client must finish its request headers within this (slow-loris guard), ms.
    pub header_timeout_ms: u64,
    /// Open HTTP connections at most; more wait in the kernel's accept queue.
    pub max_http_connections: usize,
    /// Open gRPC connections at most; more wait in the kernel's accept queue. A gRPC client must
    /// send HTTP/2's preface within `header_timeout_ms` too.
    pub max_grpc_connections: usize,
    /// Where `[rerun] sink` used to be (configs and recordings written before it moved); read
    /// into `[rerun] sink` when that is empty.
    #[serde(skip_serializing)]
    pub rerun: Option<String>,
}

/// `[rerun]`: the live trace for the Rerun viewer.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RerunConfig {
    /// Where the trace goes: "" (nowhere), `save=FILE.rrd`, `connect` or `connect=URL` (a
    /// running viewer; default `rerun+http://127.0.0.1:9876/proxy`), `spawn` (start `rerun`).
    /// `--save`, `--connect` and `--spawn` override it.
    pub sink: String,
    /// Camera frames sent per second of the loop's clock, as JPEG (0: none).
    pub frames_per_s: f64,
    pub jpeg_quality: u8,
}

/// Where the Rerun trace goes (`[rerun] sink`; `--save`, `--connect`, `--spawn`).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum RerunSink {
    #[default]
    Off,
    Save(PathBuf),
    /// A running viewer's gRPC proxy.
    Connect(String),
    /// Start a viewer (`rerun` on the PATH) and stream to it.
    Spawn,
}

/// A `[rerun] sink` that names no sink.
#[derive(Debug, thiserror::Error)]
#[error("`{0}`: expected \"\", save=FILE.rrd, connect, connect=rerun+http://HOST:PORT/proxy or spawn")]
pub struct BadSink(pub String);

impl RerunSink {
    /// `[rerun] sink`: "", `save=FILE.rrd`, `connect`, `connect=URL` or `spawn`.
    pub fn parse(spec: &str) -> Result<RerunSink, BadSink> {
        let spec = spec.trim();
        Ok(match spec {
            "" => RerunSink::Off,
            "spawn" => RerunSink::Spawn,
            "connect" => RerunSink::Connect(re_sdk::DEFAULT_CONNECT_URL.to_string()),
            _ => match spec.split_once('=') {
                Some(("save", p)) if !p.is_empty() => RerunSink::Save(PathBuf::from(p)),
                Some(("connect", u)) if !u.is_empty() => RerunSink::Connect(u.to_string()),
                _ => return Err(BadSink(spec.to_string())),
            },
        })
    }
}

impl Default for RerunConfig {
    fn default() -> Self {
        Self { sink: String::new(), frames_per_s: 2.0, jpeg_quality: 80 }
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            grpc: "127.0.0.1:50051".into(),
            http: "127.0.0.1:8080".into(),
            token: String::new(),
            tokens: Vec::new(),
            tls: None,
            insecure: false,
            max_request_bytes: 4 << 20,
            request_timeout_ms: 5_000,
            header_timeout_ms: 10_000,
            max_http_connections: 512,
            max_grpc_connections: 512,
            rerun: None,
        }
    }
}

/// `[escalation]`: the frame router's inputs that the daemon supplies (§3.4).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EscalationConfig {
    /// Expected round trip to L4 and L4's inference time, ms.
    pub rtt_ms: f64,
    pub l4_inference_ms: f64,
    /// Deadline after the frame when a request gives none, ms.
    pub deadline_ms: f64,
    /// Cost of one escalation on the uncertainty scale: escalate only if uncertainty > cost.
    pub cost: f64,
    /// Where `serve` escalates: "local" (the higher-capacity classifier in this process),
    /// "grpc://HOST:PORT" (an Open Inference Protocol v2 server), "openai+http://HOST:PORT/v1" (a
    /// vision-language model behind an OpenAI-compatible chat-completions API; `model` is its
    /// model name, `ATI_VLM_API_KEY` its key), or "" (nowhere).
    pub l4: String,
    /// The OIP model name.
    pub model: String,
    /// Oldest an answer may be, from its frame, ms.
    pub ttl_ms: f64,
    /// The local L4's model folder (efficientnet_lite0.onnx, imagenet_labels.txt).
    pub local_model: PathBuf,
}

impl Default for EscalationConfig {
    fn default() -> Self {
        Self {
            rtt_ms: 2_000.0,
            l4_inference_ms: 220.0,
            deadline_ms: 3_000.0,
            cost: 0.1,
            l4: "local".into(),
            model: "imagenet-l4".into(),
            ttl_ms: 3_000.0,
            local_model: PathBuf::from("models/efficientnet-lite0"),
        }
    }
}

/// `[paths]`: where models and data are found beyond the config's folder and the working
/// directory (see [`crate::assets`]).
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathsConfig {
    /// A data directory searched before `ATI_DATA_DIR`, `$XDG_DATA_HOME/atid` and `/usr/share/atid`.
    pub data: Option<PathBuf>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    pub path: PathBuf,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    pub filter: String,
    /// `text` (a person reading) or `json` (one object per line, for a log pipeline);
    /// `--log-format` overrides.
    pub format: LogFormat,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    #[default]
    Text,
    Json,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self { filter: "info".into(), format: LogFormat::Text }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ModalityConfig {
    pub name: String,
    pub device: String,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub mode: Mode,
    #[serde(default)]
    pub strategy: Strategy,
    #[serde(default)]
    pub consolidation: Consolidation,
    #[serde(default = "alpha")]
    pub reward_alpha: f64,
    /// Where readings (and frames) come from: `{ kind = "…", … }`, resolved through the backend
    /// registry (`atid check` lists the kinds).
    #[serde(default = "scripted")]
    pub source: toml::Table,
    /// Take the readings of the same names from this modality's published readings, one tick
    /// late (the camera's acc/gyro from the IMU).
    #[serde(default)]
    pub signals_from: Option<String>,
}

fn scripted() -> toml::Table {
    let mut t = toml::Table::new();
    t.insert("kind".into(), toml::Value::String("scripted".into()));
    t
}

fn alpha() -> f64 {
    ati_camera::reward::LapReward::PAPER_ALPHA
}

impl ModalityConfig {
    /// Its device spec and L1/L2 loop, as configured (no table or statistics loaded).
    pub fn episode_loop(&self) -> Result<ati_runtime::EpisodeLoop, SpecError> {
        let (file, reflex) = load_device(&self.device)?;
        let lc = ati_runtime::LoopConfig {
            strategy: self.strategy,
            seed: self.seed,
            mode: self.mode,
            consolidation: self.consolidation,
        };
        ati_runtime::EpisodeLoop::new(file, reflex, &lc)
    }

    /// The source's backend kind.
    pub fn kind(&self) -> &str {
        self.source.get("kind").and_then(|k| k.as_str()).unwrap_or("")
    }
}

impl Config {
    /// Switches every modality whose source a live kind of the command-line option `option`
    /// stands in for (`serve --camera adb`, `serve --mic`) to that kind: `kind` names it, or `None`
    /// takes the option's only one; `params` go into its source table. Returns how many
    /// modalities changed, or why none could.
    pub fn stand_in(
        &mut self,
        option: &str,
        kind: Option<&str>,
        params: &[(&str, toml::Value)],
    ) -> Result<usize, String> {
        let registry = crate::backends::registry();
        let offered: Vec<_> = registry.stand_ins(option).collect();
        let names = || offered.iter().map(|(k, _)| *k).collect::<Vec<_>>().join(", ");
        let (live, s) = match kind {
            Some(k) => offered
                .iter()
                .find(|(o, _)| *o == k)
                .copied()
                .ok_or_else(|| format!("--{option} `{k}`: expected one of {}", names()))?,
            None if offered.len() == 1 => offered[0],
            None => return Err(format!("--{option}: name one of {}", names())),
        };
        let mut n = 0;
        for m in &mut self.modalities {
            if s.replaces.contains(&m.kind()) {
                m.source = s.source(live, &m.source, params);
                if let Some(d) = s.device {
                    m.device = d.into();
                }
                if s.own_signals {
                    m.signals_from = None;
                }
                n += 1;
            }
        }
        if n == 0 {
            return Err(format!(
                "--{option} {live}: no modality in the configuration has a source it stands in for ({})",
                s.replaces.join(", ")
            ));
        }
        Ok(n)
    }

    /// `--camera KIND[:SERIAL]` (with `--agent JAR`, the agent to push to a phone): [`Self::stand_in`]
    /// for the option `camera`, the serial and the agent in the live source's table.
    pub fn stand_in_camera(&mut self, arg: &str, agent: Option<&Path>) -> Result<usize, String> {
        let (kind, serial) = arg.split_once(':').unwrap_or((arg, ""));
        let mut params: Vec<(&str, toml::Value)> = Vec::new();
        if !serial.is_empty() {
            params.push(("serial", serial.into()));
        }
        if let Some(a) = agent {
            params.push(("agent", std::path::absolute(a).unwrap_or(a.to_path_buf()).display().to_string().into()));
        }
        self.stand_in("camera", Some(kind), &params)
    }

    /// The embedded default.
    pub fn embedded() -> Result<Self, SpecError> {
        Self::parse(DEFAULT_NAME, DEFAULT, Path::new("."))
    }

    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|e| SpecError::new(&file, "", format!("cannot read: {e}")))?;
        Self::parse(&file, &src, path.parent().unwrap_or(Path::new(".")))
    }

    /// Parses and validates; device paths are resolved against `base`.
    pub fn parse(file: &str, src: &str, base: &Path) -> Result<Self, SpecError> {
        let mut c: Config = toml::from_str(src).map_err(|e| SpecError::from_toml(file, src, &e))?;
        if c.modalities.is_empty() {
            return Err(SpecError::new(file, "modality", "at least one [[modality]] is needed"));
        }
        for (i, m) in c.modalities.iter_mut().enumerate() {
            let key = |k: &str| format!("modality[{i}].{k}");
            if m.name.is_empty() || !m.name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_') {
                return Err(SpecError::new(file, key("name"), format!("`{}` must be non-empty [A-Za-z0-9_-]", m.name)));
            }
            if !(0.0..=1.0).contains(&m.reward_alpha) {
                return Err(SpecError::new(
                    file,
                    key("reward_alpha"),
                    format!("must be in [0, 1], got {}", m.reward_alpha),
                ));
            }
            check_strategy(&m.strategy).map_err(|r| SpecError::new(file, key("strategy"), r))?;
            if let Err(e) = m.consolidation.check() {
                return Err(SpecError::new(file, key("consolidation"), e.to_string()));
            }
            if !m.device.starts_with("embedded:") {
                let p = base.join(&m.device);
                m.device = p.display().to_string();
            }
        }
        for (i, m) in c.modalities.iter().enumerate() {
            if c.modalities[..i].iter().any(|o| o.name == m.name) {
                return Err(SpecError::new(file, format!("modality[{i}].name"), format!("`{}` is used twice", m.name)));
            }
        }
        check_sources(file, &c.modalities)?;
        c.base = base.to_path_buf();
        let r = &c.router;
        if !(r.tau_conf.is_finite() && (0.0..=1.0).contains(&r.tau_conf)) {
            return Err(SpecError::new(file, "router.tau_conf", format!("must be in [0, 1], got {}", r.tau_conf)));
        }
        if !(r.tau_valid.is_finite() && r.tau_valid >= 0.0) {
            return Err(SpecError::new(file, "router.tau_valid", format!("must be >= 0, got {}", r.tau_valid)));
        }
        let sv = &c.server;
        for (k, a) in [("server.grpc", &sv.grpc), ("server.http", &sv.http)] {
            if !a.is_empty() && a.parse::<std::net::SocketAddr>().is_err() {
                return Err(SpecError::new(file, k, format!("`{a}` is not an address like 127.0.0.1:50051")));
            }
        }
        for (i, t) in sv.tokens.iter().enumerate() {
            crate::token::parse_hash(&t.sha256)
                .map_err(|r| SpecError::new(file, format!("server.tokens[{i}].sha256"), r))?;
        }
        if sv.max_request_bytes < 1024 {
            return Err(SpecError::new(file, "server.max_request_bytes", "must be at least 1024"));
        }
        if sv.request_timeout_ms == 0 {
            return Err(SpecError::new(file, "server.request_timeout_ms", "must be at least 1"));
        }
        if let Some(old) = c.server.rerun.take().filter(|s| !s.is_empty()) {
            tracing::warn!(file, "`[server] rerun` has moved to `[rerun] sink`; read from there");
            if c.rerun.sink.is_empty() {
                c.rerun.sink = old;
            }
        }
        let rr = &c.rerun;
        RerunSink::parse(&rr.sink).map_err(|e| SpecError::new(file, "rerun.sink", e.to_string()))?;
        if !(rr.frames_per_s.is_finite() && (0.0..=240.0).contains(&rr.frames_per_s)) {
            return Err(SpecError::new(
                file,
                "rerun.frames_per_s",
                format!("must be in 0..=240, got {}", rr.frames_per_s),
            ));
        }
        if !(1..=100).contains(&rr.jpeg_quality) {
            return Err(SpecError::new(
                file,
                "rerun.jpeg_quality",
                format!("must be in 1..=100, got {}", rr.jpeg_quality),
            ));
        }
        let e = &c.escalation;
        let openai =
            e.l4.strip_prefix("openai+").is_some_and(|b| b.starts_with("http://") || b.starts_with("https://"));
        if !(e.l4.is_empty() || e.l4 == "local" || e.l4.starts_with("grpc://") || e.l4.starts_with("http://") || openai)
        {
            return Err(SpecError::new(
                file,
                "escalation.l4",
                format!(
                    "`{}`: expected \"local\", \"grpc://HOST:PORT\", \"openai+http(s)://HOST:PORT/v1\" or \"\"",
                    e.l4
                ),
            ));
        }
        for (k, v) in [
            ("rtt_ms", e.rtt_ms),
            ("l4_inference_ms", e.l4_inference_ms),
            ("deadline_ms", e.deadline_ms),
            ("cost", e.cost),
            ("ttl_ms", e.ttl_ms),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SpecError::new(
                    file,
                    format!("escalation.{k}"),
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        Ok(c)
    }
}

/// Every source against its backend kind; every link (a backend reading another modality's bus
/// topic, a modality borrowing another's readings) to a modality that exists, and a backend's
/// link to one listed before it that publishes the topic.
fn check_sources(file: &str, ms: &[ModalityConfig]) -> Result<(), SpecError> {
    let reg = crate::backends::registry();
    let mut checked = Vec::new();
    for (i, m) in ms.iter().enumerate() {
        let c = reg.check(&m.source).map_err(|e| match e {
            ati_runtime::BackendError::Config { key, reason } => {
                SpecError::new(file, format!("modality[{i}].source.{key}"), reason)
            }
            other => SpecError::new(file, format!("modality[{i}].source"), other.to_string()),
        })?;
        checked.push(c);
    }
    for (i, (m, c)) in ms.iter().zip(&checked).enumerate() {
        for (target, topic) in &c.links {
            let ok = ms[..i].iter().zip(&checked).any(|(o, oc)| &o.name == target && oc.publishes.contains(topic));
            if !ok {
                return Err(SpecError::new(
                    file,
                    format!("modality[{i}].source"),
                    format!(
                        "`{target}` must be a modality listed before `{}` whose source publishes `{topic}`",
                        m.name
                    ),
                ));
            }
        }
        if let Some(from) = &m.signals_from
            && (from == &m.name || !ms.iter().any(|o| &o.name == from))
        {
            return Err(SpecError::new(
                file,
                format!("modality[{i}].signals_from"),
                format!("`{from}` must be another configured modality"),
            ));
        }
    }
    Ok(())
}

/// The config file used when none is given: `$XDG_CONFIG_HOME/atid/atid.toml` (or
/// `~/.config/atid/atid.toml`), else `/etc/atid/atid.toml`, if it exists; else None (the embedded default).
pub fn discover() -> Option<PathBuf> {
    let user = std::env::var_os("XDG_CONFIG_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").filter(|h| !h.is_empty()).map(|h| PathBuf::from(h).join(".config")))
        .map(|d| d.join("atid/atid.toml"));
    user.into_iter().chain([PathBuf::from("/etc/atid/atid.toml")]).find(|p| p.is_file())
}

impl Config {
    /// Where this config's relative model and data paths are looked up.
    pub fn assets(&self) -> crate::assets::Assets {
        let data = self.paths.data.as_ref().map(|d| self.base.join(d));
        crate::assets::Assets::new(&self.base, data.as_deref())
    }
}

fn check_strategy(s: &Strategy) -> Result<(), String> {
    let ok = match *s {
        Strategy::EpsilonGreedy { epsilon, decay, min_epsilon } => {
            (0.0..=1.0).contains(&epsilon) && (0.0..=1.0).contains(&min_epsilon) && decay.is_finite() && decay >= 0.0
        }
        Strategy::Ucb1 { c } => c.is_finite() && c >= 0.0,
        Strategy::Thompson { prior_mean, prior_sd, propensity_draws } => {
            prior_mean.is_finite() && prior_sd.is_finite() && prior_sd > 0.0 && propensity_draws > 0
        }
        Strategy::Lucb { uniform } => (0.0..=1.0).contains(&uniform),
        Strategy::TopTwo { beta, prior_mean, prior_sd, propensity_draws } => {
            (0.0..=1.0).contains(&beta)
                && prior_mean.is_finite()
                && prior_sd.is_finite()
                && prior_sd > 0.0
                && propensity_draws > 0
        }
    };
    if ok { Ok(()) } else { Err(format!("parameters out of range: {s:?}")) }
}

/// Loads a device spec named in a config: `embedded:NAME` or a path.
pub fn load_device(device: &str) -> Result<(String, Reflex), SpecError> {
    if let Some(name) = device.strip_prefix("embedded:") {
        let (_, src) = devices::ALL.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            let known: Vec<&str> = devices::ALL.iter().map(|(n, _)| *n).collect();
            SpecError::new(device, "device", format!("no embedded device `{name}` (embedded: {})", known.join(", ")))
        })?;
        let file = format!("<embedded {name}.toml>");
        Ok((file.clone(), Reflex::from_toml_str_with(&file, src, crate::backends::RULES)?))
    } else {
        Ok((device.to_string(), Reflex::load_with(Path::new(device), crate::backends::RULES)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid_and_its_devices_load() {
        let c = Config::embedded().unwrap();
        assert_eq!(c.modalities[0].name, "camera");
        for m in &c.modalities {
            load_device(&m.device).unwrap();
        }
    }

    #[test]
    fn camera_adb_swaps_the_simulated_camera_for_the_phone() {
        let mut c = Config::embedded().unwrap();
        let params = [("serial", "R5CX123".into()), ("agent", "/opt/ati-agent.jar".into())];
        assert_eq!(c.stand_in("camera", Some("adb"), &params), Ok(1));
        let cam = &c.modalities[0];
        assert_eq!(
            (cam.kind(), cam.device.as_str(), cam.signals_from.as_deref()),
            ("adb", "embedded:s25-camera", None)
        );
        assert_eq!(cam.source.get("serial").and_then(|v| v.as_str()), Some("R5CX123"));
        assert_eq!(cam.source.get("model").and_then(|v| v.as_str()), Some("models/efficientnet-lite0"));
        let checked = crate::backends::registry().check(&cam.source).unwrap();
        assert_eq!(checked.kind, "adb");
        load_device(&cam.device).unwrap();
        // The IMU still rides the camera: the phone publishes its own 3-axis samples.
        assert!(checked.publishes.contains(&"imu_sample"));
        let e = c.stand_in("camera", Some("adb"), &[]).unwrap_err();
        assert!(e.contains("no modality") && e.contains("sim_camera"), "{e}");
        let e = c.stand_in("camera", Some("usb"), &[]).unwrap_err();
        assert!(e.contains("`usb`") && e.contains("adb"), "{e}");
    }

    #[test]
    fn mic_swaps_the_scenario_for_live_capture_with_the_same_spotter() {
        let mut c = Config::embedded().unwrap();
        let before =
            c.modalities.iter().find(|m| m.kind() == "scenario").map(|m| m.source.get("model").cloned()).unwrap();
        assert_eq!(c.stand_in("mic", None, &[("device", "hw:1".into())]), Ok(1));
        let mic = c.modalities.iter().find(|m| m.kind() == "cpal").unwrap();
        assert_eq!(mic.source.get("device").and_then(|v| v.as_str()), Some("hw:1"));
        assert_eq!(mic.source.get("model").cloned(), before);
        crate::backends::registry().check(&mic.source).unwrap();
    }

    #[test]
    fn bad_configs_name_the_key() {
        let bad = |from: &str, to: &str| {
            assert!(DEFAULT.contains(from), "{from}");
            Config::parse("bad.toml", &DEFAULT.replacen(from, to, 1), Path::new(".")).unwrap_err()
        };
        assert_eq!(bad("tau_conf = 0.5", "tau_conf = 1.5").key, "router.tau_conf");
        assert_eq!(bad("reward_alpha = 0.9", "reward_alpha = 2.0").key, "modality[0].reward_alpha");
        assert_eq!(bad("uniform = 0.05", "uniform = 3.0").key, "modality[0].strategy");
        let e = bad("delta = 0.05", "delta = 1.5");
        assert_eq!(e.key, "modality[0].consolidation");
        assert!(e.reason.contains("delta") && e.reason.contains("(0, 1)"), "{e}");
        assert_eq!(bad("epsilon = 0.05", "epsilon = -1.0").key, "modality[0].consolidation");
        // The old rule's `z` is refused by name.
        let e = bad("epsilon = 0.05", "epsilon = 0.05, z = 1.0");
        assert!(e.key.ends_with("consolidation") && e.reason.contains("unknown field `z`"), "{e}");
        let e = bad("mode = \"learn\"", "mode = \"dream\"");
        assert_eq!(e.key, "mode");
        assert!(e.reason.contains("line"), "{e}");
        let e = bad("[store]", "[stor]");
        assert!(e.to_string().starts_with("bad.toml"), "{e}");
        assert_eq!(bad(r#"of = "camera""#, r#"of = "nope""#).key, "modality[1].source");
        assert_eq!(bad(r#"signals_from = "imu""#, r#"signals_from = "imu2""#).key, "modality[0].signals_from");
        assert_eq!(bad(r#"light = "alternating""#, r#"light = "dusk""#).key, "modality[0].source.light");
        let e = bad(r#"kind = "sim_camera""#, r#"kind = "sim_kamera""#);
        assert_eq!(e.key, "modality[0].source.kind");
        assert!(e.reason.contains("sim_camera") && e.reason.contains("scenario"), "{e}");
        let e = load_device("embedded:nope").unwrap_err();
        assert!(e.reason.contains("sim-camera"), "{e}");
        assert_eq!(bad(r#"l4 = "local""#, r#"l4 = "openai+ftp://x""#).key, "escalation.l4");
    }

    /// The Debian package's /etc/atid/atid.toml is this default with the store and the data moved.
    #[test]
    fn the_packaged_config_is_the_default_with_its_paths() {
        let expected = DEFAULT
            .replacen(
                "# atid's embedded default configuration. `atid config` prints it; `--config FILE` replaces it.",
                "# /etc/atid/atid.toml: atid's embedded default (`atid config`) with the store and the data where\n# \
                    the Debian package puts them. Edit it and `systemctl restart atid`.",
                1,
            )
            .replacen(
                "path = \"atid.db\"          # SQLite file (WAL); relative paths are relative to the \
                    working directory",
                "path = \"/var/lib/atid/atid.db\"   # SQLite file (WAL), in the service's \
                    StateDirectory\n\n[paths]\ndata = \"/usr/share/atid\"          # models and data, as the package \
                    installs them",
                1,
            );
        let packaged = include_str!("../../packaging/atid.toml");
        assert!(
            packaged == expected,
            "packaging/atid.toml has drifted from the embedded default; it should read:\n{expected}"
        );
        let c = Config::parse("atid.toml", packaged, Path::new("/etc/atid")).unwrap();
        assert_eq!(
            (c.store.path.as_path(), c.paths.data.as_deref()),
            (Path::new("/var/lib/atid/atid.db"), Some(Path::new("/usr/share/atid")))
        );
    }

    #[test]
    fn the_rerun_sink_is_read_from_where_it_used_to_be_and_a_bad_one_is_named() {
        let old =
            DEFAULT.replacen("max_grpc_connections = 512", "max_grpc_connections = 512\nrerun = \"save=old.rrd\"", 1);
        let c = Config::parse("old.toml", &old, Path::new(".")).unwrap();
        assert_eq!(c.rerun.sink, "save=old.rrd");
        let bad = |from: &str, to: &str| {
            Config::parse("x.toml", &DEFAULT.replacen(from, to, 1), Path::new(".")).unwrap_err().key
        };
        assert_eq!(bad("sink = \"\"", "sink = \"viewer\""), "rerun.sink");
        assert_eq!(bad("frames_per_s = 2.0", "frames_per_s = nan"), "rerun.frames_per_s");
    }

    /// A config written before a key existed (a recording's) still loads: every section's new keys
    /// have defaults.
    #[test]
    fn a_config_without_the_newer_keys_loads() {
        let old = DEFAULT.replacen("format = \"text\"", "", 1);
        let c = Config::parse("old.toml", &old, Path::new(".")).unwrap();
        assert_eq!(c.log.format, LogFormat::Text);
        let start = DEFAULT.find("[rerun]").unwrap();
        let end = DEFAULT[start..].find("\n\n").map_or(DEFAULT.len(), |n| start + n);
        let c =
            Config::parse("old.toml", &format!("{}{}", &DEFAULT[..start], &DEFAULT[end..]), Path::new(".")).unwrap();
        assert_eq!((c.rerun.sink.as_str(), c.rerun.frames_per_s), ("", 2.0));
    }

    #[test]
    fn l4_may_be_a_vision_language_model() {
        let src = DEFAULT.replacen(r#"l4 = "local""#, r#"l4 = "openai+http://127.0.0.1:8000/v1""#, 1);
        let c = Config::parse("vlm.toml", &src, Path::new(".")).unwrap();
        assert_eq!(c.escalation.l4, "openai+http://127.0.0.1:8000/v1");
    }

    #[test]
    fn sink_specs_parse_and_a_bad_one_is_named() {
        assert_eq!(RerunSink::parse("").unwrap(), RerunSink::Off);
        assert_eq!(RerunSink::parse("save=a.rrd").unwrap(), RerunSink::Save("a.rrd".into()));
        assert_eq!(RerunSink::parse("connect").unwrap(), RerunSink::Connect(re_sdk::DEFAULT_CONNECT_URL.into()));
        assert_eq!(
            RerunSink::parse("connect=rerun+http://h:1/proxy").unwrap(),
            RerunSink::Connect("rerun+http://h:1/proxy".into())
        );
        assert_eq!(RerunSink::parse("spawn").unwrap(), RerunSink::Spawn);
        let e = RerunSink::parse("save=").unwrap_err().to_string();
        assert!(e.starts_with("`save=`: expected"), "{e}");
        assert!(RerunSink::parse("viewer").is_err());
    }
}
