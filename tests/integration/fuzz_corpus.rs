//! The fuzz corpora (`fuzz/corpus/TARGET/*`, every input libFuzzer kept, crashes it found
//! included) replayed through the fuzz targets' own properties, on stable: a bounded,
//! deterministic fuzz run in `./dev test`. `./dev fuzz` explores further (nightly).

// checks.rs gates the daemon's target on cargo-fuzz's `cfg(fuzzing)` and the fuzz crate's
// `control` feature, which this crate does not declare.
#![allow(unexpected_cfgs)]

#[path = "../../fuzz/src/checks.rs"]
mod checks;

#[test]
fn every_committed_fuzz_input_still_holds_its_property() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
    for (name, check) in checks::TARGETS {
        let dir = root.join(name);
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.expect("entry").path();
            let data = std::fs::read(&path).expect("read");
            let outcome = std::panic::catch_unwind(|| check(&data));
            assert!(outcome.is_ok(), "{name}: {} broke its property", path.display());
            n += 1;
        }
        assert!(n > 0, "{name}: empty corpus");
    }
}
