//! `atid bench …`: the paper's experiments live in the `ati-bench` binary (so that `atid` links no
//! plotting or progress-bar code); this runs it with the same arguments and global options.

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Result, bail};
use atid::launch::Globals;

#[derive(clap::Args)]
#[command(disable_help_flag = true)]
pub struct BenchArgs {
    /// `laps`, `imu`, `cochlea` or `peers` and their options (`atid bench --help` lists them).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "BENCH")]
    args: Vec<OsString>,
}

/// `ati-bench` beside this binary (a build, a package), else on `PATH`.
fn ati_bench() -> Option<PathBuf> {
    let name = format!("ati-bench{}", std::env::consts::EXE_SUFFIX);
    let sibling = std::env::current_exe().ok().and_then(|e| Some(e.parent()?.join(&name))).filter(|p| p.is_file());
    sibling.or_else(|| std::env::split_paths(&std::env::var_os("PATH")?).map(|d| d.join(&name)).find(|p| p.is_file()))
}

pub fn run(globals: &Globals, a: BenchArgs) -> Result<()> {
    let Some(bin) = ati_bench() else {
        bail!(
            "`atid bench` runs the ati-bench binary, which is neither beside {} nor on PATH: build it (`cargo build \
                --release -p ati-bench`) \
             or run the benches from a checkout (`./dev bench`)",
            std::env::current_exe().map(|e| e.display().to_string()).unwrap_or_else(|_| "atid".into())
        );
    };
    let mut c = std::process::Command::new(&bin);
    c.args(&a.args).envs(globals.env());
    // The bench starts `atid serve` from this binary.
    if let Ok(me) = std::env::current_exe() {
        c.env("ATID_BIN", me);
    }
    exec(c, &bin)
}

#[cfg(unix)]
fn exec(mut c: std::process::Command, bin: &std::path::Path) -> Result<()> {
    use std::os::unix::process::CommandExt;
    let e = c.exec();
    bail!("cannot run {}: {e}", bin.display())
}

#[cfg(not(unix))]
fn exec(mut c: std::process::Command, bin: &std::path::Path) -> Result<()> {
    let status = c.status().map_err(|e| anyhow::anyhow!("cannot run {}: {e}", bin.display()))?;
    if status.success() { Ok(()) } else { bail!("{} exited with {status}", bin.display()) }
}
