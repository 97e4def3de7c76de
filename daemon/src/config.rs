//! The daemon's configuration: TOML, with an embedded default so `atid` runs with no file. A bad
//! config is rejected with the file, the key and the reason.

use std::path::{Path, PathBuf};

use ati_core::calibration::{Consolidation, Mode, Strategy};
use ati_core::router::lap::LapRule;
use ati_core::{Reflex, SpecError, devices};
use serde::Deserialize;

pub const DEFAULT: &str = include_str!("../config/atid.toml");
pub const DEFAULT_NAME: &str = "<embedded atid.toml>";

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub store: StoreConfig,
    #[serde(default)]
    pub log: LogConfig,
    #[serde(rename = "modality")]
    pub modalities: Vec<ModalityConfig>,
    #[serde(default)]
    pub router: LapRule,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    pub path: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    pub filter: String,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self { filter: "info".into() }
    }
}

#[derive(Debug, Clone, Deserialize)]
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
}

fn alpha() -> f64 {
    ati_core::calibration::reward::LapReward::PAPER_ALPHA
}

impl Config {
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
                return Err(SpecError::new(file, key("reward_alpha"), format!("must be in [0, 1], got {}", m.reward_alpha)));
            }
            check_strategy(&m.strategy).map_err(|r| SpecError::new(file, key("strategy"), r))?;
            if !(m.consolidation.z.is_finite() && m.consolidation.z >= 0.0 && m.consolidation.sd_floor >= 0.0) {
                return Err(SpecError::new(file, key("consolidation"), "z and sd_floor must be finite and >= 0"));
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
        let r = &c.router;
        if !(r.tau_conf.is_finite() && (0.0..=1.0).contains(&r.tau_conf)) {
            return Err(SpecError::new(file, "router.tau_conf", format!("must be in [0, 1], got {}", r.tau_conf)));
        }
        if !(r.tau_valid.is_finite() && r.tau_valid >= 0.0) {
            return Err(SpecError::new(file, "router.tau_valid", format!("must be >= 0, got {}", r.tau_valid)));
        }
        Ok(c)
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
        Ok((file.clone(), Reflex::from_toml_str(&file, src)?))
    } else {
        Ok((device.to_string(), Reflex::load(Path::new(device))?))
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
    fn bad_configs_name_the_key() {
        let bad = |from: &str, to: &str| {
            assert!(DEFAULT.contains(from), "{from}");
            Config::parse("bad.toml", &DEFAULT.replacen(from, to, 1), Path::new(".")).unwrap_err()
        };
        assert_eq!(bad("tau_conf = 0.5", "tau_conf = 1.5").key, "router.tau_conf");
        assert_eq!(bad("reward_alpha = 0.9", "reward_alpha = 2.0").key, "modality[0].reward_alpha");
        assert_eq!(bad("epsilon = 0.3", "epsilon = 3.0").key, "modality[0].strategy");
        let e = bad("mode = \"learn\"", "mode = \"dream\"");
        assert_eq!(e.key, "mode");
        assert!(e.reason.contains("line"), "{e}");
        let e = bad("[store]", "[stor]");
        assert!(e.to_string().starts_with("bad.toml"), "{e}");
        let e = load_device("embedded:nope").unwrap_err();
        assert!(e.reason.contains("sim-camera"), "{e}");
    }
}
