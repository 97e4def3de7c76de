//! `atid ope`: scores the stored lookup table (or a JSON table) on logged decisions (IPS, SNIPS).

use std::path::PathBuf;

use anyhow::Result;
use ati_core::calibration::ope::{TablePolicy, evaluate};
use atid::launch::Launch;
use atid::store::Store;

#[derive(clap::Args)]
pub struct OpeArgs {
    #[arg(long, default_value = "camera")]
    modality: String,
    /// Only decisions of this run.
    #[arg(long)]
    run: Option<i64>,
    /// A table exported as JSON, instead of the stored one.
    #[arg(long)]
    table: Option<PathBuf>,
}

pub async fn run(l: &Launch, a: &OpeArgs) -> Result<()> {
    let modality = a.modality.as_str();
    let rt = super::runtime_for(&l.cfg, modality)?;
    let store = Store::open(&l.db).await?;
    let b = &rt.l2.bandit;
    let t = match &a.table {
        Some(p) => super::read_table(p)?,
        None => store.load_table(modality, b.contexts(), b.arms()).await?,
    };
    t.validate(b.contexts(), b.arms())?;
    let logs = store.decisions(modality, a.run).await?;
    let est = evaluate(&logs, &TablePolicy { table: &t, fallback: rt.l2.arms.zero() });
    println!("{}", serde_json::to_string_pretty(&est)?);
    Ok(())
}
