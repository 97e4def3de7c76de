//! What every ATI command line does before its subcommand: the options every subcommand takes
//! (`--config`, `--db`, `--log-format`), the configuration they name and the log they set up.
//! `atid` and `ati-bench` (which `atid bench` runs) share it.

use std::path::{Path, PathBuf};

use ati_core::SpecError;

use crate::config::{self, Config, LogFormat};

/// The options every subcommand takes (flattened into each binary's parser).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct Globals {
    /// Configuration file (default: `$XDG_CONFIG_HOME/atid/atid.toml`, else `/etc/atid/atid.toml`,
    /// else the embedded atid.toml that `atid config` prints; `embedded`: that one, always).
    #[arg(long, global = true, env = "ATI_CONFIG")]
    pub config: Option<PathBuf>,
    /// SQLite store (overrides `[store] path`).
    #[arg(long, global = true, env = "ATI_DB")]
    pub db: Option<PathBuf>,
    /// Log lines as text or as JSON objects (overrides `[log] format`).
    #[arg(long, global = true, env = "ATI_LOG_FORMAT", value_enum)]
    pub log_format: Option<LogFormat>,
}

/// The configuration a command runs on, and where it came from.
#[derive(Debug, Clone)]
pub struct Launch {
    pub cfg: Config,
    /// The file it was read from (given or discovered); `None`: the embedded default.
    pub config_file: Option<PathBuf>,
    /// The file `--config` named (not a discovered one, not `embedded`).
    pub explicit_config: Option<PathBuf>,
    /// The store: `--db`, else `[store] path`.
    pub db: PathBuf,
    /// `--db`, if given.
    pub explicit_db: Option<PathBuf>,
}

impl Globals {
    /// Reads the configuration these options name and starts the log it configures (`RUST_LOG`
    /// overrides `[log] filter`). Call once per process.
    pub fn launch(&self) -> Result<Launch, SpecError> {
        // `--config embedded` (or ATI_CONFIG=embedded): the embedded default, whatever config files exist.
        let embedded = self.config.as_deref() == Some(Path::new("embedded"));
        let explicit_config = self.config.clone().filter(|_| !embedded);
        let config_file = if embedded { None } else { explicit_config.clone().or_else(config::discover) };
        let cfg = match &config_file {
            Some(p) => Config::load(p)?,
            None => Config::embedded()?,
        };
        let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| cfg.log.filter.clone());
        // Colours only on a terminal: a log file or a pipe gets plain `key=value` lines.
        let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let logs = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
        match self.log_format.unwrap_or(cfg.log.format) {
            LogFormat::Text => logs.with_ansi(ansi).init(),
            LogFormat::Json => logs.json().with_current_span(false).init(),
        }
        let from = config_file.as_deref().map_or_else(|| config::DEFAULT_NAME.to_string(), |p| p.display().to_string());
        tracing::debug!(config = %from, "configuration");
        let db = self.db.clone().unwrap_or_else(|| cfg.store.path.clone());
        Ok(Launch { cfg, config_file, explicit_config, db, explicit_db: self.db.clone() })
    }

    /// These options as the environment another ATI binary reads them from (what `atid bench`
    /// hands `ati-bench`).
    pub fn env(&self) -> Vec<(&'static str, std::ffi::OsString)> {
        let mut v = Vec::new();
        if let Some(c) = &self.config {
            v.push(("ATI_CONFIG", c.clone().into_os_string()));
        }
        if let Some(d) = &self.db {
            v.push(("ATI_DB", d.clone().into_os_string()));
        }
        if let Some(name) = self.log_format.and_then(|f| clap::ValueEnum::to_possible_value(&f)) {
            v.push(("ATI_LOG_FORMAT", name.get_name().into()));
        }
        v
    }
}

/// The error and its causes, each said once: a cause whose text its parent already contains (sqlx
/// wraps SQLite's message and also returns it as the source) is left out.
pub fn report(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

/// A binary's `main`: runs `run`, prints its error as `NAME: error: …` and exits non-zero on one.
pub fn exit(name: &str, run: impl FnOnce() -> anyhow::Result<()>) -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {}", report(&e));
            std::process::ExitCode::FAILURE
        }
    }
}
