//! `l2_select_plus_l1_enforce` of the decision bench as a plain loop, for counting instructions
//! where wall-clock time drowns in host jitter:
//!
//! ```text
//! cargo build --release -p ati-camera --example decision_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/decision_instructions 0
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/decision_instructions 100000
//! ```
//!
//! (instructions of the second − the first) / 100000 = instructions per decision. A second argument
//! `lucb` runs the default strategy (LUCB, 5 % uniform) instead of ε-greedy (any other word keeps
//! ε-greedy); a third, `full`, counts the whole decision (`Calibration::decide`: context, arm, the
//! rule's baseline, the gate).

use std::hint::black_box;

use ati_core::calibration::{Calibration, Mode, Strategy};
use ati_core::devices::SIM_CAMERA;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args().nth(1).map(|a| a.parse()).transpose()?.unwrap_or(100_000);
    let reflex = ati_camera::rule::reflex("sim-camera.toml", SIM_CAMERA)?;
    let env = reflex.envelope();
    let mut readings = Vec::new();
    for i in 0..64 {
        let f = f64::from(i) / 64.0;
        readings.push(env.readings_named(&[
            ("lux", 2.0 + 400.0 * f * f),
            ("acc", 6.0 * f),
            ("gyro", 2.5 * (1.0 - f)),
        ])?);
    }
    let strategy =
        if std::env::args().nth(2).as_deref() == Some("lucb") { Strategy::default() } else { Strategy::EPSILON_GREEDY };
    let mut l2 = Calibration::from_reflex("sim-camera.toml", &reflex, strategy, 1)?;
    // 20 rewards per arm, means a/9 with a small spread: LUCB's tests run on real statistics.
    for c in 0..25 {
        for a in 0..9 {
            for k in 0..20u32 {
                l2.bandit.update(c, a, f64::from(a) / 9.0 + 0.01 * f64::from(k % 5))?;
            }
        }
    }
    l2.bandit.set_mode(Mode::Learn);
    let baselines: Vec<_> = readings.iter().map(|r| reflex.baseline(r, None)).collect();
    let full = std::env::args().nth(3).as_deref() == Some("full");
    let mut arms = 0u64;
    for k in 0..n {
        let i = k & 63;
        let r = &readings[i];
        if full {
            // The whole decision, the rule's baseline included (`l1_l2_*` of the bench).
            arms += u64::from(black_box(l2.decide(&reflex, r, None)).enforcement.setting().get(0));
            continue;
        }
        let ch = l2.bandit.select(l2.contexts.context(r));
        let p = baselines[i].offset(l2.arms.knobs(), l2.arms.offsets(ch.arm));
        arms += u64::from(black_box(env.enforce(&p, r, None)).setting().get(0));
    }
    println!("{n} decisions, checksum {arms}");
    Ok(())
}
