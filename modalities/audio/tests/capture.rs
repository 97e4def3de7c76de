//! Capture through cpal from a real ALSA capture device: an ALSA `file` PCM that plays a raw
//! recording into the capture path (this machine has no sound card). One test per binary: the
//! test points HOME at a directory whose `.asoundrc` defines the device.

use std::io::Write;
use std::time::Duration;

use ati_audio::source::{Capture, input_devices};

fn wav(name: &str) -> Vec<i16> {
    let p = format!("{}/../../data/audio/{name}", env!("CARGO_MANIFEST_DIR"));
    hound::WavReader::open(&p).expect("wav").samples::<i16>().map(|s| s.expect("sample")).collect()
}

#[test]
fn captures_a_recording_through_a_file_backed_alsa_device_and_spots_the_keyword() {
    let dir = tempfile::tempdir().expect("tempdir");
    let yes = wav("tflm_yes_1000ms.wav");
    // Half a second of silence on either side, so the spotter hears the word whole.
    let mut audio = vec![0i16; 8000];
    audio.extend(&yes);
    audio.extend(vec![0i16; 8000]);
    let raw = dir.path().join("input.raw");
    let mut f = std::fs::File::create(&raw).expect("raw file");
    for s in &audio {
        f.write_all(&s.to_le_bytes()).expect("write");
    }
    drop(f);
    let rc = format!(
        "pcm.filecap {{ type file slave.pcm \"null\" file \"/dev/null\" infile \"{}\" format \"raw\" }}\n\
         pcm.testmic {{ type plug slave {{ pcm \"filecap\" format S16_LE rate 16000 channels 1 }} hint {{ show on \
             description \"file-backed test microphone\" }} }}\n\
         pcm.!default {{ type hw card 99 }}\n",
        raw.display()
    );
    std::fs::write(dir.path().join(".asoundrc"), rc).expect("asoundrc");
    // SAFETY: this binary has a single test, and no other thread is running yet.
    unsafe { std::env::set_var("HOME", dir.path()) };

    let devices = input_devices().expect("the host lists devices");
    let mic = devices.iter().find(|d| d.id.ends_with("testmic")).unwrap_or_else(|| panic!("devices: {devices:?}"));
    assert_eq!(mic.name, "file-backed test microphone");

    // The default device is a sound card that does not exist (on any machine): a clear error.
    let default = Capture::open(None).err().expect("refused");
    assert!(default.to_string().starts_with("no usable audio input device"), "{default}");
    let missing = Capture::open(Some("no-such-microphone")).err().expect("refused");
    assert_eq!(
        missing.to_string(),
        "no usable audio input device named `no-such-microphone`: not among the host's input devices (`atid audio \
            devices` lists them)"
    );

    let mut cap = Capture::open(Some(&mic.id)).expect("capture opens");
    let mut got = Vec::new();
    while got.len() < audio.len() {
        match cap.next_frame(Duration::from_secs(5)).expect("capture") {
            Some(f) => got.extend_from_slice(&f),
            None => panic!("timed out after {} samples", got.len()),
        }
    }
    drop(cap);
    // The file plugin delivers the recording sample for sample.
    assert_eq!(&got[..audio.len()], &audio[..]);

    let models = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/kws"));
    let r = ati_audio::kws::Recogniser::load_named(models, "tflite_micro_speech").expect("model");
    let mut spotter = ati_audio::kws::Spotter::new(r, 1).expect("spotter");
    let detections = spotter.push(&got).expect("inference");
    let words: Vec<&str> = detections.iter().map(|d| spotter.recogniser.summary.classes[d.class].as_str()).collect();
    assert_eq!(words, ["yes"], "{detections:?}");
}
