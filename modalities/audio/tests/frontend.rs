//! The Rust front end against the reference: TensorFlow's compiled C front end
//! (`*.reference_uint16.json`, raw 16-bit output) and the micro_speech example's int8 features
//! (`{yes,no}.json`), on real 1 s recordings.

use ati_audio::frontend::{Frontend, FrontendConfig, to_int8};

fn json(file: &str) -> serde_json::Value {
    let p = format!("{}/../../models/kws/golden/{file}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(&p).expect("golden file")).expect("json")
}

fn ints(v: &serde_json::Value) -> Vec<i64> {
    v.as_array().expect("array").iter().map(|x| x.as_i64().expect("int")).collect()
}

fn rust_features(name: &str) -> Vec<u16> {
    let audio: Vec<i16> =
        ints(&json(&format!("{name}.json"))["input_audio_int16"]).into_iter().map(|v| v as i16).collect();
    let mut fe = Frontend::new(&FrontendConfig::micro_speech()).expect("front end");
    let mut out = Vec::new();
    assert_eq!(fe.features(&audio, &mut out), 49);
    out
}

fn bit_exact_with_the_reference_library(name: &str) {
    let got = rust_features(name);
    let want: Vec<u16> = ints(&json(&format!("{name}.reference_uint16.json"))["features_uint16"])
        .into_iter()
        .map(|v| v as u16)
        .collect();
    assert_eq!(got.len(), want.len());
    let diff: Vec<usize> = (0..got.len()).filter(|&i| got[i] != want[i]).collect();
    assert!(
        diff.is_empty(),
        "{name}: {} of {} differ; first at frame {} channel {}",
        diff.len(),
        got.len(),
        diff[0] / 40,
        diff[0] % 40
    );
}

#[test]
fn bit_exact_on_yes() {
    bit_exact_with_the_reference_library("yes");
}

#[test]
fn bit_exact_on_no() {
    bit_exact_with_the_reference_library("no");
}

/// The example's int8 golden features agree with ours except at a few positions — the same
/// positions where TensorFlow's own compiled front end disagrees with them, so the golden file was
/// not produced from this audio by this front end there. (In `no`, some 16-bit values even map to
/// two different golden int8 values.)
fn golden_int8(name: &str, expected_mismatches: usize) {
    let raw = rust_features(name);
    let golden = ints(&json(&format!("{name}.json"))["expected_features_int8"]);
    let reference = ints(&json(&format!("{name}.reference_uint16.json"))["features_uint16"]);
    let ours: Vec<usize> = (0..raw.len()).filter(|&i| i64::from(to_int8(raw[i])) != golden[i]).collect();
    let theirs: Vec<usize> = (0..raw.len()).filter(|&i| i64::from(to_int8(reference[i] as u16)) != golden[i]).collect();
    assert_eq!(ours.len(), expected_mismatches, "{name}");
    assert_eq!(ours, theirs, "{name}");
}

#[test]
fn int8_golden_yes() {
    golden_int8("yes", 1);
}

#[test]
fn int8_golden_no() {
    golden_int8("no", 25);
}

fn wav(name: &str) -> Vec<i16> {
    let p = format!("{}/../../data/audio/{name}", env!("CARGO_MANIFEST_DIR"));
    let mut r = hound::WavReader::open(&p).expect("wav");
    r.samples::<i16>().map(|s| s.expect("sample")).collect()
}

#[test]
fn real_yes_and_no_are_recognised() {
    let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/kws"));
    let mut r = ati_audio::kws::Recogniser::load_named(dir, "tflite_micro_speech").expect("model");
    for (file, want) in [("tflm_yes_1000ms.wav", "yes"), ("tflm_no_1000ms.wav", "no")] {
        let p = r.classify_clip(&wav(file)).expect("inference");
        let best = (0..p.len()).max_by(|&a, &b| p[a].total_cmp(&p[b])).expect("classes");
        assert_eq!(r.summary.classes[best], want, "{file}: {p:?}");
        assert!(p[best] > 0.9, "{file}: {p:?}");
    }
}

#[test]
fn a_missing_model_is_a_clear_error() {
    let e = ati_audio::kws::Recogniser::load_named(std::path::Path::new("/nonexistent"), "kws").err().expect("refused");
    assert_eq!(e.to_string(), "keyword model /nonexistent/kws.onnx not found");
}
