//! `atid doctor`: what this machine gives the daemon; exits non-zero when `serve` would fail.

use anyhow::{Result, bail};
use atid::launch::Launch;

#[derive(clap::Args)]
pub struct DoctorArgs {
    #[arg(long)]
    json: bool,
}

pub async fn run(l: &Launch, a: &DoctorArgs) -> Result<()> {
    let checks = atid::doctor::run(&l.cfg, l.config_file.as_deref(), &l.db).await;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&checks)?);
    } else {
        print!("{}", atid::doctor::render(&checks));
    }
    if checks.iter().any(|c| c.status == atid::doctor::Status::Fail) {
        bail!("some checks failed");
    }
    Ok(())
}
