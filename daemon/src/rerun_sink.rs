//! The live trace for the Rerun viewer, on the `clock` timeline (the loop's injected clock, so a
//! replay lines up with its recording). Per modality `m`:
//!
//! | entity | what | archetype |
//! |---|---|---|
//! | `m/frame` | the frame L3 saw, thinned to `[rerun] frames_per_s` | `EncodedImage` (JPEG) |
//! | `m/setting/KNOB/enforced`, `m/setting/KNOB/l1` | the enforced setting and L1's own proposal | `Scalars` |
//! | `m/l2/arm`, `m/l2/context` | L2's arm and context | `Scalars` |
//! | `m/qv/METRIC` | the quality vector | `Scalars` |
//! | `m/l1/estop` | 1 while over a kinematic limit | `Scalars` |
//! | `m/l3/confidence`, `m/l4/confidence`, `m/router/escalate` | L3, L4, the router | `Scalars` |
//! | `m/l3/label` | L3's top label, when it changes | `TextLog` |
//! | `m/events` | e-stops, detections, what became of each escalation | `TextLog` |
//! | `m/pose`, `m/pose/body`, `m/pose/axes` | the orientation filter's estimate (IMU) | `Transform3D`, `Boxes3D`,
//! `Arrows3D` |
//! | `m/spectrogram` | the features the keyword spotter read, thinned like frames | `Image` (L8) |
//!
//! Scalars go in column batches (`send_columns`); the rest is logged as it comes, from a task
//! on the runtime: the loop thread's part is a channel send and, on the thinned ticks, a copy of
//! the frame. A default blueprint lays the modalities out side by side.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use ati_core::router::frame::Route;
use ati_runtime::{PayloadKind, Trace, TraceKind};
use rerun::blueprint::{
    Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, TextLogView, TimeSeriesView, Vertical,
};
use rerun::{RecordingStream, RecordingStreamBuilder, TextLogLevel, TimeColumn};
use tokio::sync::broadcast::error::TryRecvError;
use tokio::sync::{broadcast, watch};

/// The Rerun SDK as the `rerun` crate re-exports it, without that crate's command-line
/// dependencies.
mod rerun {
    pub use re_sdk::log::TimeColumn;
    pub use re_sdk::*;
    pub use re_sdk_types::archetypes::{Arrows3D, Boxes3D, EncodedImage, Image, Scalars, TextLog, Transform3D};
    pub use re_sdk_types::components::{Color, MediaType, TextLogLevel};
    pub use re_sdk_types::datatypes::Quaternion;
}

use crate::config::{BadSink, RerunConfig, RerunSink as Sink};
use crate::escalation::EscalationRow;
use crate::event::Event;
use crate::hub::{Hub, Modality, pace};

#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    #[error(transparent)]
    Spec(#[from] BadSink),
    #[error("rerun: {0}")]
    Stream(String),
}

/// The Rerun SDK's flags (as `rerun::clap::RerunArgs` has them), with the trace off unless one is given.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RerunArgs {
    /// Save the trace to an .rrd file (`rerun FILE.rrd` opens it).
    #[arg(long, value_name = "FILE.rrd", conflicts_with_all = ["connect", "spawn"], help_heading = "Rerun")]
    save: Option<PathBuf>,
    /// Stream the trace to a running viewer (default rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = rerun::DEFAULT_CONNECT_URL,
        conflicts_with = "spawn", help_heading = "Rerun")]
    connect: Option<String>,
    /// Start a Rerun viewer (`rerun` on the PATH) and stream the trace to it.
    #[arg(long, help_heading = "Rerun")]
    spawn: bool,
}

impl RerunArgs {
    /// The sink the flags name, if any (else `[rerun] sink` decides).
    pub fn sink(&self) -> Option<Sink> {
        match (&self.save, &self.connect, self.spawn) {
            (Some(p), _, _) => Some(Sink::Save(p.clone())),
            (_, Some(u), _) => Some(Sink::Connect(u.clone())),
            (_, _, true) => Some(Sink::Spawn),
            _ => None,
        }
    }
}

/// Opens the recording, with the default blueprint for the modalities; `None` when off.
pub fn open(sink: &Sink, modalities: &[Arc<Modality>]) -> Result<Option<RecordingStream>, RerunError> {
    if *sink == Sink::Off {
        return Ok(None);
    }
    let b = RecordingStreamBuilder::new("atid").with_default_blueprint(blueprint(modalities));
    let err = |e: rerun::RecordingStreamError| RerunError::Stream(e.to_string());
    Ok(Some(match sink {
        Sink::Off => return Ok(None),
        Sink::Save(p) => b.save(p).map_err(err)?,
        Sink::Connect(u) => b.connect_grpc_opts(u.as_str()).map_err(err)?,
        Sink::Spawn => b.spawn().map_err(err)?,
    }))
}

/// One column per modality, side by side: what the sensor gave (frame, pose or spectrogram),
/// then one plot per knob (enforced against L1's proposal), L2's arm, the QV, L3/L4 and the
/// event log.
fn blueprint(modalities: &[Arc<Modality>]) -> Blueprint {
    let columns: Vec<ContainerLike> = modalities
        .iter()
        .map(|m| {
            let n = &m.name;
            let mut views: Vec<ContainerLike> = Vec::new();
            match (m.runtime.caps.payload, m.runtime.caps.trace) {
                (PayloadKind::Image, _) => {
                    views.push(Spatial2DView::new(format!("{n}: frame")).with_origin(format!("/{n}/frame")).into())
                }
                (_, Some(TraceKind::Orientation)) => {
                    views.push(Spatial3DView::new(format!("{n}: orientation")).with_origin(format!("/{n}/pose")).into())
                }
                (_, Some(TraceKind::Spectrogram)) => views.push(
                    Spatial2DView::new(format!("{n}: spectrogram")).with_origin(format!("/{n}/spectrogram")).into(),
                ),
                _ => {}
            }
            for k in knob_names(m) {
                views.push(
                    TimeSeriesView::new(format!("{n}: {k} (enforced, L1)"))
                        .with_origin(format!("/{n}/setting/{k}"))
                        .into(),
                );
            }
            views.push(TimeSeriesView::new(format!("{n}: L2 arm")).with_origin(format!("/{n}/l2/arm")).into());
            views.push(TimeSeriesView::new(format!("{n}: QV")).with_origin(format!("/{n}/qv")).into());
            views.push(
                TimeSeriesView::new(format!("{n}: L3/L4 confidence"))
                    .with_origin(format!("/{n}"))
                    .with_contents([
                        format!("/{n}/l3/confidence"),
                        format!("/{n}/l4/confidence"),
                        format!("/{n}/router/escalate"),
                    ])
                    .into(),
            );
            views.push(
                TextLogView::new(format!("{n}: events"))
                    .with_origin(format!("/{n}"))
                    .with_contents([format!("/{n}/events"), format!("/{n}/l3/label")])
                    .into(),
            );
            Vertical::new(views).with_name(n.clone()).into()
        })
        .collect();
    Blueprint::new(Horizontal::new(columns)).with_auto_views(false)
}

fn knob_names(m: &Modality) -> Vec<String> {
    m.episode_loop().reflex.envelope().knobs().iter().map(|k| k.name.clone()).collect()
}

/// Scalar column buffers of one modality.
#[derive(Default)]
struct Columns {
    rows: usize,
    /// entity suffix → (times, values): a series may be absent on some rows.
    series: BTreeMap<String, (Vec<i64>, Vec<f64>)>,
}

impl Columns {
    fn push(&mut self, t: i64, name: &str, v: f64) {
        let e = match self.series.get_mut(name) {
            Some(e) => e,
            None => self.series.entry(name.to_string()).or_default(),
        };
        e.0.push(t);
        e.1.push(v);
    }
}

/// What the sink keeps per modality.
struct Track {
    name: String,
    /// Each knob's two series (`setting/KNOB/enforced`, `setting/KNOB/l1`), named once.
    knobs: Vec<(String, String)>,
    /// `qv/METRIC`, by the metric's id.
    qv: Vec<String>,
    cols: Columns,
    label: Option<String>,
    in_estop: bool,
    /// When the next pose and spectrogram are due, clock ns ([`pace`]).
    pose_ns: u64,
    spectrogram_ns: u64,
}

const FLUSH_EVERY: Duration = Duration::from_millis(250);
const MAX_ROWS: usize = 512;
const POLL: Duration = Duration::from_millis(50);
/// Poses at most this often on the clock (50 Hz).
const POSE_EVERY_NS: u64 = 20_000_000;
/// The IMU's body as drawn: a phone-sized box, half sizes in metres.
const BODY_HALF_SIZES: [f32; 3] = [0.075, 0.035, 0.004];

/// Runs until `stop` turns true, then drains what the loop published, flushes and closes.
pub async fn run(hub: Arc<Hub>, rec: RecordingStream, cfg: RerunConfig, mut stop: watch::Receiver<bool>) {
    let every_ns = if cfg.frames_per_s > 0.0 { (1e9 / cfg.frames_per_s) as u64 } else { 0 };
    for m in hub.modalities() {
        m.trace_frames_every(every_ns);
        if m.runtime.caps.trace == Some(TraceKind::Orientation) {
            static_pose(&rec, &m.name);
        }
    }
    let mut events: Vec<_> = hub.modalities().iter().map(|m| m.subscribe()).collect();
    let mut escalations: Vec<_> = hub.modalities().iter().map(|m| m.escalation.subscribe()).collect();
    let mut tracks: Vec<Track> = hub
        .modalities()
        .iter()
        .map(|m| Track {
            name: m.name.clone(),
            knobs: knob_names(m).iter().map(|k| (format!("setting/{k}/enforced"), format!("setting/{k}/l1"))).collect(),
            qv: ati_core::qv::Metric::ALL.iter().map(|q| format!("qv/{}", q.name())).collect(),
            cols: Columns::default(),
            label: None,
            in_estop: false,
            pose_ns: 0,
            spectrogram_ns: 0,
        })
        .collect();
    let mut poll = tokio::time::interval(POLL);
    let mut last_flush = tokio::time::Instant::now();
    loop {
        let stopping = tokio::select! {
            _ = poll.tick() => false,
            _ = stop.changed() => true,
        };
        for (i, tr) in tracks.iter_mut().enumerate() {
            while let Some(e) = next(&hub, &mut events[i]) {
                tr.event(&rec, &e, &cfg, every_ns);
                if tr.cols.rows >= MAX_ROWS {
                    tr.flush(&hub, &rec);
                }
            }
            while let Some(row) = next(&hub, &mut escalations[i]) {
                tr.escalation(&rec, &row);
            }
        }
        if stopping || last_flush.elapsed() >= FLUSH_EVERY {
            for tr in &mut tracks {
                tr.flush(&hub, &rec);
            }
            last_flush = tokio::time::Instant::now();
        }
        if stopping {
            break;
        }
    }
    let _ = tokio::task::spawn_blocking(move || rec.flush_blocking()).await;
}

/// The next message, counting what a lagging receiver missed.
fn next<T: Clone>(hub: &Hub, rx: &mut broadcast::Receiver<T>) -> Option<T> {
    loop {
        match rx.try_recv() {
            Ok(v) => return Some(v),
            Err(TryRecvError::Lagged(n)) => {
                hub.servers().telemetry_dropped.fetch_add(n, Ordering::Relaxed);
            }
            Err(TryRecvError::Empty | TryRecvError::Closed) => return None,
        }
    }
}

fn static_pose(rec: &RecordingStream, m: &str) {
    let body = rerun::Boxes3D::from_half_sizes([BODY_HALF_SIZES]).with_colors([rerun::Color::from_rgb(160, 160, 170)]);
    let axes = rerun::Arrows3D::from_vectors([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
        .with_colors([
            rerun::Color::from_rgb(230, 60, 60),
            rerun::Color::from_rgb(60, 200, 60),
            rerun::Color::from_rgb(60, 90, 230),
        ])
        .with_labels(["x", "y", "z"]);
    let sent =
        rec.log_static(format!("{m}/pose/body"), &body).and_then(|()| rec.log_static(format!("{m}/pose/axes"), &axes));
    if let Err(e) = sent {
        tracing::warn!(modality = %m, error = %e, "rerun: the IMU's body was not sent");
    }
}

fn log_level(outcome: &str) -> &'static str {
    match outcome {
        "merged" => TextLogLevel::INFO,
        _ => TextLogLevel::WARN,
    }
}

impl Track {
    fn event(&mut self, rec: &RecordingStream, e: &Event, cfg: &RerunConfig, every_ns: u64) {
        let t = e.at.0 as i64;
        let c = &mut self.cols;
        c.rows += 1;
        for (k, (enforced, l1)) in e.view.knobs().iter().zip(&self.knobs) {
            c.push(t, enforced, k.value);
            c.push(t, l1, k.asked_value);
        }
        c.push(t, "l2/arm", f64::from(e.arm));
        c.push(t, "l2/context", f64::from(e.context));
        c.push(t, "l1/estop", f64::from(u8::from(e.view.estop())));
        if let Some(q) = &e.qv {
            for (m, v) in q.iter() {
                if let Some(name) = self.qv.get(usize::from(m.id())) {
                    c.push(t, name, v);
                }
            }
        }
        if let Some(a) = &e.l3 {
            c.push(t, "l3/confidence", f64::from(a.confidence));
        }
        if let Some(a) = &e.l4 {
            c.push(t, "l4/confidence", a.confidence);
        }
        if let Some((r, _)) = &e.route {
            c.push(t, "router/escalate", f64::from(u8::from(*r == Route::Escalate)));
        }
        // The rest is logged at the event's time (set for this thread, just before each log).
        let m = &self.name;
        let log = |path: String, a: &dyn rerun::AsComponents| {
            rec.set_time("clock", Duration::from_nanos(e.at.0));
            if let Err(err) = rec.log(path.as_str(), a) {
                tracing::warn!(modality = %m, entity = %path, error = %err, "rerun: not sent");
            }
        };
        if e.view.estop() && !self.in_estop {
            let text = format!("e-stop: a kinematic limit was exceeded (frame {}, readings {:?})", e.frame, e.readings);
            log(format!("{m}/events"), &rerun::TextLog::new(text).with_level(TextLogLevel::WARN));
        }
        self.in_estop = e.view.estop();
        for d in &e.detections {
            log(
                format!("{m}/events"),
                &rerun::TextLog::new(format!("detected `{}` ({:.2})", d.label, d.confidence))
                    .with_level(TextLogLevel::INFO),
            );
        }
        if let Some(a) = &e.l3
            && self.label.as_deref() != Some(a.label.as_str())
        {
            log(
                format!("{m}/l3/label"),
                &rerun::TextLog::new(format!("{} ({:.2})", a.label, a.confidence)).with_level(TextLogLevel::DEBUG),
            );
            self.label = Some(a.label.clone());
        }
        if let Some(img) = &e.image
            && every_ns > 0
        {
            match jpeg(&img.rgb, img.width, img.height, cfg.jpeg_quality) {
                Ok(bytes) => log(
                    format!("{m}/frame"),
                    &rerun::EncodedImage::from_file_contents(bytes).with_media_type(rerun::MediaType::JPEG),
                ),
                Err(err) => tracing::warn!(modality = %m, error = %err, "rerun: a frame did not encode"),
            }
        }
        match &e.trace {
            Some(Trace::Orientation(xyzw)) if pace(&mut self.pose_ns, e.at.0, POSE_EVERY_NS) => {
                log(format!("{m}/pose"), &rerun::Transform3D::from_rotation(rerun::Quaternion::from_xyzw(*xyzw)));
            }
            Some(Trace::Spectrogram { frames, bands, data }) if pace(&mut self.spectrogram_ns, e.at.0, every_ns) => {
                let img = spectrogram_image(*frames, *bands, data);
                log(format!("{m}/spectrogram"), &rerun::Image::from_l8(img, [*frames, *bands]));
            }
            _ => {}
        }
    }

    fn escalation(&mut self, rec: &RecordingStream, row: &EscalationRow) {
        let text = match (&row.label, row.confidence, &row.reason) {
            (Some(l), Some(p), _) => format!("L4 {}: `{l}` ({p:.2}), {:.0} ms", row.outcome, row.round_trip_ms),
            (_, _, Some(r)) => format!("L4 {}: {r} ({:.0} ms)", row.outcome, row.round_trip_ms),
            _ => format!("L4 {} ({:.0} ms)", row.outcome, row.round_trip_ms),
        };
        // At the frame's time, so it lines up with the frame that was escalated.
        rec.set_time("clock", Duration::from_nanos(row.origin_ns));
        if let Err(e) =
            rec.log(format!("{}/events", self.name), &rerun::TextLog::new(text).with_level(log_level(row.outcome)))
        {
            tracing::warn!(modality = %self.name, error = %e, "rerun: an escalation was not sent");
        }
    }

    fn flush(&mut self, hub: &Hub, rec: &RecordingStream) {
        if self.cols.rows == 0 {
            return;
        }
        let m = &self.name;
        for (name, (times, values)) in std::mem::take(&mut self.cols.series) {
            let n = values.len();
            let sent =
                rerun::Scalars::new(values).columns_of_unit_batches().map_err(|e| e.to_string()).and_then(|col| {
                    rec.send_columns(format!("{m}/{name}"), [TimeColumn::new_duration_nanos("clock", times)], col)
                        .map_err(|e| e.to_string())
                });
            if let Err(e) = sent {
                tracing::warn!(modality = %m, entity = %name, error = %e, "rerun: dropped {n} rows");
            }
        }
        hub.servers().rerun_rows.fetch_add(self.cols.rows as u64, Ordering::Relaxed);
        self.cols.rows = 0;
    }
}

fn jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
    image::ImageEncoder::write_image(enc, rgb, width, height, image::ExtendedColorType::Rgb8)?;
    Ok(out)
}

/// `frames × bands` (oldest frame first) as an image `frames` wide and `bands` high, time to the
/// right and the lowest band at the bottom.
fn spectrogram_image(frames: u32, bands: u32, data: &[u8]) -> Vec<u8> {
    let (f, b) = (frames as usize, bands as usize);
    let mut img = vec![0u8; f * b];
    for (x, col) in data.chunks_exact(b).take(f).enumerate() {
        for (band, &v) in col.iter().enumerate() {
            img[(b - 1 - band) * f + x] = v;
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spectrogram_is_drawn_with_time_to_the_right_and_low_bands_at_the_bottom() {
        // 2 frames × 3 bands: frame 0 = [1, 2, 3], frame 1 = [4, 5, 6].
        let img = spectrogram_image(2, 3, &[1, 2, 3, 4, 5, 6]);
        // Rows top to bottom: band 2, band 1, band 0.
        assert_eq!(img, [3, 6, 2, 5, 1, 4]);
    }
}
