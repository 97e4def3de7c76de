//! Device specs (the TOML every envelope comes from) on arbitrary text: parsing never panics, and
//! a spec that parses gives an L1 that decides on its signals' bounds and mid-range readings with
//! every knob inside its grid.
#![no_main]

use ati_core::Reflex;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(src) = std::str::from_utf8(data) else { return };
    let Ok(reflex) = Reflex::from_toml_str("fuzz.toml", src) else { return };
    let e = reflex.envelope();
    for pick in [0.0, 0.5, 1.0] {
        let values: Vec<f64> = e.signals().iter().map(|s| s.min + pick * (s.max - s.min)).collect();
        let Ok(r) = e.readings(&values) else { continue };
        let p = reflex.baseline(&r, None);
        let out = reflex.enforce(&p, &r, None).enforced;
        for (k, knob) in e.knobs().iter().enumerate() {
            assert!(usize::from(out.setting().get(k)) < knob.grid.values().len(), "knob {k} off its grid");
        }
    }
});
