//! Every backend `atid` knows, by `source.kind`. Adding one is a type implementing
//! [`ati_runtime::BackendKind`] in its modality crate and one line here.

use ati_runtime::Registry;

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
