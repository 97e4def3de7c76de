//! `atid serve --record DIR`: what a run consumed and decided, so that it can be replayed
//! (`atid replay`, [`crate::replay`]).
//!
//! ```text
//! DIR/manifest.json        what is in the folder: modalities, files, how each is replayed
//! DIR/config.toml          the configuration in force (device paths → DIR/devices/)
//! DIR/devices/NAME.toml    each modality's device spec, as loaded
//! DIR/start.db             the store as the run began (its L2 tables and statistics)
//! DIR/NAME.atirec          a modality's raw inputs, tick by tick (ati-record's format)
//! DIR/NAME.trace.jsonl     a modality's decisions, one JSON line per decided tick and per episode
//! ```
//!
//! The loop thread hands each tick's raw input and trace line to the modality's writer thread
//! through a bounded queue; when the queue is full the loop waits (counted as
//! `atid_loop_waits_total{on="record"}`) rather than drop a tick, because a recording with a hole
//! would not replay.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

use ati_record::{Header, RecordError, Writer};
use ati_runtime::episode::DecisionRow;
use ati_runtime::{RawTick, Replayable, WaitCounter};
use serde::{Deserialize, Serialize};
use tracing::{info, warn};

use crate::config::Config;
use crate::event::Event;
use crate::store::Store;

/// The manifest's file name and format version.
pub const MANIFEST: &str = "manifest.json";
pub const FORMAT: u32 = 1;

/// `DIR/manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    pub atid_version: String,
    /// Whether the run was on the simulated clock.
    pub sim_time: bool,
    pub modalities: Vec<Recorded>,
    /// Modalities whose backend cannot be recorded (a replay runs them as configured).
    pub not_recorded: Vec<String>,
}

/// One recorded modality.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recorded {
    pub name: String,
    /// Its raw inputs (absent when only decisions were traced, as in a replay's output).
    pub inputs: Option<String>,
    pub trace: String,
    pub source_kind: String,
    pub replay_kind: String,
    /// Keys of the recorded source that its replay keeps (the L3 model, the filter).
    pub keep: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("recording folder {path}: {source}")]
    Folder { path: String, source: std::io::Error },
    #[error("{path}: {source}")]
    Write { path: String, source: std::io::Error },
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("recording: {0}")]
    Config(String),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error("recording writer for `{0}` panicked")]
    Panicked(String),
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), RecordingError> {
    std::fs::write(path, bytes).map_err(|source| RecordingError::Write { path: path.display().to_string(), source })
}

enum Item {
    Tick(RawTick),
    Trace(String),
    /// The loops have stopped: close the files.
    End,
}

/// A modality's feed to its writer thread (the loop thread holds it while recording).
pub struct Tap {
    tx: SyncSender<Item>,
}

/// The writer threads of one recording.
pub struct Recording {
    dir: PathBuf,
    writers: Vec<(String, JoinHandle<Result<Written, RecordingError>>)>,
    /// Each writer's queue, to close it at the end.
    ends: Vec<SyncSender<Item>>,
}

/// What one writer wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    pub modality: String,
    pub ticks: u64,
    pub bytes: u64,
    pub trace_lines: u64,
}

/// Starts recording `modalities` into `dir` (created; files in it are replaced). With `inputs`
/// false only the decisions are traced (a replay's output). Returns the recording and, in the
/// order of `modalities`, each one's tap (`None`: its backend cannot be recorded).
pub async fn start(
    dir: &Path,
    cfg: &Config,
    store: &Store,
    modalities: &[&ati_runtime::Modality],
    sim_time: bool,
    inputs: bool,
) -> Result<(Recording, Vec<Option<Tap>>), RecordingError> {
    std::fs::create_dir_all(dir.join("devices"))
        .map_err(|source| RecordingError::Folder { path: dir.display().to_string(), source })?;
    let mut manifest = Manifest {
        format: FORMAT,
        atid_version: env!("CARGO_PKG_VERSION").into(),
        sim_time,
        modalities: Vec::new(),
        not_recorded: Vec::new(),
    };
    let mut cfg = cfg.clone();
    // The bearer token is the operator's secret: a recording is meant to be shared.
    cfg.server.token = String::new();
    for mc in &mut cfg.modalities {
        let src = device_source(&mc.device)?;
        let rel = format!("devices/{}.toml", mc.name);
        write_file(&dir.join(&rel), src.as_bytes())?;
        mc.device = rel;
    }
    let text = toml::to_string(&cfg).map_err(|e| RecordingError::Config(e.to_string()))?;
    write_file(
        &dir.join("config.toml"),
        format!("# The configuration `atid serve --record` ran with.\n{text}").as_bytes(),
    )?;
    let snapshot = dir.join("start.db");
    if inputs {
        let _ = std::fs::remove_file(&snapshot);
        store.snapshot(&snapshot).await?;
    }
    let (mut writers, mut ends, mut taps) = (Vec::new(), Vec::new(), Vec::new());
    for m in modalities {
        let replay = if inputs { m.record() } else { Some(Replayable { kind: "", keep: &[] }) };
        let Some(replay) = replay else {
            warn!(modality = %m.name, backend = m.caps.kind, "this backend cannot be recorded; a replay runs it \
                as configured");
            manifest.not_recorded.push(m.name.clone());
            taps.push(None);
            continue;
        };
        let header = {
            let control = m.control();
            let env = control.reflex.envelope();
            Header {
                modality: m.name.clone(),
                source_kind: m.caps.kind.into(),
                replay_kind: replay.kind.into(),
                period: m.caps.period,
                ticks_per_episode: m.caps.ticks_per_episode,
                signals: env.signals().iter().map(|s| s.name.clone()).collect(),
                knobs: env.knobs().iter().map(|k| k.name.clone()).collect(),
                atid_version: env!("CARGO_PKG_VERSION").into(),
            }
        };
        let inputs_file = inputs.then(|| format!("{}.atirec", m.name));
        let trace_file = format!("{}.trace.jsonl", m.name);
        let writer = match &inputs_file {
            Some(f) => Some(Writer::create(&dir.join(f), &header)?),
            None => None,
        };
        let trace_path = dir.join(&trace_file);
        let trace = std::fs::File::create(&trace_path)
            .map_err(|source| RecordingError::Write { path: trace_path.display().to_string(), source })?;
        manifest.modalities.push(Recorded {
            name: m.name.clone(),
            inputs: inputs_file,
            trace: trace_file,
            source_kind: header.source_kind.clone(),
            replay_kind: header.replay_kind.clone(),
            keep: replay.keep.iter().map(|k| k.to_string()).collect(),
        });
        // About 4 s of camera frames at 10 measured frames per second.
        let (tx, rx) = sync_channel(256);
        let name = m.name.clone();
        let t = std::thread::Builder::new()
            .name(format!("atid-record-{name}"))
            .spawn(move || write_loop(&name, rx, writer, trace, trace_path))
            .map_err(|source| RecordingError::Folder { path: dir.display().to_string(), source })?;
        ends.push(tx.clone());
        taps.push(Some(Tap { tx }));
        writers.push((m.name.clone(), t));
    }
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| RecordingError::Config(e.to_string()))?;
    write_file(&dir.join(MANIFEST), json.as_bytes())?;
    info!(dir = %dir.display(), modalities = writers.len(), inputs, "recording");
    Ok((Recording { dir: dir.to_path_buf(), writers, ends }, taps))
}

/// The text of a device spec as the config names it.
fn device_source(device: &str) -> Result<String, RecordingError> {
    match device.strip_prefix("embedded:") {
        Some(name) => ati_core::devices::ALL
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| s.to_string())
            .ok_or_else(|| RecordingError::Config(format!("no embedded device `{name}`"))),
        None => {
            std::fs::read_to_string(device).map_err(|source| RecordingError::Write { path: device.to_string(), source })
        }
    }
}

/// A writer thread: on an error (a full disk) it says so at once and ends, so that the loop's
/// sends find the queue closed instead of full; `serve` then exits with the error at its stop.
fn write_loop(
    name: &str,
    rx: Receiver<Item>,
    writer: Option<Writer>,
    trace: std::fs::File,
    trace_path: PathBuf,
) -> Result<Written, RecordingError> {
    let r = write_all(name, rx, writer, trace, trace_path);
    if let Err(e) = &r {
        tracing::error!(modality = %name, error = %e, "the recording failed; the loop goes on unrecorded");
    }
    r
}

fn write_all(
    name: &str,
    rx: Receiver<Item>,
    mut writer: Option<Writer>,
    trace: std::fs::File,
    trace_path: PathBuf,
) -> Result<Written, RecordingError> {
    use std::io::Write as _;
    let mut out = std::io::BufWriter::new(trace);
    let mut w = Written { modality: name.to_string(), ticks: 0, bytes: 0, trace_lines: 0 };
    let terr = |source| RecordingError::Write { path: trace_path.display().to_string(), source };
    // Ends at `End` (sent by `Recording::finish`) or when every sender is gone.
    while let Ok(item) = rx.recv() {
        match item {
            Item::End => break,
            Item::Tick(t) => {
                if let Some(wr) = writer.as_mut() {
                    wr.write(&t)?;
                    w.ticks += 1;
                }
            }
            Item::Trace(line) => {
                out.write_all(line.as_bytes()).map_err(terr)?;
                out.write_all(b"\n").map_err(terr)?;
                w.trace_lines += 1;
            }
        }
    }
    out.flush().map_err(terr)?;
    out.get_ref().sync_all().map_err(terr)?;
    if let Some(wr) = writer {
        w.bytes = wr.finish()?;
    }
    Ok(w)
}

impl Recording {
    /// Closes the recording once the loops have stopped: every writer drains its queue and
    /// closes its files.
    pub fn finish(self) -> Result<Vec<Written>, RecordingError> {
        for end in &self.ends {
            let _ = end.send(Item::End);
        }
        let mut out = Vec::new();
        for (name, t) in self.writers {
            out.push(t.join().map_err(|_| RecordingError::Panicked(name))??);
        }
        info!(dir = %self.dir.display(), ticks = out.iter().map(|w| w.ticks).sum::<u64>(), "recording closed");
        Ok(out)
    }
}

/// What the loop thread hands a recorded modality's writer, one call per purpose. A full queue
/// makes the loop wait (a recording with a hole would not replay); the wait is counted in `waits`.
impl Tap {
    /// The episode that ended at `tick`, as a trace line.
    pub fn episode_end(&self, tick: u64, row: &DecisionRow, waits: &WaitCounter) {
        let line = serde_json::json!({
            "episode_end": tick, "context": row.context, "arm": row.arm, "propensity": row.propensity,
            "reward": row.reward, "setting": row.setting, "clamped": row.clamped,
        });
        self.send(Item::Trace(line.to_string()), waits);
    }

    /// The tick's raw input, what a replay feeds back.
    pub fn raw(&self, raw: RawTick, waits: &WaitCounter) {
        self.send(Item::Tick(raw), waits);
    }

    /// A decided tick, as a trace line ([`trace_line`]).
    pub fn decision(&self, e: &Event, waits: &WaitCounter) {
        self.send(Item::Trace(trace_line(e)), waits);
    }

    fn send(&self, item: Item, waits: &WaitCounter) {
        match self.tx.try_send(item) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(item)) => {
                let w = Instant::now();
                let _ = self.tx.send(item);
                waits.add(w.elapsed().as_nanos() as u64);
            }
        }
    }
}

/// One decided tick as a trace line: what the loop decided and what L3 said.
pub fn trace_line(e: &Event) -> String {
    let route = e.route.as_ref().map(|(r, _)| format!("{r:?}").to_lowercase());
    serde_json::json!({
        "tick": e.frame,
        "at_ns": e.at.0,
        "readings": e.readings,
        "setting": e.view.knobs().iter().map(|k| k.value).collect::<Vec<_>>(),
        "clamped": e.view.clamped(),
        "context": e.context,
        "arm": e.arm,
        "l3": e.l3.as_ref().map(|a| serde_json::json!({ "label": a.label, "confidence": a.confidence })),
        "detections": e.detections.iter().map(|d| d.label.clone()).collect::<Vec<_>>(),
        "route": route,
    })
    .to_string()
}
