//! Streams telemetry to Rerun: per modality, QV metrics, the enforced setting, L3 confidence and
//! L2/router decisions as scalar columns on the `clock` timeline (the injected clock), sent with
//! `send_columns` in batches so logging costs the loop nothing but a channel send.
//!
//! Entities: `/{modality}/qv/{metric}`, `/{modality}/setting/{knob}`, `/{modality}/l3/confidence`,
//! `/{modality}/l2/arm`, `/{modality}/l2/context`, `/{modality}/router/escalate`, `/{modality}/l4/confidence`.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use ati_core::router::frame::Route;
use rerun::{RecordingStream, RecordingStreamBuilder, TimeColumn};
use tokio::sync::broadcast::error::TryRecvError;
use tokio::sync::watch;

use crate::hub::{Event, Hub};

#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    #[error("--rerun `{0}`: expected save=FILE.rrd or connect=rerun+http://HOST:PORT/proxy")]
    Spec(String),
    #[error("rerun: {0}")]
    Stream(String),
}

/// Opens the recording named by `spec`.
pub fn open(spec: &str) -> Result<RecordingStream, RerunError> {
    let b = RecordingStreamBuilder::new("ati");
    if let Some(path) = spec.strip_prefix("save=") {
        b.save(path).map_err(|e| RerunError::Stream(e.to_string()))
    } else if let Some(url) = spec.strip_prefix("connect=") {
        b.connect_grpc_opts(url).map_err(|e| RerunError::Stream(e.to_string()))
    } else {
        Err(RerunError::Spec(spec.to_string()))
    }
}

/// Column buffers of one modality.
#[derive(Default)]
struct Columns {
    times: Vec<i64>,
    /// entity suffix → (row index, value): a metric may be absent on some rows.
    series: BTreeMap<String, (Vec<i64>, Vec<f64>)>,
}

impl Columns {
    fn push(&mut self, t: i64, name: &str, v: f64) {
        let e = self.series.entry(name.to_string()).or_default();
        e.0.push(t);
        e.1.push(v);
    }
}

const FLUSH_EVERY: Duration = Duration::from_millis(250);
const MAX_ROWS: usize = 512;

const POLL: Duration = Duration::from_millis(50);

/// Runs until `stop` turns true, then drains what the loop published, flushes and closes.
pub async fn run(hub: Arc<Hub>, rec: RecordingStream, mut stop: watch::Receiver<bool>) {
    let mut subs: Vec<_> = hub.modalities.iter().map(|m| m.events.subscribe()).collect();
    let names: Vec<Vec<String>> = hub.modalities.iter().map(|m| m.rt().reflex.envelope().knobs().iter().map(|k| k.name.clone()).collect()).collect();
    let mut cols: Vec<Columns> = hub.modalities.iter().map(|_| Columns::default()).collect();
    let mut poll = tokio::time::interval(POLL);
    let mut last_flush = tokio::time::Instant::now();
    loop {
        let stopping = tokio::select! {
            _ = poll.tick() => false,
            _ = stop.changed() => true,
        };
        for (i, sub) in subs.iter_mut().enumerate() {
            loop {
                match sub.try_recv() {
                    Ok(e) => add(&mut cols[i], &names[i], &e),
                    Err(TryRecvError::Lagged(n)) => {
                        hub.telemetry_dropped.fetch_add(n, Ordering::Relaxed);
                    }
                    Err(TryRecvError::Empty | TryRecvError::Closed) => break,
                }
                if cols[i].times.len() >= MAX_ROWS {
                    flush(&hub, &rec, i, &mut cols[i]);
                }
            }
        }
        if stopping || last_flush.elapsed() >= FLUSH_EVERY {
            for (i, c) in cols.iter_mut().enumerate() {
                flush(&hub, &rec, i, c);
            }
            last_flush = tokio::time::Instant::now();
        }
        if stopping {
            break;
        }
    }
    let _ = tokio::task::spawn_blocking(move || rec.flush_blocking()).await;
}

fn add(c: &mut Columns, knobs: &[String], e: &Event) {
    let t = e.at.0 as i64;
    c.times.push(t);
    for ((_, v), n) in e.setting.iter().zip(knobs) {
        c.push(t, &format!("setting/{n}"), *v);
    }
    c.push(t, "l2/arm", f64::from(e.arm));
    c.push(t, "l2/context", f64::from(e.context));
    if let Some(q) = &e.qv {
        for (m, v) in q.iter() {
            c.push(t, &format!("qv/{}", m.name()), v);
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
}

fn flush(hub: &Hub, rec: &RecordingStream, i: usize, c: &mut Columns) {
    if c.times.is_empty() {
        return;
    }
    let m = &hub.modalities[i].name;
    let rows = c.times.len();
    for (name, (times, values)) in std::mem::take(&mut c.series) {
        let n = values.len();
        let col = rerun::Scalars::new(values).columns_of_unit_batches();
        let sent = col
            .map_err(|e| e.to_string())
            .and_then(|col| rec.send_columns(format!("{m}/{name}"), [TimeColumn::new_duration_nanos("clock", times)], col).map_err(|e| e.to_string()));
        if let Err(e) = sent {
            tracing::warn!(modality = %m, entity = %name, error = %e, "rerun: dropped {n} rows");
        }
    }
    c.times.clear();
    hub.rerun_rows.fetch_add(rows as u64, Ordering::Relaxed);
}
