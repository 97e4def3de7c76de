//! `atid enforce`: one L1/L2 decision for given readings — the baseline, the enforced setting and
//! what L1 clamped — or L1's enforcement of a raw proposal (`--propose`).

use anyhow::{Context, Result};
use ati_core::calibration::Choice;
use ati_core::envelope::clamp_names;
use ati_core::{Proposal, Setting};
use atid::config::Config;

#[derive(clap::Args)]
pub struct EnforceArgs {
    /// Modality from the config.
    #[arg(long, default_value = "camera")]
    modality: String,
    /// A reading, `signal=value` in canonical units (repeat for each signal).
    #[arg(long = "reading", value_parser = parse_kv)]
    readings: Vec<(String, f64)>,
    /// Propose raw grid indices (comma-separated), instead of the L1 baseline.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    propose: Option<Vec<i32>>,
}

fn parse_kv(s: &str) -> Result<(String, f64), String> {
    let (k, v) = s.split_once('=').ok_or_else(|| format!("expected signal=value, got `{s}`"))?;
    let v: f64 = v.trim().parse().map_err(|e| format!("`{v}` is not a number: {e}"))?;
    Ok((k.trim().to_string(), v))
}

pub fn run(cfg: &Config, a: &EnforceArgs) -> Result<()> {
    let (modality, readings, propose) = (a.modality.as_str(), &a.readings, a.propose.as_deref());
    let rt = super::runtime_for(cfg, modality)?;
    let env = rt.reflex.envelope();
    let named: Vec<(&str, f64)> = readings.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    let r = env.readings_named(&named)?;
    let context = rt.l2.contexts.context(&r);
    let (proposal, e) = match propose {
        // A caller's raw proposal, through L1's envelope alone.
        Some(idx) => {
            let p = Proposal::new(idx).with_context(|| format!("at most {} indices", ati_core::knob::MAX_KNOBS))?;
            let e = rt.reflex.enforce(&p, &r, None);
            (p, e)
        }
        // The decision the loop makes with L2's zero arm (L1 alone), through the one decision path.
        None => {
            let zero = Choice { context, arm: rt.l2.arms.zero(), propensity: 1.0, from_table: false };
            let d = rt.l2.apply(&rt.reflex, zero, &r, None);
            (d.baseline, d.enforcement)
        }
    };
    let s: Setting = e.setting();
    let view = env.view(&proposal, &e);
    let knobs: Vec<_> = env
        .knobs()
        .iter()
        .zip(view.knobs())
        .enumerate()
        .map(|(k, (knob, v))| {
            serde_json::json!({
                "knob": knob.name, "unit": knob.unit.symbol,
                "proposed": proposal.indices().get(k), "index": v.index, "value": v.value,
                "clamped": clamp_names(v.clamped),
            })
        })
        .collect();
    let out = serde_json::json!({
        "modality": modality,
        "context": rt.l2.contexts.decompose(context),
        "safe": env.is_safe(&s, &r),
        "knobs": knobs,
        "violations": e.violations,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
