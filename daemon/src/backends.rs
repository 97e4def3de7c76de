//! Every backend `atid` knows, by `source.kind`, and every reflex rule beyond the built-in ones,
//! by `[reflex] rule`. Adding one is a type implementing [`ati_runtime::BackendKind`] (or a
//! [`RuleKind`]) in its modality crate and one line here.

use ati_core::reflex::RuleKind;
use ati_runtime::Registry;

/// The modality crates' reflex rules (the camera's §4.2 rule).
pub const RULES: &[RuleKind] = ati_camera::rule::RULES;

pub fn registry() -> Registry {
    let mut r = Registry::new();
    r.add::<ati_runtime::scripted::Scripted>()
        .add::<ati_camera::backend::SimCameraBackend>()
        .add::<ati_imu::backend::SimImuBackend>()
        .add::<ati_imu::backend::RecordedImuBackend>()
        .add::<ati_audio::backend::ScenarioKind>()
        .add::<ati_audio::backend::WavKind>()
        .add::<ati_audio::backend::CpalKind>()
        .add::<ati_phone::backend::AdbCameraBackend>()
        .add::<ati_camera::backend::CameraReplayBackend>()
        .add::<ati_imu::backend::ImuReplayBackend>()
        .add::<ati_audio::backend::ReplayKind>();
    r
}
