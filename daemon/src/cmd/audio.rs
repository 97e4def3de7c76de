//! `atid audio devices`: the host's input devices and what each offers (for `serve --mic DEVICE`).

use anyhow::Result;

#[derive(clap::Subcommand)]
pub enum AudioOp {
    /// The host's input devices and the configurations each supports (for `serve --mic DEVICE`).
    Devices,
}

pub fn run(op: AudioOp) -> Result<()> {
    match op {
        AudioOp::Devices => devices(),
    }
}

fn devices() -> Result<()> {
    let inputs = ati_audio::source::describe_inputs()?;
    println!("host {}; default input: {}", inputs.host, inputs.default.as_deref().unwrap_or("none"));
    for (d, configs) in inputs.devices {
        println!("{}  (id {})", d.name, if d.id.is_empty() { "?" } else { &d.id });
        match configs {
            Ok(cs) if cs.is_empty() => println!("    no configuration offered"),
            Ok(cs) => {
                // A device lists one range per channel count and format: one line per rate range
                // and channel span, with its formats.
                // (min Hz, max Hz, fewest channels, most channels) → formats.
                type Span = (u32, u32, u16, u16);
                let mut lines: Vec<(Span, Vec<String>)> = Vec::new();
                for c in &cs {
                    let (lo, hi) = cs
                        .iter()
                        .filter(|o| (o.min_hz, o.max_hz, &o.format) == (c.min_hz, c.max_hz, &c.format))
                        .fold((u16::MAX, 0), |(lo, hi), o| (lo.min(o.channels), hi.max(o.channels)));
                    let key = (c.min_hz, c.max_hz, lo, hi);
                    match lines.iter_mut().find(|(k, _)| *k == key) {
                        Some((_, f)) if !f.contains(&c.format) => f.push(c.format.clone()),
                        Some(_) => {}
                        None => lines.push((key, vec![c.format.clone()])),
                    }
                }
                for ((min_hz, max_hz, lo, hi), formats) in lines {
                    let ch = if lo == hi { lo.to_string() } else { format!("{lo}-{hi}") };
                    println!("    {ch} ch, {min_hz}-{max_hz} Hz: {}", formats.join(", "));
                }
            }
            Err(e) => println!("    cannot list its configurations: {e}"),
        }
    }
    Ok(())
}
