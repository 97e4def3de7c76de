//! The phone camera as a runtime backend (`source = { kind = "adb", … }`): exposure and ISO of a
//! phone's camera through the bridge, its accelerometer, gyroscope and light sensor as L1's
//! readings, and QV + L3 on its frames. The link to the phone runs on its own thread
//! ([`crate::link`]); `sample` and `actuate` only read what the link last received and leave the
//! wanted setting for it, so a slow, unplugged or restarting phone never stalls the loop.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::bridge::Format;
use ati_camera::backend::{FRAME_PERIOD, FrameMeter};
use ati_camera::device::SimCamera as Camera;
use ati_camera::photo::Frame;
use ati_camera::sensor::{Capture, SensorModel};
use ati_core::{Enforced, SensorControl, Timestamp};
use ati_runtime::bus::IMU_SAMPLE;
use ati_runtime::{
    Analyse, Backend, BackendError, BackendKind, BuildContext, Bus, Capabilities, Observation, PayloadKind, RawInput,
    Replayable, StandIn,
};
use serde::Deserialize;
use tokio::sync::watch;

use crate::link::{self, LinkConfig, Shared, Wanted, lock};
use crate::yuv;

/// `source = { kind = "adb", serial = "…", socket = "ati-camera", agent = "…", … }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdbCameraConfig {
    /// The device's serial as `adb devices` lists it; "" takes the only device attached.
    #[serde(default)]
    pub serial: String,
    /// The adb server; "" is 127.0.0.1:$ANDROID_ADB_SERVER_PORT (5037).
    #[serde(default)]
    pub server: String,
    /// `HOST:PORT` to `adb connect` first (a phone on Wi-Fi, an emulated phone); its serial is then
    /// that address.
    #[serde(default)]
    pub connect: String,
    /// The agent's abstract socket on the phone.
    #[serde(default = "socket")]
    pub socket: String,
    /// The agent jar to push and start when nobody listens on the socket; omit to use an agent
    /// that is already running.
    #[serde(default)]
    pub agent: Option<PathBuf>,
    /// Folder with efficientnet_lite0.onnx and imagenet_labels.txt; omit to run without L3.
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Measure and classify every n-th tick's latest frame.
    #[serde(default = "three")]
    pub l3_every: u32,
    /// Ticks (frames) per L2 episode.
    #[serde(default = "episode")]
    pub episode_frames: u64,
}

fn socket() -> String {
    "ati-camera".into()
}
fn three() -> u32 {
    3
}
fn episode() -> u64 {
    90
}

/// Readings older than this are not used (the loop holds its last good ones).
const STALE: Duration = Duration::from_secs(1);

pub struct AdbCameraBackend {
    shared: Arc<Shared>,
    wanted: watch::Sender<Option<Wanted>>,
    stop: Arc<AtomicBool>,
    link: Option<std::thread::JoinHandle<()>>,
    /// The camera as L1 sees it: only `Enforced` settings of its envelope move it (the same
    /// device type as the simulated camera's).
    camera: Camera,
    meter: FrameMeter,
    signals: Vec<String>,
    knobs: Vec<String>,
    l3_every: u32,
    episode_frames: u64,
    bus: Arc<Bus>,
    imu_topic: String,
    last_imu: f64,
    analyser: Option<Arc<dyn Analyse>>,
    /// The phone's own AE is on ([`Backend::sensor_auto`]).
    ae: bool,
}

impl BackendKind for AdbCameraBackend {
    const KIND: &'static str = "adb";
    const ABOUT: &'static str = "a phone's camera over adb (exposure, ISO; its accelerometer, gyroscope and light \
        sensor; L3 EfficientNet-Lite0) through the ATI agent";
    type Config = AdbCameraConfig;
    const PUBLISHES: &'static [&'static str] = &[IMU_SAMPLE];
    /// `serve --camera adb[:SERIAL]`: the phone's camera instead of the simulated one, on the
    /// phone's envelope and its own accelerometer, gyroscope and light sensor, with the same L3.
    const STANDS_IN: Option<StandIn> = Some(StandIn {
        option: "camera",
        replaces: &[<ati_camera::backend::SimCameraBackend as BackendKind>::KIND],
        keep: &["model"],
        device: Some("embedded:s25-camera"),
        own_signals: true,
    });

    fn check(c: &AdbCameraConfig) -> Result<(), (String, String)> {
        if c.l3_every == 0 {
            return Err(("l3_every".into(), "must be at least 1".into()));
        }
        if c.episode_frames == 0 {
            return Err(("episode_frames".into(), "must be at least 1".into()));
        }
        if c.socket.is_empty() || c.socket.contains(char::is_whitespace) {
            return Err(("socket".into(), format!("`{}`: a socket name, without spaces", c.socket)));
        }
        Ok(())
    }

    fn build(c: AdbCameraConfig, ctx: &BuildContext) -> Result<Box<dyn Backend>, BackendError> {
        let envelope = ctx.reflex.envelope();
        let camera = Camera::new(&[envelope]).map_err(|e| BackendError::config("device", e.to_string()))?;
        let classifier = ati_camera::backend::load_l3(c.model.as_deref(), ctx)?;
        let agent = c.agent.as_ref().map(|p| ctx.asset("agent", p)).transpose()?;
        if let Some(a) = &agent
            && !a.is_file()
        {
            return Err(BackendError::config("agent", format!("{} is not a file", a.display())));
        }
        let shared = Arc::new(Shared::default());
        let (wanted, rx) = watch::channel(None);
        let stop = Arc::new(AtomicBool::new(false));
        let cfg = LinkConfig {
            server: if c.server.is_empty() { crate::adb::default_server() } else { c.server.clone() },
            serial: c.serial.clone(),
            connect: c.connect.clone(),
            socket: c.socket.clone(),
            agent,
        };
        let link = link::spawn(cfg, shared.clone(), rx, stop.clone())
            .map_err(|e| BackendError::Device(format!("cannot start the phone link: {e}")))?;
        let meter = FrameMeter::new(classifier, SensorModel::PHONE, ctx.reward_alpha);
        let analyser = match (envelope.knob_index("exposure"), envelope.knob_index("iso")) {
            (Some(e), Some(i)) => Some(meter.analyser(e, i)),
            _ => None,
        };
        Ok(Box::new(Self {
            shared,
            wanted,
            stop,
            link: Some(link),
            camera,
            meter,
            signals: envelope.signals().iter().map(|s| s.name.clone()).collect(),
            knobs: ati_camera::backend::knob_names(envelope),
            l3_every: c.l3_every,
            episode_frames: c.episode_frames,
            bus: ctx.bus.clone(),
            imu_topic: Bus::topic(ctx.name, IMU_SAMPLE),
            last_imu: f64::NEG_INFINITY,
            analyser,
            ae: false,
        }))
    }
}

impl Drop for AdbCameraBackend {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.link.take() {
            let _ = t.join();
        }
    }
}

impl AdbCameraBackend {
    fn take_frame(&self) -> Option<(Frame, Capture)> {
        let f = lock(&self.shared.frame).take()?;
        let (w, h) = (f.width as usize, f.height as usize);
        let rgb = match Format::try_from(f.format) {
            Ok(Format::I420) if f.data.len() == yuv::i420_len(w, h) => yuv::i420_to_rgb(&f.data, w, h),
            Ok(Format::Y8) if f.data.len() == w * h => yuv::y8_to_rgb(&f.data),
            _ => {
                tracing::warn!(
                    "phone: frame {} of {w}×{h} has {} bytes in format {}: dropped",
                    f.frame_number,
                    f.data.len(),
                    f.format
                );
                return None;
            }
        };
        *lock(&self.shared.applied) = f.applied;
        let a = f.applied.unwrap_or_default();
        Some((
            Frame { width: w, height: h, rgb },
            Capture { exposure_s: a.exposure_ns as f64 * 1e-9, iso: f64::from(a.iso) },
        ))
    }
}

impl Backend for AdbCameraBackend {
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            kind: Self::KIND,
            period: FRAME_PERIOD,
            ticks_per_episode: self.episode_frames,
            payload: PayloadKind::Image,
            l3: self.meter.l3(),
            publishes: vec![IMU_SAMPLE],
            trace: None,
        }
    }

    fn sample(&mut self, _tick: u64, _now: Timestamp, out: &mut [f64]) -> Result<bool, BackendError> {
        let r = *lock(&self.shared.readings);
        if r.at.is_none_or(|t| t.elapsed() > STALE) {
            return Ok(true); // NaN: the loop holds the last good readings
        }
        for (name, o) in self.signals.iter().zip(out.iter_mut()) {
            let v = match name.as_str() {
                "lux" => r.lux,
                "acc" => r.acc,
                "gyro" => r.gyro,
                _ => None,
            };
            if let Some(v) = v {
                *o = v;
            }
        }
        if let Some(imu) = r.imu
            && imu[0] > self.last_imu
        {
            self.last_imu = imu[0];
            self.bus.publish(&self.imu_topic, &imu);
        }
        Ok(true)
    }

    fn actuate(&mut self, tick: u64, setting: Enforced) -> Result<Observation, BackendError> {
        self.camera.apply(setting).map_err(BackendError::device)?;
        let want = Wanted { ae: self.ae, ..wanted(self.camera.capture()) };
        self.wanted.send_if_modified(|w| {
            let changed = *w != Some(want);
            *w = Some(want);
            changed
        });
        if !tick.is_multiple_of(u64::from(self.l3_every)) {
            // Frames between measured ticks are skipped by design, not dropped.
            lock(&self.shared.frame).take();
            return Ok(Observation::default());
        }
        let Some((frame, capture)) = self.take_frame() else { return Ok(Observation::default()) };
        Ok(self.meter.measure(frame, capture))
    }

    fn end_episode(&mut self) -> Option<f64> {
        self.meter.finish()
    }

    /// Frames as the phone delivered them (converted to RGB) with the capture result's exposure
    /// and ISO: replayed by `camera_replay`.
    fn record(&mut self) -> Option<Replayable> {
        Some(self.meter.record(&self.knobs))
    }

    fn take_raw(&mut self) -> Option<RawInput> {
        self.meter.take_raw()
    }

    fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    fn analyser(&self) -> Option<Arc<dyn Analyse>> {
        self.analyser.clone()
    }

    fn gauges(&self) -> Option<Arc<dyn ati_runtime::Gauges>> {
        Some(self.shared.clone())
    }

    /// The phone's AE: the next control asks for `CONTROL_AE_MODE_ON`, and frames are measured
    /// with the exposure and ISO its capture results report.
    fn sensor_auto(&mut self, on: bool) -> bool {
        self.ae = on;
        true
    }
}

/// The setting to send for the capture L1 enforced (the link narrows it to the phone's ranges,
/// [`crate::link::narrow`]).
fn wanted(c: Capture) -> Wanted {
    Wanted { exposure_ns: (c.exposure_s * 1e9).round() as i64, iso: c.iso.round() as i32, ae: false }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_are_narrowed_to_the_ranges_the_phone_reports() {
        let reflex = ati_camera::rule::reflex("s25", ati_core::devices::S25_CAMERA).expect("spec");
        let e = reflex.envelope();
        let mut cam = Camera::new(&[e]).expect("camera knobs");
        let narrow = crate::bridge::Camera {
            exposure_min_ns: 1_000_000,
            exposure_max_ns: 20_000_000,
            iso_min: 100,
            iso_max: 800,
            ..Default::default()
        };
        let mut outside = 0;
        // Bright and still: L1 wants a short exposure and low ISO; dark: long and high.
        for lux in [20_000.0, 2.0] {
            let r = e.readings_named(&[("lux", lux), ("acc", 0.0), ("gyro", 0.0)]).expect("readings");
            cam.apply(reflex.enforce(&reflex.baseline(&r, None), &r, None).enforced).expect("own envelope");
            let c = cam.capture();
            let want = wanted(c);
            assert_eq!(
                want,
                Wanted { exposure_ns: (c.exposure_s * 1e9).round() as i64, iso: c.iso.round() as i32, ae: false }
            );
            let w = crate::link::narrow(want, &narrow);
            assert!(
                (1_000_000..=20_000_000).contains(&w.exposure_ns) && (100..=800).contains(&w.iso),
                "{lux} lux: {w:?}"
            );
            outside += usize::from(w != want);
        }
        assert!(outside > 0, "L1's own setting in the dark is outside the narrow range, so narrowing did something");
        // A camera that reports no (or nonsense) ranges leaves the setting as L1 enforced it.
        let want = wanted(cam.capture());
        assert_eq!(crate::link::narrow(want, &crate::bridge::Camera::default()), want);
    }

    #[test]
    fn a_setting_from_another_envelope_is_refused() {
        let s25 = ati_camera::rule::reflex("s25", ati_core::devices::S25_CAMERA).expect("spec");
        let sim = ati_camera::rule::reflex("sim", ati_core::devices::SIM_CAMERA).expect("spec");
        let mut cam = Camera::new(&[s25.envelope()]).expect("camera knobs");
        let r = sim.envelope().readings_named(&[("lux", 100.0), ("acc", 0.0), ("gyro", 0.0)]).expect("readings");
        let other = sim.enforce(&sim.baseline(&r, None), &r, None).enforced;
        assert!(cam.apply(other).is_err());
    }
}
