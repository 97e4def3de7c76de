//! The cochlea's loop: the clipping reflex, refused input, and L2 against the passive AGC on
//! keywords in noise.

use ati_audio::cochlea::{Cochlea, FrameError, Strategy};
use ati_audio::dsp::{FRAME, db_to_gain};
use ati_audio::experiment::{self, Clip, Corpus};
use ati_audio::kws::{Recogniser, Spotter};
use ati_core::calibration::Mode;
use ati_core::{Reflex, Timestamp};

fn reflex() -> Reflex {
    Reflex::from_toml_str("mic.toml", ati_core::devices::MIC).expect("mic spec")
}

fn cochlea(strategy: Strategy) -> Cochlea {
    Cochlea::new(
        "mic.toml",
        reflex(),
        strategy,
        &ati_runtime::LoopConfig {
            strategy: ati_core::calibration::Strategy::Ucb1 { c: 0.2 },
            seed: 1,
            mode: Mode::Learn,
            consolidation: Default::default(),
        },
    )
    .expect("cochlea")
}

const MODELS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/kws");

/// Every keyword of model `stem` spoken by `voices` at 160 wpm, and a pink-noise bed.
fn corpus(stem: &str, voices: &[&str], seed: u64) -> (ati_audio::kws::ModelSummary, Corpus) {
    let summary = Recogniser::load_named(std::path::Path::new(MODELS), stem).expect("model").summary;
    let mut corpus = Corpus::default();
    for i in summary.keywords() {
        let w = &summary.classes[i];
        for v in voices {
            let samples = ati_audio::synth::speak(w, v, 160).expect("espeak-ng and sox");
            corpus.clips.push(Clip { word: w.clone(), voice: (*v).into(), speed: 160, samples });
        }
    }
    let mut rng = ati_core::rng::Rng::seed(seed);
    corpus.beds.push(("pink".into(), ati_audio::scenario::pink_noise(16_000 * 6, &mut rng)));
    (summary, corpus)
}

/// 10 ms of a 300 Hz tone at `amp` (continuing the phase of frame `k`).
fn tone(amp: f32, k: usize) -> Vec<f32> {
    (0..FRAME).map(|i| amp * (2.0 * std::f32::consts::PI * 300.0 * (k * FRAME + i) as f32 / 16_000.0).sin()).collect()
}

#[test]
fn the_clipping_reflex_cuts_the_gain_on_the_frame_of_a_bang() {
    let mut c = cochlea(Strategy::L1);
    // Quiet speech-like bursts (-50 dBFS) with silence between them: the gain climbs high.
    let mut last = None;
    for k in 0..300 {
        let mut f = if (k / 20) % 2 == 0 { tone(db_to_gain(-47.0), k) } else { vec![0.0; FRAME] };
        last = Some(c.frame(&mut f, &mut []).expect("frame"));
    }
    let before = last.expect("frames ran");
    assert!(before.gain_db >= 24.0, "gain before the bang {}", before.gain_db);
    // A bang peaking at -2 dBFS: at the gain before it, the output would clip hard.
    let mut bang = tone(db_to_gain(-2.0), 300);
    assert!(bang.iter().any(|v| v.abs() * db_to_gain(before.gain_db) >= 1.0));
    let out = c.frame(&mut bang, &mut []).expect("frame");
    assert!(out.clamped, "L1 must cut the proposal");
    assert!(out.gain_db <= 1.0, "gain on the bang frame {}", out.gain_db);
    assert_eq!(out.clipped, 0, "no sample clipped on the bang frame");
    // Release is slow: one 2 dB step per frame at most, and the peak's own 20 dB/s release.
    let mut g = out.gain_db;
    for k in 301..306 {
        let mut f = tone(db_to_gain(-47.0), k);
        let o = c.frame(&mut f, &mut []).expect("frame");
        assert!(o.gain_db <= g + 2.0 + 1e-6, "{} after {}", o.gain_db, g);
        g = o.gain_db;
    }
    assert!(g < before.gain_db - 10.0, "still well below the pre-bang gain 50 ms later: {g}");
}

#[test]
fn a_frame_with_nan_or_the_wrong_length_is_refused_and_changes_nothing() {
    let mut c = cochlea(Strategy::L1);
    for k in 0..50 {
        c.frame(&mut tone(0.01, k), &mut []).expect("frame");
    }
    let mut probe = tone(0.01, 50);
    let reference = {
        let mut twin = cochlea(Strategy::L1);
        for k in 0..50 {
            twin.frame(&mut tone(0.01, k), &mut []).expect("frame");
        }
        twin.frame(&mut probe.clone(), &mut []).expect("frame").gain_db
    };
    let mut bad = probe.clone();
    bad[17] = f32::NAN;
    let e = c.frame(&mut bad, &mut []).unwrap_err();
    assert!(matches!(e, FrameError::NotFinite { index: 17, .. }), "{e}");
    assert_eq!(e.to_string(), "sample 17 is NaN: audio samples must be finite");
    let e = c.frame(&mut vec![0.0; 100], &mut []).unwrap_err();
    assert_eq!(e.to_string(), "a frame is 160 samples, got 100");
    assert_eq!(c.frame(&mut probe, &mut []).expect("frame").gain_db, reference, "the refused frames left no trace");
}

/// L1/L2 — trained, consolidated under the default (ε, δ) rule, then in infer mode — against the
/// passive AGC. 250 training utterances over 9 contexts × 25 arms give the rule nothing it can
/// consolidate (printed), so infer mode plays L1's baseline: the margin is L1's reflex.
#[test]
fn l2_beats_the_passive_agc_on_keywords_in_noise() {
    let models = std::path::Path::new(MODELS);
    let stem = "keyword_spotting_mobilenetv2";
    let (summary, corpus) = corpus(stem, &["en-us", "en-gb", "en-us+m3", "en-us+f3"], 5);
    let voice = |names: &[&str]| -> Vec<usize> {
        (0..corpus.clips.len()).filter(|&i| names.contains(&corpus.clips[i].voice.as_str())).collect()
    };
    let levels = [-50.0, -30.0, -10.0];
    let snrs = [0.0, 10.0];
    let conds = experiment::Conditions { levels: &levels, snrs: &snrs, bang_p: 0.1, per_session: 4 };
    let train = experiment::plan(&corpus, &voice(&["en-us", "en-gb", "en-us+m3"]), 250, &conds, 11);
    let test = experiment::plan(&corpus, &voice(&["en-us+f3"]), 30, &conds, 12);
    let class_of = |w: &str| summary.class_index(w);
    let mut accuracy = Vec::new();
    for strategy in [Strategy::PassiveAgc, Strategy::L1L2] {
        let spotter = Spotter::new(Recogniser::load_named(models, stem).expect("model"), 2).expect("spotter");
        let mut c = cochlea(strategy).with_spotter(spotter);
        if strategy == Strategy::L1L2 {
            experiment::run(&mut c, &corpus, &train, true, &class_of).expect("training");
            let n = c.control.l2.bandit.consolidate(Timestamp::ZERO);
            println!("{n} contexts consolidated");
            c.set_mode(Mode::Infer);
        }
        let res = experiment::run(&mut c, &corpus, &test, false, &class_of).expect("test");
        let ok = res.iter().zip(&test).filter(|(r, t)| r.correct(class_of(&corpus.clips[t.clip].word))).count();
        let snr = res.iter().map(|r| r.snr_gain_db()).sum::<f64>() / res.len() as f64;
        accuracy.push((ok as f64 / res.len() as f64, snr));
    }
    let [(agc, agc_snr), (l2, l2_snr)] = accuracy[..] else { unreachable!() };
    println!("AGC {agc:.3} {agc_snr:.2} dB, L1/L2 {l2:.3} {l2_snr:.2} dB");
    assert!(l2 > agc + 0.05, "L1/L2 {:.1} % vs passive AGC {:.1} %", l2 * 100.0, agc * 100.0);
    assert!(l2_snr > agc_snr + 1.0, "SNR gain L1/L2 {l2_snr:.2} dB vs AGC {agc_snr:.2} dB");
}

/// The reference hears L1's own setting on the same sound: while L1/L2 plays the zero arm (infer
/// mode, empty table) every relative reward is exactly 0 though the rewards themselves vary;
/// while it plays another arm, the relative rewards vary less than the rewards (here 0.126 against
/// 0.163).
#[test]
fn the_reference_takes_the_utterance_out_of_the_reward() {
    let models = std::path::Path::new(MODELS);
    let stem = "tflite_micro_speech";
    let (summary, corpus) = corpus(stem, &["en-us", "en-gb"], 7);
    let all: Vec<usize> = (0..corpus.clips.len()).collect();
    let conds =
        experiment::Conditions { levels: &[-50.0, -30.0, -12.0], snrs: &[0.0, 5.0, 15.0], bang_p: 0.1, per_session: 4 };
    let trials = experiment::plan(&corpus, &all, 10, &conds, 3);
    let class_of = |w: &str| summary.class_index(w);
    let spotter = || Spotter::new(Recogniser::load_named(models, stem).expect("model"), 2).expect("spotter");
    let sd = |x: &[f64]| {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() as f64 - 1.0)).sqrt()
    };
    let mut c = cochlea(Strategy::L1L2).with_spotter(spotter()).with_reference(spotter()).expect("reference");
    c.set_mode(Mode::Infer);
    let zero = experiment::run(&mut c, &corpus, &trials, false, &class_of).expect("zero arm");
    let rewards: Vec<f64> = zero.iter().map(|r| r.reward()).collect();
    assert!(zero.iter().all(|r| r.learned() == 0.0), "{:?}", zero.iter().map(|r| r.learned()).collect::<Vec<_>>());
    assert!(sd(&rewards) > 0.05, "the utterances differ: sd {}", sd(&rewards));

    // Every context plays +6 dB and one level more suppression.
    let arms = &c.control.l2.arms;
    let arm = (0..arms.len() as u16).find(|&a| arms.offsets(a) == [3, 1]).expect("the +6 dB, NS +1 arm");
    let mut table = c.control.l2.bandit.table().clone();
    for e in table.entries.iter_mut() {
        *e = Some(ati_core::calibration::table::TableEntry {
            arm,
            value: 0.0,
            visits: 0,
            consolidated_at: Timestamp::ZERO,
        });
    }
    c.control.l2.bandit.set_table(table).expect("table");
    let other = experiment::run(&mut c, &corpus, &trials, false, &class_of).expect("another arm");
    let (own, rel): (Vec<f64>, Vec<f64>) = other.iter().map(|r| (r.reward(), r.learned())).unzip();
    println!("sd of the reward {:.3}, of the relative reward {:.3}", sd(&own), sd(&rel));
    assert!(rel.iter().any(|v| *v != 0.0), "the arm changed what was heard");
    assert!(sd(&rel) < sd(&own), "relative {:.3} vs own {:.3}", sd(&rel), sd(&own));
}

#[test]
fn synthesis_names_what_failed() {
    let e = match ati_audio::synth::speak("yes", "zz9", 160) {
        Ok(s) => panic!("{} samples for a voice that does not exist", s.len()),
        Err(e) => e.to_string(),
    };
    assert_eq!(
        e,
        "`espeak-ng` failed for \"yes\" (zz9, 160 wpm): Error: The specified espeak-ng voice does not exist."
    );
    let yes = ati_audio::synth::speak("yes", "en-us", 160).expect("synthesised");
    assert!(yes.len() > 4000 && yes.len() < 32_000, "{} samples", yes.len());
    assert_eq!(ati_audio::synth::speak("yes", "en-us", 160).expect("synthesised"), yes, "synthesis is repeatable");
}
