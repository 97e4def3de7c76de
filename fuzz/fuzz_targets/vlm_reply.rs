//! Chat-completions replies from a vision-language model on arbitrary bytes: parsing never panics,
//! and an answer always has a confidence in [0, 1].
#![no_main]

use ati_l4::vlm::{Labels, parse_reply};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let labels = Labels::parse("background\ntench, Tinca tinca\ngoldfish, Carassius auratus\norange\nbanana\n");
    if let Ok(a) = parse_reply(data, &labels) {
        assert!((0.0..=1.0).contains(&a.confidence), "{}", a.confidence);
    }
});
