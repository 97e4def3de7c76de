//! `atid table show|export|import` and `atid runs`: the store's lookup tables and runs.

use std::path::PathBuf;

use anyhow::{Context, Result};
use atid::launch::Launch;
use atid::store::Store;

#[derive(clap::Subcommand)]
pub enum TableOp {
    Show {
        #[arg(long, default_value = "camera")]
        modality: String,
    },
    Export {
        #[arg(long, default_value = "camera")]
        modality: String,
        #[arg(long)]
        out: PathBuf,
    },
    Import {
        #[arg(long, default_value = "camera")]
        modality: String,
        #[arg(long)]
        file: PathBuf,
    },
}

pub async fn run(l: &Launch, op: TableOp) -> Result<()> {
    let (cfg, store) = (&l.cfg, Store::open(&l.db).await?);
    match op {
        TableOp::Show { modality } => {
            let rt = super::runtime_for(cfg, &modality)?;
            let b = &rt.l2.bandit;
            let t = store.load_table(&modality, b.contexts(), b.arms()).await?;
            println!("{modality}: {} of {} contexts consolidated", t.consolidated(), t.contexts);
            for (c, e) in t.entries.iter().enumerate() {
                if let Some(e) = e {
                    let bins = rt.l2.contexts.decompose(c as u16);
                    println!(
                        "  context {c:>3} {bins:?}: arm {} {:?}, value {:.3}, visits {}",
                        e.arm,
                        rt.l2.arms.offsets(e.arm),
                        e.value,
                        e.visits
                    );
                }
            }
        }
        TableOp::Export { modality, out } => {
            let rt = super::runtime_for(cfg, &modality)?;
            let b = &rt.l2.bandit;
            let t = store.load_table(&modality, b.contexts(), b.arms()).await?;
            std::fs::write(&out, serde_json::to_string_pretty(&t)?)
                .with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
        TableOp::Import { modality, file } => {
            let rt = super::runtime_for(cfg, &modality)?;
            let t = super::read_table(&file)?;
            let b = &rt.l2.bandit;
            t.validate(b.contexts(), b.arms()).with_context(|| format!("{}", file.display()))?;
            store.register_policy(&modality, rt.reflex.envelope().device(), b.contexts(), b.arms()).await?;
            let arms = rt.l2.arms.clone();
            store.save_table(&modality, &t, &|a| arms.offsets(a).to_vec()).await?;
            println!("imported {} entries into `{modality}`", t.consolidated());
        }
    }
    Ok(())
}

/// `atid runs`: the store's runs, one JSON object a line.
pub async fn runs(l: &Launch) -> Result<()> {
    let store = Store::open(&l.db).await?;
    for r in store.runs().await? {
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}
