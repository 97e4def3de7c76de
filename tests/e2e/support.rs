//! Helpers for end-to-end tests: find the `atid` binary the workspace built, run it in a temp dir.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `atid` binary: `$ATID_BIN`, or `target/debug/atid` of this workspace (`./dev test` builds it).
pub fn atid_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("ATID_BIN") {
        return PathBuf::from(p);
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root.join("target"));
    let p = target.join("debug").join("atid");
    assert!(p.exists(), "{} not found: build it first (`cargo build -p atid`), or set ATID_BIN", p.display());
    p
}

/// `atid` in `dir` with the given arguments.
pub fn atid(dir: &std::path::Path) -> Command {
    let mut c = Command::new(atid_bin());
    c.current_dir(dir).env_remove("ATI_CONFIG").env_remove("ATI_DB").env("RUST_LOG", "warn");
    c
}

pub fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}
