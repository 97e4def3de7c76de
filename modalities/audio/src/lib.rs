//! # ati-audio — the smart cochlea
//!
//! The microphone as an ATI modality (§6.1 of the paper): the same closed loop as the camera's,
//! on 10 ms frames of 16 kHz audio.
//!
//! ```text
//!  source (cpal capture · WAV · scenario mixer)
//!     │ 10 ms frames
//!     ▼
//!  dsp::Levels ──readings (peak, noise, speech)──► L1 reflex (mic.toml: gain from speech level,
//!     │                                            clipping bound on the peak, slow release)
//!     │                          L2 arm per episode ──offsets──┘      │ Enforced
//!     ▼                          (noise × speech context)             ▼
//!  gain ─► noise suppression ─► 16-bit ─► frontend (TFLM, bit-exact) ─► kws (ort) ─► detections
//!                                   │                                        │ confidence
//!                                   └─ QV (rms, clipping, noise floor, SNR)  └─► L2 reward
//! ```
//!
//! - [`source`]: WAV files and live capture through `cpal`.
//! - [`dsp`]: level trackers, gain, Wiener noise suppression, the passive AGC baseline.
//! - [`frontend`]: the TensorFlow Lite Micro audio front end, bit-exact with the reference.
//! - [`kws`]: keyword models through ONNX Runtime and micro_speech-style streaming detection.
//! - [`cochlea`]: the per-frame loop and its three strategies (passive AGC, L1, L1/L2).
//! - [`reward`]: what L2 learns from — keyword confidence and SNR gained, relative to L1's own
//!   setting on the same sound.
//! - [`scenario`]: keyword-in-noise scenes for experiments.

pub mod backend;
pub mod cochlea;
pub mod dsp;
pub mod experiment;
pub mod frontend;
pub mod kws;
pub mod reward;
pub mod scenario;
pub mod source;
pub mod synth;
