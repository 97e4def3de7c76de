//! `ati_fuzz::checks::recording` on libFuzzer's inputs (see `fuzz/src/checks.rs` for the property).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| ati_fuzz::checks::recording(data));
