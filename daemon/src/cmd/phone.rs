//! `atid phone probe`: reaches the camera agent on a phone through adb and times one setting.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use ati_phone::link::{LinkConfig, Wanted};
use ati_phone::probe::Ask;

#[derive(clap::Subcommand)]
pub enum PhoneOp {
    /// Reach the camera agent through adb (pushing and starting it if `--agent` is given and none
    /// runs), print its hello and camera, set one exposure and ISO and time the first frame that
    /// applied them; prints JSON.
    Probe {
        /// The device's serial (`adb devices`); "" takes the only one attached.
        #[arg(long, default_value = "")]
        serial: String,
        /// The adb server (default 127.0.0.1:$ANDROID_ADB_SERVER_PORT, else 5037).
        #[arg(long)]
        server: Option<String>,
        /// `HOST:PORT` to `adb connect` first.
        #[arg(long, default_value = "")]
        connect: String,
        #[arg(long, default_value = "ati-camera")]
        socket: String,
        /// The agent jar to push and start if none runs.
        #[arg(long)]
        agent: Option<PathBuf>,
        #[arg(long, default_value_t = 10.0)]
        exposure_ms: f64,
        #[arg(long, default_value_t = 400)]
        iso: i32,
        /// Ask for the phone's own auto exposure instead of `--exposure-ms`/`--iso`, and report
        /// the frame `--ae-frames` after the first one under AE too.
        #[arg(long)]
        ae: bool,
        #[arg(long, default_value_t = 30)]
        ae_frames: u64,
        #[arg(long, default_value_t = 10_000)]
        timeout_ms: u64,
    },
}

pub async fn run(op: PhoneOp) -> Result<()> {
    let PhoneOp::Probe { serial, server, connect, socket, agent, exposure_ms, iso, ae, ae_frames, timeout_ms } = op;
    if !(exposure_ms.is_finite() && exposure_ms > 0.0) || iso <= 0 {
        bail!("--exposure-ms and --iso must be positive");
    }
    let cfg = LinkConfig {
        server: server.unwrap_or_else(ati_phone::adb::default_server),
        serial,
        connect,
        socket,
        agent: agent.map(|a| std::path::absolute(&a).unwrap_or(a)),
    };
    let ask = if ae {
        Ask::Ae { frames: ae_frames }
    } else {
        Ask::Manual(Wanted { exposure_ns: (exposure_ms * 1e6).round() as i64, iso, ae: false })
    };
    let p = ati_phone::probe::probe(&cfg, ask, Duration::from_millis(timeout_ms)).await?;
    let applied = |f: &ati_phone::bridge::Frame| {
        let a = f.applied.unwrap_or_default();
        serde_json::json!({"frame": f.frame_number, "width": f.width, "height": f.height,
            "exposure_ms": a.exposure_ns as f64 * 1e-6, "iso": a.iso,
                "frame_duration_ms": a.frame_duration_ns as f64 * 1e-6, "ae": a.ae, "control": a.control_id})
    };
    let c = &p.camera;
    println!(
        "{}",
        serde_json::json!({
            "serial": p.serial, "model": p.hello.model, "android": p.hello.android, "agent": p.hello.software,
            "camera": {"id": c.id, "facing": c.facing, "manual_sensor": c.manual_sensor, "width": c.width,
                "height": c.height,
                       "exposure_ms": [c.exposure_min_ns as f64 * 1e-6, c.exposure_max_ns as f64 * 1e-6],
                           "iso": [c.iso_min, c.iso_max], "pipeline_depth": c.pipeline_depth},
            "asked": if ae { serde_json::json!({"ae": true}) } else { serde_json::json!({"exposure_ms": exposure_ms,
                "iso": iso}) },
            "first_frame": p.first.as_ref().map(applied),
            "applied_frame": p.applied.as_ref().map(|(f, _)| applied(f)),
            "settled_frame": p.settled.as_ref().map(applied),
            "settings_to_frame_ms": p.applied.as_ref().map(|(_, d)| d.as_secs_f64() * 1e3),
            "frames": p.frames, "sensor_samples": p.sensor_samples,
        })
    );
    if p.applied.is_none() {
        bail!("no frame applied the setting within {timeout_ms} ms ({} frames seen)", p.frames);
    }
    if ae && ae_frames > 0 && p.settled.is_none() {
        bail!("AE ran, but {ae_frames} more frames did not come within {timeout_ms} ms ({} frames seen)", p.frames);
    }
    Ok(())
}
