//! # ati-onnx — finding and loading ONNX Runtime
//!
//! `ort` is built with `load-dynamic`: no runtime is downloaded at build time. The shared library
//! comes from `ORT_DYLIB_PATH`, or from the project's `.venv` (the PyPI `onnxruntime` wheel that
//! `./dev setup` installs). Every modality's L3 sessions are built on the one process-wide
//! [`environment`].

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub use ort;

#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime not found: set ORT_DYLIB_PATH to libonnxruntime.so (1.32), or run `./dev setup`, which installs it into .venv from PyPI (looked in: {0})"
    )]
    Missing(String),
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    Load { path: String, reason: String },
}

/// Where `libonnxruntime.so` is: `ORT_DYLIB_PATH`, else the project's `.venv` (found from the
/// working directory, the executable's ancestors, or the source tree).
pub fn find_onnxruntime() -> Result<PathBuf, RuntimeError> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Ok(PathBuf::from(p));
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().map(Path::to_path_buf));
    }
    roots.push(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")));
    let mut looked = Vec::new();
    for r in &roots {
        let lib = r.join(".venv/lib");
        looked.push(lib.display().to_string());
        let Ok(pys) = std::fs::read_dir(&lib) else { continue };
        for py in pys.flatten() {
            let capi = py.path().join("site-packages/onnxruntime/capi");
            let Ok(files) = std::fs::read_dir(&capi) else { continue };
            for f in files.flatten() {
                let name = f.file_name().to_string_lossy().into_owned();
                if name.starts_with("libonnxruntime.so") {
                    return Ok(f.path());
                }
            }
        }
    }
    looked.dedup();
    Err(RuntimeError::Missing(looked.into_iter().take(4).collect::<Vec<_>>().join(", ")))
}

static ENV: OnceLock<ort::environment::Environment> = OnceLock::new();

/// The process-wide ONNX Runtime environment (loaded once).
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    if let Some(e) = ENV.get() {
        return Ok(e);
    }
    let path = find_onnxruntime()?;
    let p = path.display().to_string();
    let env = ort::init_from(&path)
        .map_err(|e| RuntimeError::Load { path: p.clone(), reason: e.to_string() })?
        .with_name("ati")
        .build()
        .map_err(|e| RuntimeError::Load { path: p, reason: e.to_string() })?;
    Ok(ENV.get_or_init(|| env))
}
