//! # ati-camera — the camera modality
//!
//! - [`sensor`]: a physics-grounded phone-camera simulator (photo-electrons, shot and read noise,
//!   gain, full well, ADC, sRGB; motion blur from rotation and parallax).
//! - [`photo`]: photos as linear radiance; frames as 8-bit sRGB.
//! - [`scene`]: scene sets (`scenes.toml`).
//! - [`track`]: the closed-track lap scenario of §4.1 (IMU, light sensor, object in view).
//! - [`ae`]: the phone baselines, auto exposure and EIS.
//! - [`quality`]: the camera's quality vector.
//! - [`reflex_maps`]: L1's camera maps derived from the sensor model and stated constants.
//! - [`resample`]: L3's input, a view resampled to 224² (PIL's antialiased bilinear) in CHW.
//! - [`classifier`]: L3 (EfficientNet-Lite0 through ONNX Runtime) and the in-process L4 (TTA on the
//!   full-resolution capture).
//! - [`device`]: the simulated camera as a [`ati_core::SensorControl`] backend.
//! - [`experiment`]: laps under each sensing strategy, for `atid bench laps`.
//! - [`rule`]: L1's camera rule (§4.2); [`reward`]: L2's lap reward (§4.3); [`lap`]: the router's lap
//!   rule (§4.4).

pub mod ae;
pub mod backend;
pub mod classifier;
pub mod device;
pub mod experiment;
pub mod lap;
pub mod photo;
pub mod quality;
pub mod reflex_maps;
pub mod resample;
pub mod reward;
pub mod rule;
pub mod scene;
pub mod sensor;
pub mod track;
