//! `atid replay DIR`: a recording (`serve --record DIR`) through the loop on the simulated clock,
//! compared with the recorded decisions.

use std::path::PathBuf;

use anyhow::Result;
use atid::launch::Launch;
use atid::store::Store;

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording's folder.
    dir: PathBuf,
    /// Where the replay's trace, comparison (comparison.md, comparison.json) and, without
    /// `--db`, its store go (default: DIR/replay).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    rerun: atid::rerun_sink::RerunArgs,
}

pub async fn run(l: &Launch, a: ReplayArgs) -> Result<()> {
    let ReplayArgs { dir, out, rerun } = a;
    let out = out.unwrap_or_else(|| dir.join("replay"));
    // Everything is checked before any store is opened or written.
    let p = atid::replay::prepare(&dir, l.explicit_config.as_deref(), &out)?;
    let db = match &l.explicit_db {
        Some(db) => db.clone(),
        None => atid::replay::fresh_store(&p)?,
    };
    let store = Store::open(&db).await?;
    let report = atid::replay::run(&p, &store, rerun.sink()).await?;
    let md = report.markdown(&dir);
    std::fs::write(out.join("comparison.md"), &md)?;
    std::fs::write(out.join("comparison.json"), serde_json::to_string_pretty(&report)?)?;
    print!("{md}");
    println!("\nreplay: run {} in {}; traces and comparison in {}", report.run, db.display(), out.display());
    Ok(())
}
