//! One episode of the cochlea experiment: a scene through a [`Cochlea`], frame by frame, with its
//! speech and noise tracks as shadows, scored on what the spotter detected, its confidence on the
//! true keyword, the SNR the chain achieved and the samples it clipped.

use crate::cochlea::{Cochlea, FrameError};
use crate::dsp::FRAME;
use crate::reward::{Truth, Utterance};
use crate::scenario::Scene;

#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    /// The first keyword detected, if any.
    pub detected: Option<usize>,
    /// Highest averaged probability of the true keyword over the clip (of any keyword without
    /// a target).
    pub confidence: f64,
    pub snr_in_db: f64,
    pub snr_out_db: f64,
    pub clipped: usize,
    pub frames: usize,
    /// Frames in which L1 cut the proposal.
    pub clamped: usize,
    pub mean_gain_db: f64,
    pub mean_ns: f64,
    /// L1/L2 with a [`crate::cochlea::Reference`]: L1's own setting's reward on the same sound.
    pub reference: Option<f64>,
    /// L1/L2: the episode's context and the arm its reward was credited to.
    pub l2: Option<(u16, u16)>,
}

impl EpisodeResult {
    pub fn correct(&self, target: Option<usize>) -> bool {
        self.detected == target
    }
    pub fn snr_gain_db(&self) -> f64 {
        self.snr_out_db - self.snr_in_db
    }
    /// The utterance's reward ([`crate::reward::reward`]).
    pub fn reward(&self) -> f64 {
        crate::reward::reward(self.confidence, self.snr_in_db, self.snr_out_db)
    }
    /// What L2 learns from: the reward relative to the reference's, when there is one.
    pub fn learned(&self) -> f64 {
        self.reward() - self.reference.unwrap_or(0.0)
    }
}

/// Runs `scene` (its length a multiple of [`FRAME`]; a partial last frame is dropped) with the
/// keyword `target` (a class index, or `None` for a clip without one). The spotters are reset
/// first; levels and L2 carry over from earlier episodes.
pub fn run_episode(
    c: &mut Cochlea,
    scene: &Scene,
    keyword_len: usize,
    target: Option<usize>,
) -> Result<EpisodeResult, FrameError> {
    c.next_utterance(target);
    let keywords: Vec<usize> =
        c.ear.spotter.as_ref().map(|s| s.recogniser.summary.keywords().collect()).unwrap_or_default();
    // The microphone's ADC: saturation at full scale and 16-bit quantisation.
    let mix: Vec<f32> =
        scene.mix().into_iter().map(|v| f32::from((v.clamp(-1.0, 1.0) * 32767.0).round() as i16) / 32768.0).collect();
    let frames = mix.len() / FRAME;
    let mut heard = Utterance::default();
    let mut detected = None;
    let (mut clipped, mut clamped, mut gain, mut ns) = (0, 0, 0.0, 0.0);
    for k in 0..frames {
        let r = k * FRAME..(k + 1) * FRAME;
        let mut m = mix[r.clone()].to_vec();
        let mut s = scene.speech[r.clone()].to_vec();
        let mut n = scene.noise[r].to_vec();
        let out = c.frame(&mut m, &mut [&mut s, &mut n])?;
        clipped += out.clipped;
        clamped += usize::from(out.clamped);
        gain += f64::from(out.gain_db);
        ns += out.ns_level as f64;
        if detected.is_none() {
            detected = out.detections.first().map(|d| d.class);
        }
        let average = c.ear.spotter.as_ref().map(|sp| sp.detector.average()).unwrap_or_default();
        heard.hear(&average, target, &keywords, Some((&s, &n)));
    }
    let truth = Truth {
        span: (scene.onset, scene.onset + keyword_len),
        speech: &scene.speech[..frames * FRAME],
        noise: &scene.noise[..frames * FRAME],
    };
    let (snr_in, snr_out) = heard.snr(&truth).unwrap_or((0.0, 0.0));
    let reference = c.reference.as_ref().and_then(|r| r.heard.reward(Some(&truth)));
    let f = frames.max(1) as f64;
    Ok(EpisodeResult {
        detected,
        confidence: f64::from(heard.confidence),
        snr_in_db: snr_in,
        snr_out_db: snr_out,
        clipped,
        frames,
        clamped,
        mean_gain_db: gain / f,
        mean_ns: ns / f,
        reference,
        l2: None,
    })
}

/// A keyword recording.
#[derive(Debug, Clone)]
pub struct Clip {
    pub word: String,
    pub voice: String,
    pub speed: u32,
    pub samples: Vec<f32>,
}

/// Clips and noise beds.
#[derive(Debug, Clone, Default)]
pub struct Corpus {
    pub clips: Vec<Clip>,
    pub beds: Vec<(String, Vec<f32>)>,
}

/// One planned episode. Trials of a session share a speaker level, a noise bed and an SNR, so
/// the level trackers (and L2's context) carry over from one utterance to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    pub session: usize,
    pub clip: usize,
    pub bed: usize,
    pub cond: crate::scenario::Condition,
    pub seed: u64,
}

/// Lead-in noise before the keyword and the tail after it, seconds.
pub const LEAD_S: f32 = 0.6;
pub const TAIL_S: f32 = 0.5;

/// The conditions a plan draws from.
#[derive(Debug, Clone, Copy)]
pub struct Conditions<'a> {
    /// Speech levels, dBFS.
    pub levels: &'a [f32],
    pub snrs: &'a [f32],
    /// Probability of a bang in a clip.
    pub bang_p: f64,
    pub per_session: usize,
}

/// `sessions` sessions over `clips` (indices into the corpus), each session with a random level,
/// SNR and bed from `conds`.
pub fn plan(corpus: &Corpus, clips: &[usize], sessions: usize, conds: &Conditions, seed: u64) -> Vec<Trial> {
    let mut rng = ati_core::rng::Rng::seed(seed);
    let mut out = Vec::new();
    let Conditions { levels, snrs, bang_p, per_session } = *conds;
    if clips.is_empty() || corpus.beds.is_empty() || levels.is_empty() || snrs.is_empty() {
        return out;
    }
    for session in 0..sessions {
        let speech_dbfs = levels[rng.below(levels.len() as u32) as usize];
        let snr_db = snrs[rng.below(snrs.len() as u32) as usize];
        let bed = rng.below(corpus.beds.len() as u32) as usize;
        for _ in 0..per_session {
            let bang_dbfs = (rng.f64() < bang_p).then(|| -1.0 - 5.0 * rng.f64() as f32);
            out.push(Trial {
                session,
                clip: clips[rng.below(clips.len() as u32) as usize],
                bed,
                cond: crate::scenario::Condition { snr_db, speech_dbfs, bang_dbfs },
                seed: rng.next_u64(),
            });
        }
    }
    out
}

/// The trial's scene (deterministic for its seed).
pub fn scene(corpus: &Corpus, t: &Trial) -> Scene {
    let kw = &corpus.clips[t.clip].samples;
    let lead = (LEAD_S * crate::dsp::SAMPLE_RATE as f32) as usize;
    let tail = (TAIL_S * crate::dsp::SAMPLE_RATE as f32) as usize;
    let total = (lead + kw.len() + tail).div_ceil(FRAME) * FRAME;
    let mut rng = ati_core::rng::Rng::seed(t.seed);
    crate::scenario::compose(kw, &corpus.beds[t.bed].1, &t.cond, total, lead, &mut rng)
}

/// Runs the trials in order; a new session resets what the cochlea heard. With `learn`, each
/// episode's reward goes to L2.
pub fn run(
    c: &mut Cochlea,
    corpus: &Corpus,
    trials: &[Trial],
    learn: bool,
    class_of: &dyn Fn(&str) -> Option<usize>,
) -> Result<Vec<EpisodeResult>, FrameError> {
    let mut out = Vec::with_capacity(trials.len());
    let mut session = None;
    for t in trials {
        if session != Some(t.session) {
            c.reset();
            session = Some(t.session);
        }
        let clip = &corpus.clips[t.clip];
        let sc = scene(corpus, t);
        let mut r = run_episode(c, &sc, clip.samples.len(), class_of(&clip.word))?;
        let choice = c.end_episode(learn.then(|| r.learned()));
        r.l2 = choice.map(|ch| (ch.context, c.control.last_realised().unwrap_or(ch.arm)));
        out.push(r);
    }
    Ok(out)
}
