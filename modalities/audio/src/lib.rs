//! # ati-audio — the smart cochlea
//!
//! The microphone as an ATI modality (§6.1 of the paper).
pub mod dsp;
pub mod frontend;
pub mod kws;
pub mod source;
