//! `atid load`: a bounded load against a running `atid serve` on this machine, after watching it
//! idle; prints a Markdown report (`--json`: JSON).

use anyhow::Result;

#[derive(clap::Args)]
pub struct LoadArgs {
    #[command(flatten)]
    spec: atid::load::LoadSpec,
    #[arg(long)]
    json: bool,
}

pub async fn run(a: LoadArgs) -> Result<()> {
    let r = atid::load::run(&a.spec).await?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        print!("{}", r.markdown(&a.spec));
    }
    Ok(())
}
