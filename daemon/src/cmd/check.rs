//! `atid check`: validates the configuration and device specs, and describes them.

use std::path::PathBuf;

use anyhow::Result;
use atid::config::Config;

#[derive(clap::Args)]
pub struct CheckArgs {
    /// Extra device spec files to validate.
    devices: Vec<PathBuf>,
}

pub fn run(cfg: &Config, a: &CheckArgs) -> Result<()> {
    let extra = &a.devices;
    for m in &cfg.modalities {
        let rt = m.episode_loop()?;
        let env = rt.reflex.envelope();
        println!(
            "modality `{}`: device `{}` ({}), envelope {:016x}, source `{}`",
            m.name,
            env.device(),
            rt.device_file,
            env.id(),
            m.kind()
        );
        for s in env.signals() {
            println!("  signal {:<10} [{}, {}] {}", s.name, s.min, s.max, s.unit);
        }
        for k in env.knobs() {
            println!("  knob   {:<10} {} steps, {} … {} {}", k.name, k.grid.len(), k.grid.min(), k.grid.max(), k.unit);
        }
        println!(
            "  L2: {} contexts × {} arms on {:?}, strategy {:?}, mode {:?}",
            rt.l2.contexts.len(),
            rt.l2.arms.len(),
            rt.l2.arms.knob_names(),
            m.strategy,
            m.mode
        );
    }
    println!("backends:");
    for (kind, about) in atid::backends::registry().kinds() {
        println!("  {kind:<11} {about}");
    }
    for p in extra {
        let r = ati_core::Reflex::load_with(p, atid::backends::RULES)?;
        println!("{}: ok (device `{}`, {} knobs)", p.display(), r.envelope().device(), r.envelope().knobs().len());
    }
    Ok(())
}
