//! # ati-onnx — finding and loading ONNX Runtime
//!
//! `ort` is built with `load-dynamic`: no runtime is downloaded at build time. The shared library
//! is found, in order, through `ORT_DYLIB_PATH`, beside the executable (its folder and `../lib`),
//! the system library path (`LD_LIBRARY_PATH`, then the usual library folders), or an installed
//! `onnxruntime` wheel (an active virtualenv, a project `.venv` above the working directory or the
//! executable, the user's and the system's site-packages). [`find_onnxruntime`] says which.
//! Every modality's L3 sessions are built on the one process-wide [`environment`].

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub use ort;

#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime not found: set ORT_DYLIB_PATH to libonnxruntime.so (1.32), put it beside atid or on the library \
            path, or `pip install onnxruntime==1.32.0` (looked in: {0})"
    )]
    Missing(String),
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    Load { path: String, reason: String },
}

/// Loading or running an L3 model: the one error type of every modality's models.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The model file is not there (`what`: "model file", "keyword model").
    #[error("{what} {path} not found")]
    ModelMissing { what: &'static str, path: String },
    /// ONNX Runtime could not load it.
    #[error("cannot load {what} {path}: {reason}")]
    Model { what: &'static str, path: String, reason: String },
    /// It loaded, but its inputs or outputs are not what the modality feeds and reads.
    #[error("{what} {path} is not {expected}: {reason}")]
    WrongModel { what: &'static str, path: String, expected: &'static str, reason: String },
    /// A file the model comes with (its labels, its summary) is unreadable or malformed.
    #[error("{what} {path}: {reason}")]
    Companion { what: &'static str, path: String, reason: String },
    #[error("inference failed: {0}")]
    Inference(String),
}

/// The library found, and through which rule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    pub path: PathBuf,
    /// `ORT_DYLIB_PATH`, `beside the executable`, `on the library path`, or `in an onnxruntime wheel`.
    pub origin: &'static str,
}

impl Found {
    /// The version in the library's file name (`libonnxruntime.so.1.32.0` → 1.32.0), if it has one.
    pub fn version(&self) -> Option<String> {
        let name = self.path.file_name()?.to_str()?;
        let v = name.split_once(".so.")?.1;
        (!v.is_empty()).then(|| v.to_string())
    }
}

fn lib_in(dir: &Path) -> Option<PathBuf> {
    let mut hits: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .map(|f| f.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n == "libonnxruntime.so" || n.starts_with("libonnxruntime.so."))
        })
        .collect();
    // The versioned name sorts after the bare one: prefer the real file over a dangling link.
    hits.sort();
    // Canonical: `../lib` spelled out, and a link named by the file it points to (its version).
    hits.into_iter().rev().find(|p| p.exists()).map(|p| p.canonicalize().unwrap_or(p))
}

/// `site-packages` (or `dist-packages`) folders under `lib` of a Python prefix.
fn site_packages(prefix: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for lib in ["lib", "lib64"] {
        let Ok(pys) = std::fs::read_dir(prefix.join(lib)) else { continue };
        for py in pys.flatten() {
            for sp in ["site-packages", "dist-packages"] {
                out.push(py.path().join(sp));
            }
        }
    }
    out
}

/// Where `libonnxruntime.so` is, by the rules in the crate's doc; the error lists where it looked.
pub fn find_onnxruntime() -> Result<Found, RuntimeError> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return Ok(Found { path: PathBuf::from(p), origin: "ORT_DYLIB_PATH" });
    }
    let exe = std::env::current_exe().ok();
    let mut dirs: Vec<(PathBuf, &'static str)> = Vec::new();
    if let Some(d) = exe.as_deref().and_then(Path::parent) {
        dirs.push((d.to_path_buf(), "beside the executable"));
        dirs.push((d.join("../lib"), "beside the executable"));
        dirs.push((d.join("../lib/atid"), "beside the executable"));
    }
    for d in std::env::var("LD_LIBRARY_PATH").unwrap_or_default().split(':').filter(|d| !d.is_empty()) {
        dirs.push((PathBuf::from(d), "on the library path"));
    }
    for d in ["/usr/local/lib", "/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib"] {
        dirs.push((PathBuf::from(d), "on the library path"));
    }
    let mut prefixes: Vec<PathBuf> = Vec::new();
    if let Some(v) = std::env::var_os("VIRTUAL_ENV").filter(|v| !v.is_empty()) {
        prefixes.push(PathBuf::from(v));
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Some(e) = &exe {
        roots.extend(e.ancestors().map(Path::to_path_buf));
    }
    prefixes.extend(roots.iter().map(|r| r.join(".venv")));
    if let Some(h) = std::env::var_os("HOME").filter(|h| !h.is_empty()) {
        prefixes.push(PathBuf::from(h).join(".local"));
    }
    prefixes.extend(["/usr/local", "/usr"].map(PathBuf::from));
    for p in &prefixes {
        for sp in site_packages(p) {
            dirs.push((sp.join("onnxruntime/capi"), "in an onnxruntime wheel"));
        }
    }
    let mut looked: Vec<String> = Vec::new();
    for (d, origin) in &dirs {
        if let Some(path) = lib_in(d) {
            return Ok(Found { path, origin });
        }
        let shown = d.display().to_string();
        if !looked.contains(&shown) && d.exists() {
            looked.push(shown);
        }
    }
    let mut said: Vec<String> = vec!["ORT_DYLIB_PATH (unset)".into()];
    said.extend(looked.into_iter().take(8));
    Err(RuntimeError::Missing(said.join(", ")))
}

static ENV: OnceLock<ort::environment::Environment> = OnceLock::new();

/// The process-wide ONNX Runtime environment (loaded once).
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    if let Some(e) = ENV.get() {
        return Ok(e);
    }
    let found = find_onnxruntime()?;
    let p = found.path.display().to_string();
    let env = ort::init_from(&found.path)
        .map_err(|e| RuntimeError::Load { path: p.clone(), reason: e.to_string() })?
        .with_name("ati")
        .build()
        .map_err(|e| RuntimeError::Load { path: p, reason: e.to_string() })?;
    let _ = LOADED.set(found);
    Ok(ENV.get_or_init(|| env))
}

static LOADED: OnceLock<Found> = OnceLock::new();

/// The library [`environment`] loaded, once it has.
pub fn loaded() -> Option<&'static Found> {
    LOADED.get()
}
