//! sqlx::migrate! embeds the migrations at compile time; with the `embedded-data` feature the
//! shipped models and data (`models/`, `data/`) are embedded too (`assets.rs`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=../migrations");
    commit();
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR")).join("..");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("embedded_assets.rs");
    let mut files = Vec::new();
    if std::env::var_os("CARGO_FEATURE_EMBEDDED_DATA").is_some() {
        for top in ["models", "data"] {
            println!("cargo:rerun-if-changed=../{top}");
            walk(&root, &root.join(top), &mut files);
        }
    }
    files.sort();
    // A content fingerprint: the cache folder the embedded files unpack into is keyed by it.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut body = String::from("pub static FILES: &[(&str, &[u8])] = &[\n");
    for (rel, abs) in &files {
        let bytes = std::fs::read(abs).unwrap_or_else(|e| panic!("reading {}: {e}", abs.display()));
        for b in rel.as_bytes().iter().chain(bytes.iter()) {
            h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
        }
        // Directories are watched above; a file's own change is caught through its folder's mtime
        // only on some filesystems, so each file is watched too.
        println!("cargo:rerun-if-changed={}", abs.display());
        let _ = writeln!(body, "    ({rel:?}, include_bytes!({:?})),", abs.display().to_string());
    }
    body.push_str("];\n");
    let _ = writeln!(body, "pub const FINGERPRINT: &str = \"{h:016x}\";");
    std::fs::write(&out, body).unwrap_or_else(|e| panic!("writing {}: {e}", out.display()));
}

fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, PathBuf)>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(root, &p, out);
        } else if let Ok(rel) = p.strip_prefix(root) {
            let rel = rel.to_string_lossy().replace('\\', "/");
            out.push((rel, p.canonicalize().unwrap_or(p)));
        }
    }
}

/// `ATID_COMMIT` for `atid_build_info`: the environment's (a packager's), else the checkout's
/// `git rev-parse --short=12 HEAD`, else "unknown" (a source tarball). Re-run when HEAD moves.
fn commit() {
    println!("cargo:rerun-if-env-changed=ATID_COMMIT");
    let root = Path::new("..");
    let head = root.join(".git/HEAD");
    if head.exists() {
        println!("cargo:rerun-if-changed={}", head.display());
        // The branch's ref is a loose file until `git gc` packs it, and a loose file again after the
        // next commit: watch its folder (a new file changes it) and packed-refs, never a path that
        // does not exist (cargo would rerun this script on every build).
        if let Some(r) =
            std::fs::read_to_string(&head).ok().and_then(|h| h.strip_prefix("ref: ").map(|r| r.trim().to_string()))
        {
            let reference = root.join(".git").join(r);
            for p in [
                Some(reference.clone()),
                reference.parent().map(Path::to_path_buf),
                Some(root.join(".git/packed-refs")),
            ]
            .into_iter()
            .flatten()
            {
                if p.exists() {
                    println!("cargo:rerun-if-changed={}", p.display());
                }
            }
        }
    }
    let described = std::env::var("ATID_COMMIT").ok().filter(|c| !c.is_empty()).or_else(|| {
        let o = std::process::Command::new("git")
            .args(["rev-parse", "--short=12", "HEAD"])
            .current_dir(root)
            .output()
            .ok()?;
        o.status.success().then(|| String::from_utf8_lossy(&o.stdout).trim().to_string()).filter(|c| !c.is_empty())
    });
    println!("cargo:rustc-env=ATID_COMMIT={}", described.as_deref().unwrap_or("unknown"));
}
