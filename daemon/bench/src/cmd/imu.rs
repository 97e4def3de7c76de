//! `atid bench imu`: IMU filters on real recordings, fixed gains against the L2-tuned filter.

use std::path::PathBuf;

use anyhow::Result;
use atid::config::Config;

#[derive(clap::Args)]
pub struct ImuArgs {
    /// Output directory for table.md and table.csv.
    /// (default: docs/results/imu)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Folder with the recordings (default: the shipped data/imu).
    #[arg(long)]
    data: Option<PathBuf>,
    /// L2 learning passes over each recording before its infer pass (500: every context the
    /// shipped recordings visit consolidates under the default rule).
    #[arg(long, default_value_t = 500)]
    passes: u32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

impl ImuArgs {
    fn out(&self) -> PathBuf {
        super::results_dir(&self.out, "imu", false)
    }
}

pub fn run(cfg: &Config, a: ImuArgs) -> Result<()> {
    let out = a.out();
    let opts = ati_bench::imu::ImuBenchOptions {
        data: super::or_asset(cfg, a.data, "data/imu")?,
        out: out.clone(),
        passes: a.passes,
        seed: a.seed,
        strategy: super::l2_of(cfg, "imu").0,
        consolidation: super::l2_of(cfg, "imu").1,
    };
    let run = ati_bench::imu::run(&opts)?;
    println!(
        "{} configurations on {} recordings; wrote {}/table.md and table.csv",
        run.rows.len(),
        run.learned.len(),
        out.display()
    );
    Ok(())
}
