//! `atid bench cochlea`: keyword spotting through passive AGC, L1 and L1/L2 in noise (§6.1).

use std::path::PathBuf;

use anyhow::Result;
use atid::config::Config;

#[derive(clap::Args)]
pub struct CochleaArgs {
    /// Output directory for table.md, table.csv, results.json and accuracy.png.
    /// (default: docs/results/cochlea; with --quick, out/cochlea-quick)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Keyword models (stems in models/kws), comma-separated.
    #[arg(long, default_value = "tflite_micro_speech,keyword_spotting_mobilenetv2", value_delimiter = ',')]
    models: Vec<String>,
    /// L2 training sessions (4 utterances each; 15000 = 60 000 utterances, what the default rule
    /// needs to consolidate every context the bench trains: the rarest, a loud talker in a clean
    /// room, consolidated after 37 424 for the MobileNetV2 spotter in docs/results/cochlea).
    #[arg(long, default_value_t = 15000)]
    train_sessions: usize,
    /// Test sessions per strategy (4 utterances each).
    #[arg(long, default_value_t = 60)]
    test_sessions: usize,
    /// A smoke run: one speed, 40 training and 10 test sessions.
    #[arg(long)]
    quick: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

impl CochleaArgs {
    fn out(&self) -> PathBuf {
        super::results_dir(&self.out, "cochlea", self.quick)
    }
}

pub fn run(cfg: &Config, a: CochleaArgs) -> Result<()> {
    let out = a.out();
    let opts = ati_bench::cochlea::CochleaOptions {
        out: out.clone(),
        models: super::asset_dir(cfg, "models/kws")?,
        data: super::asset_dir(cfg, "data/audio")?,
        model_stems: a.models,
        train_sessions: if a.quick { 40 } else { a.train_sessions },
        test_sessions: if a.quick { 10 } else { a.test_sessions },
        quick: a.quick,
        seed: a.seed,
        strategy: super::l2_of(cfg, "cochlea").0,
        consolidation: super::l2_of(cfg, "cochlea").1,
    };
    let run = ati_bench::cochlea::run(&opts)?;
    for m in &run.runs {
        for r in &m.rows {
            println!(
                "{}: {:<12} accuracy {:5.1} %  SNR gain {:+.2} dB  clipped {}",
                m.model, r.strategy, r.accuracy, r.snr_gain_db, r.clipped_samples
            );
        }
    }
    println!("wrote {}/table.md, table.csv, results.json, accuracy.png in {:.1} s", out.display(), run.wall_s);
    Ok(())
}
