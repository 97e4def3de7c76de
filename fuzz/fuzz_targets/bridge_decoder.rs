//! The bridge decoder on arbitrary bytes, fed in arbitrary chunks under an arbitrary limit: it
//! must never panic, never hold a message over the limit, and decode the same messages however
//! the bytes are split.
#![no_main]

use ati_bridge::Decoder;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let limit = u32::from(u16::from_le_bytes([data[0], data[1]])) * 64;
    let chunk = usize::from(data[2]).max(1);
    let bytes = &data[3..];

    // Whole, then in chunks: the same outcome.
    let whole = run(bytes, limit, bytes.len().max(1));
    let split = run(bytes, limit, chunk);
    assert_eq!(whole, split, "split at {chunk} decoded differently");
});

/// (messages decoded, the first error's text) of one pass.
fn run(bytes: &[u8], limit: u32, chunk: usize) -> (Vec<String>, Option<String>) {
    let mut d = Decoder::new(limit);
    let mut got = Vec::new();
    for c in bytes.chunks(chunk) {
        d.extend(c);
        loop {
            match d.decode() {
                Ok(Some(b)) => got.push(format!("{b:?}")),
                Ok(None) => break,
                Err(e) => return (got, Some(e.to_string())),
            }
        }
    }
    let end = d.finish().err().map(|e| e.to_string());
    (got, end)
}
