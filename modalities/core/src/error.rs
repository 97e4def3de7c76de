//! Errors of the contract.

use std::fmt;

/// A rejected spec or config: which file, which key, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct SpecError {
    pub file: String,
    pub key: String,
    pub reason: String,
}

impl SpecError {
    pub fn new(file: impl Into<String>, key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { file: file.into(), key: key.into(), reason: reason.into() }
    }
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.file, self.reason)
        } else {
            write!(f, "{}: key `{}`: {}", self.file, self.key, self.reason)
        }
    }
}

/// A reading that cannot be used: the loop keeps its last good readings and reports this.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReadingError {
    #[error("unknown signal `{0}`")]
    UnknownSignal(String),
    #[error("signal `{signal}` is not finite ({value})")]
    NotFinite { signal: String, value: f64 },
    #[error("signal `{signal}` = {value} is outside its plausible range [{min}, {max}] {unit}")]
    OutOfRange { signal: String, value: f64, min: f64, max: f64, unit: String },
    #[error("signal `{0}` is missing")]
    Missing(String),
    #[error("expected {expected} values, got {got}")]
    WrongCount { expected: usize, got: usize },
}

impl SpecError {
    /// Converts a TOML parse error of `src` into a [`SpecError`] naming the line and, when the
    /// error points into a `key = value` line or a table header, the key.
    pub fn from_toml(file: &str, src: &str, e: &toml::de::Error) -> SpecError {
        let mut msg = e.message().to_string();
        let mut key = String::new();
        if let Some(span) = e.span() {
            let line = src[..span.start.min(src.len())].matches('\n').count() + 1;
            msg = format!("{msg} (line {line})");
            // The key on that line, if the error points into a `key = value` line.
            if let Some(text) = src.lines().nth(line - 1) {
                if let Some((k, _)) = text.split_once('=') {
                    key = k.trim().to_string();
                } else if text.trim_start().starts_with('[') {
                    key = text.trim().trim_matches(['[', ']']).to_string();
                }
            }
        }
        SpecError::new(file, key, msg)
    }
}
