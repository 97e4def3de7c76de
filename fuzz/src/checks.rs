//! The properties every fuzz target checks, one function per parser. The cargo-fuzz targets
//! (`fuzz_targets/`, nightly) call them on generated inputs; `tests/integration/fuzz_corpus.rs`
//! replays the committed corpora through the same functions on stable, in `./dev test`.

use ati_audio::source::decode_wav;
use ati_bridge::Decoder;
use ati_core::Reflex;
use ati_imu::recording::numeric_rows;
use ati_l4::tensor;
use ati_l4::vlm::{Labels, parse_reply};
use ati_proto::inference::ModelInferResponse;
use prost::Message;

/// The bridge decoder on arbitrary bytes, in arbitrary chunks under an arbitrary limit (the first
/// 3 bytes choose them): no panic, and the same messages and error however the bytes are split.
pub fn bridge_decoder(data: &[u8]) {
    if data.len() < 3 {
        return;
    }
    let limit = u32::from(u16::from_le_bytes([data[0], data[1]])) * 64;
    let chunk = usize::from(data[2]).max(1);
    let bytes = &data[3..];
    let whole = decode_in_chunks(bytes, limit, bytes.len().max(1));
    let split = decode_in_chunks(bytes, limit, chunk);
    assert_eq!(whole, split, "split at {chunk} decoded differently");
}

fn decode_in_chunks(bytes: &[u8], limit: u32, chunk: usize) -> (Vec<String>, Option<String>) {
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
    (got, d.finish().err().map(|e| e.to_string()))
}

/// Device specs on arbitrary text: no panic, and a spec that parses decides on its signals'
/// bounds and mid-range with every knob on its grid.
pub fn device_spec(data: &[u8]) {
    let Ok(src) = std::str::from_utf8(data) else { return };
    let Ok(reflex) = Reflex::from_toml_str("fuzz.toml", src) else { return };
    let e = reflex.envelope();
    for pick in [0.0, 0.5, 1.0] {
        let values: Vec<f64> = e.signals().iter().map(|s| s.min + pick * (s.max - s.min)).collect();
        let Ok(r) = e.readings(&values) else { continue };
        let out = reflex.enforce(&reflex.baseline(&r, None), &r, None).enforced;
        for (k, knob) in e.knobs().iter().enumerate() {
            assert!(usize::from(out.setting().get(k)) < knob.grid.values().len(), "knob {k} off its grid");
        }
    }
}

/// OIP v2 responses on arbitrary bytes: reading every output as f32, i64 and BYTES never panics
/// and never allocates from a claimed shape alone.
pub fn oip_tensor(data: &[u8]) {
    let Ok(r) = ModelInferResponse::decode(data) else { return };
    for o in &r.outputs {
        let _ = tensor::elements(&o.name, &o.shape);
        if let Ok(out) = tensor::output(&r, &o.name) {
            let _ = (out.len(), out.f32s(), out.i64s(), out.strings());
        }
    }
}

/// Chat-completions replies on arbitrary bytes: no panic, and a confidence in [0, 1].
pub fn vlm_reply(data: &[u8]) {
    let labels = Labels::parse("background\ntench, Tinca tinca\ngoldfish, Carassius auratus\norange\nbanana\n");
    if let Ok(a) = parse_reply(data, &labels) {
        assert!((0.0..=1.0).contains(&a.confidence), "{}", a.confidence);
    }
}

/// IMU recordings' CSV rows on arbitrary text: no panic, and every row has the asked-for number
/// of finite values.
pub fn imu_rows(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let cols = text.len() % 11;
    if let Ok(rows) = numeric_rows("fuzz.csv", text, "Time", cols) {
        for (_, v) in rows {
            assert!(v.len() >= cols && v.iter().take(cols).all(|x| x.is_finite()));
        }
    }
}

/// A property over one input.
pub type Check = fn(&[u8]);

/// Every target: (name, check).
/// A recording's reader (`ati_record::Reader`) on arbitrary bytes: no panic; ticks until a clean
/// end or an error whose offset lies inside the input; every tick it returns has the shape its
/// header promises (a reading per signal, an applied value per knob, a whole RGB frame).
pub fn recording(data: &[u8]) {
    use ati_runtime::{RawInput, RawStatus};
    let inside = |e: &ati_record::RecordError| match e {
        ati_record::RecordError::Corrupt { offset, .. } => {
            assert!(*offset as usize <= data.len(), "offset {offset} past {} bytes", data.len())
        }
        ati_record::RecordError::Io { .. } => panic!("a slice read failed: {e}"),
    };
    let mut r = match ati_record::Reader::from_reader("fuzz", data) {
        Ok(r) => r,
        Err(e) => return inside(&e),
    };
    let (signals, knobs) = (r.header().signals.len(), r.header().knobs.len());
    loop {
        match r.next_tick() {
            Ok(Some(t)) => {
                if t.status == RawStatus::Sampled {
                    assert_eq!(t.readings.len(), signals);
                }
                if let Some(RawInput::Image { width, height, rgb, applied }) = &t.input {
                    assert_eq!(applied.len(), knobs);
                    assert_eq!(rgb.len() as u64, u64::from(*width) * u64::from(*height) * 3);
                }
            }
            Ok(None) => return,
            Err(e) => return inside(&e),
        }
    }
}

pub const TARGETS: &[(&str, Check)] = &[
    ("bridge_decoder", bridge_decoder),
    ("device_spec", device_spec),
    ("oip_tensor", oip_tensor),
    ("vlm_reply", vlm_reply),
    ("imu_rows", imu_rows),
    ("wav", wav),
    ("recording", recording),
    #[cfg(any(not(fuzzing), feature = "control"))]
    ("control_requests", control_requests),
];

// The control plane's target links the daemon: in the fuzz crate only with `--features control`
// (`./dev fuzz` adds it); always where the corpora are replayed (`cfg(fuzzing)` is cargo-fuzz's).

/// The daemon's control plane, once per process: the embedded config's camera on a scripted
/// source (no model), over a real SQLite file in a fresh temporary folder.
#[cfg(any(not(fuzzing), feature = "control"))]
struct Control {
    rt: tokio::runtime::Runtime,
    hub: std::sync::Arc<atid::hub::Hub>,
    _log: tokio::sync::mpsc::Receiver<atid::decisions::LogRow>,
}

#[cfg(any(not(fuzzing), feature = "control"))]
fn control() -> &'static Control {
    static CONTROL: std::sync::OnceLock<Control> = std::sync::OnceLock::new();
    CONTROL.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
        let dir = std::env::temp_dir().join(format!("ati-fuzz-control-{}", std::process::id()));
        let (hub, log) = rt.block_on(async {
            let mut cfg = atid::config::Config::embedded().expect("embedded config");
            cfg.modalities.truncate(1);
            cfg.modalities[0].source = toml::from_str(r#"kind = "scripted""#).expect("scripted source");
            cfg.modalities[0].signals_from = None;
            let store = atid::store::Store::open(&dir.join("ati.db")).await.expect("store");
            let bus = std::sync::Arc::new(ati_runtime::Bus::default());
            let modalities = atid::serve::build_modalities(&cfg, &store, &bus).await.expect("modalities");
            let run = store.begin_run("fuzz", None, "{}").await.expect("run");
            let clock: std::sync::Arc<dyn ati_core::Clock> =
                std::sync::Arc::new(ati_core::SimClock::new(ati_core::Timestamp(5)));
            let (hub, rx) = atid::hub::Hub::new(modalities, store, clock, run, bus, &cfg, None);
            (std::sync::Arc::new(hub), rx)
        });
        Control { rt, hub, _log: log }
    })
}

/// gRPC requests as they arrive, through the same conversion and control-plane checks as the
/// server: the first byte picks `Decide` (even) or `PutTable` (odd), the rest is the message's
/// wire form. A message that decodes either succeeds — a decision whose setting is on the
/// envelope's grid with a propensity in (0, 1]; a table of the same shape with every arm in range
/// — or is refused as an invalid argument, never as an internal error, and never panics.
#[cfg(any(not(fuzzing), feature = "control"))]
pub fn control_requests(data: &[u8]) {
    use atid::control::ApiError;
    let Some((&which, bytes)) = data.split_first() else { return };
    let c = control();
    let refused = |e: ApiError| assert!(matches!(e, ApiError::Invalid { .. }), "refused as {e}");
    if which % 2 == 0 {
        let Ok(r) = ati_proto::v1::DecideRequest::decode(bytes) else { return };
        let input = match atid::api::grpc::decide_input(&r) {
            Ok(i) => i,
            Err(e) => return refused(e),
        };
        let (i, m) = match c.hub.modality(&r.modality) {
            Ok(x) => x,
            Err(e) => return refused(e),
        };
        match c.hub.decide(i, m, &input, None) {
            Ok(out) => {
                assert!(out.propensity > 0.0 && out.propensity <= 1.0, "propensity {}", out.propensity);
                let rt = m.episode_loop();
                let env = rt.reflex.envelope();
                for k in &out.setting {
                    let knob = env.knobs().iter().find(|x| x.name == k.name).expect("a knob of the envelope");
                    assert!(
                        usize::from(k.index) < knob.grid.len() && knob.grid.value(k.index) == k.value,
                        "{} = {} (index {}) is off its grid",
                        k.name,
                        k.value,
                        k.index
                    );
                }
            }
            Err(e) => refused(e),
        }
    } else {
        let Ok(r) = ati_proto::v1::PutTableRequest::decode(bytes) else { return };
        let (_, m) = match c.hub.modality(&r.modality) {
            Ok(x) => x,
            Err(e) => return refused(e),
        };
        let (contexts, arms) = {
            let rt = m.episode_loop();
            (rt.l2.bandit.contexts(), rt.l2.bandit.arms())
        };
        match c.rt.block_on(c.hub.edit_cells(m, &atid::api::grpc::cell_edits(&r))) {
            Ok(t) => {
                let rt = m.episode_loop();
                let table = rt.l2.bandit.table();
                assert_eq!(table.entries.len(), usize::from(contexts));
                assert!(table.entries.iter().flatten().all(|e| e.arm < arms && e.value.is_finite()), "{t:?}");
            }
            Err(e) => refused(e),
        }
    }
}

/// WAV files on arbitrary bytes: no panic; a file that decodes gives finite samples, at most 16
/// per input byte (the most a 1 kHz 8-bit mono file can resample to at 16 kHz).
pub fn wav(data: &[u8]) {
    let Ok(samples) = decode_wav(std::io::Cursor::new(data), "fuzz.wav") else { return };
    assert!(samples.len() <= 16 * data.len() + 16, "{} samples from {} bytes", samples.len(), data.len());
    assert!(samples.iter().all(|v| v.is_finite()), "a decoded sample is not finite");
}
