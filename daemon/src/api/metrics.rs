//! `GET /metrics`: the daemon's counters, gauges and histograms in Prometheus' text format
//! (0.0.4), written by the `prometheus` crate's encoder from metric families built at scrape
//! time out of the types that own the values (atomics, lock-free histograms), plus `process_*`
//! (procfs) and `atid_build_info`. `promtool check metrics` finds nothing to say (`./dev test`);
//! OpenMetrics when the scraper asks for it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use ati_runtime::histogram::Snapshot;
use prometheus::core::Collector;
use prometheus::proto::{Bucket, LabelPair, Metric, MetricFamily, MetricType};

use crate::hub::{Hub, Modality};

/// The content type of what [`render`] writes.
pub const CONTENT_TYPE: &str = prometheus::TEXT_FORMAT;

/// The commit the binary was built from (`git rev-parse --short=12 HEAD`, else "unknown"), for `atid_build_info`.
pub const COMMIT: &str = env!("ATID_COMMIT");

type Labels = Vec<(&'static str, String)>;

/// The families of one scrape, in order.
#[derive(Default)]
struct Families(Vec<MetricFamily>);

fn metric(labels: Labels) -> Metric {
    let mut m = Metric::default();
    m.set_label(
        labels
            .into_iter()
            .map(|(k, v)| {
                let mut l = LabelPair::default();
                l.set_name(k.to_string());
                l.set_value(v);
                l
            })
            .collect(),
    );
    m
}

impl Families {
    /// A family with no metrics is left out (the encoder refuses one: no RPC called yet).
    fn push(&mut self, name: &str, help: &str, kind: MetricType, metrics: Vec<Metric>) {
        if metrics.is_empty() {
            return;
        }
        let mut f = MetricFamily::default();
        f.set_name(name.to_string());
        f.set_help(help.to_string());
        f.set_field_type(kind);
        f.set_metric(metrics);
        self.0.push(f);
    }

    fn counter(&mut self, name: &str, help: &str, rows: impl IntoIterator<Item = (Labels, f64)>) {
        self.scalars(name, help, MetricType::COUNTER, rows);
    }

    fn gauge(&mut self, name: &str, help: &str, rows: impl IntoIterator<Item = (Labels, f64)>) {
        self.scalars(name, help, MetricType::GAUGE, rows);
    }

    fn scalars(&mut self, name: &str, help: &str, kind: MetricType, rows: impl IntoIterator<Item = (Labels, f64)>) {
        let ms = rows
            .into_iter()
            .map(|(l, v)| {
                let mut m = metric(l);
                if kind == MetricType::COUNTER {
                    let mut c = prometheus::proto::Counter::default();
                    c.set_value(v);
                    m.set_counter(c);
                } else {
                    let mut g = prometheus::proto::Gauge::default();
                    g.set_value(v);
                    m.set_gauge(g);
                }
                m
            })
            .collect();
        self.push(name, help, kind, ms);
    }

    fn histogram(&mut self, name: &str, help: &str, rows: impl IntoIterator<Item = (Labels, Snapshot)>) {
        let ms = rows
            .into_iter()
            .map(|(l, s)| {
                let mut m = metric(l);
                let mut h = prometheus::proto::Histogram::default();
                h.set_sample_count(s.count);
                h.set_sample_sum(s.sum_seconds);
                h.set_bucket(
                    s.bounds
                        .iter()
                        .zip(&s.cumulative)
                        .map(|(b, c)| {
                            let mut k = Bucket::default();
                            k.set_upper_bound(*b);
                            k.set_cumulative_count(*c);
                            k
                        })
                        .collect(),
                );
                m.set_histogram(h);
                m
            })
            .collect();
        self.push(name, help, MetricType::HISTOGRAM, ms);
    }
}

fn c(a: &AtomicU64) -> f64 {
    a.load(Ordering::Relaxed) as f64
}

fn modality(m: &Modality) -> Labels {
    vec![("modality", m.name.clone())]
}

fn with(m: &Modality, k: &'static str, v: &str) -> Labels {
    vec![("modality", m.name.clone()), (k, v.to_string())]
}

/// One row per modality and value of `key`: the counters `pick` names, each with its value.
fn by<const N: usize>(
    ms: &[Arc<Modality>],
    key: &'static str,
    pick: fn(&Modality) -> [(&'static str, &AtomicU64); N],
) -> Vec<(Labels, f64)> {
    ms.iter().flat_map(|m| pick(m).map(|(v, a)| (with(m, key, v), c(a)))).collect()
}

/// The exposition a scraper asked for (`Accept`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Prometheus' text format 0.0.4 (the default).
    Text,
    /// OpenMetrics 1.0 text.
    OpenMetrics,
}

impl Format {
    /// OpenMetrics when the `Accept` header names it, else the text format.
    pub fn negotiate(accept: Option<&str>) -> Format {
        if accept.is_some_and(|a| a.contains("application/openmetrics-text")) {
            Format::OpenMetrics
        } else {
            Format::Text
        }
    }

    pub fn content_type(self) -> &'static str {
        match self {
            Format::Text => CONTENT_TYPE,
            Format::OpenMetrics => "application/openmetrics-text; version=1.0.0; charset=utf-8",
        }
    }
}

/// `/metrics` in `format`. Both are the `prometheus` crate's encoding of the same families; for
/// OpenMetrics a counter family is named without its `_total` (its samples keep it) and the
/// exposition ends with `# EOF`, the two places where the formats differ for these families.
pub fn render(hub: &Hub, format: Format) -> String {
    let families = families(hub);
    let encoder = prometheus::TextEncoder::new();
    let mut out = String::with_capacity(16 * 1024);
    for f in &families {
        let mut one = String::new();
        if let Err(e) = encoder.encode_utf8(std::slice::from_ref(f), &mut one) {
            // Only a family without metrics: a bug of this module.
            tracing::error!(error = %e, family = f.name(), "/metrics: encoding failed");
            continue;
        }
        match (format, f.get_field_type(), f.name().strip_suffix("_total")) {
            (Format::OpenMetrics, MetricType::COUNTER, Some(base)) => {
                let name = f.name();
                out.push_str(&one.replacen(&format!("# HELP {name} "), &format!("# HELP {base} "), 1).replacen(
                    &format!("# TYPE {name} "),
                    &format!("# TYPE {base} "),
                    1,
                ));
            }
            _ => out.push_str(&one),
        }
    }
    if format == Format::OpenMetrics {
        out.push_str("# EOF\n");
    }
    out
}

fn families(hub: &Hub) -> Vec<MetricFamily> {
    let mut f = Families::default();
    let ms = hub.modalities();
    let per =
        |pick: &dyn Fn(&Modality) -> f64| -> Vec<(Labels, f64)> { ms.iter().map(|m| (modality(m), pick(m))).collect() };
    let one = |v: f64| vec![(Labels::new(), v)];

    f.gauge(
        "atid_build_info",
        "The running binary: its version and the commit it was built from; always 1.",
        [(vec![("version", env!("CARGO_PKG_VERSION").to_string()), ("commit", COMMIT.to_string())], 1.0)],
    );
    f.counter("atid_frames_total", "Frames enforced by L1 in the loop.", per(&|m| c(&m.counters.frames)));
    f.counter("atid_clamped_frames_total", "Frames whose proposal L1 clamped.", per(&|m| c(&m.counters.clamped)));
    f.counter(
        "atid_violations_total",
        "Frames with a kinematic limit exceeded (e-stop).",
        per(&|m| c(&m.counters.violations)),
    );
    f.counter(
        "atid_reading_faults_total",
        "Readings rejected (NaN, out of range); the loop held the last good one.",
        per(&|m| c(&m.counters.reading_faults)),
    );
    f.counter("atid_episodes_total", "Episodes (laps) ended, each one L2 decision.", per(&|m| c(&m.counters.episodes)));
    f.counter("atid_l3_inferences_total", "L3 inferences in the loop.", per(&|m| c(&m.counters.l3_runs)));
    f.counter("atid_l3_errors_total", "L3 inferences that failed.", per(&|m| c(&m.counters.l3_errors)));
    f.counter(
        "atid_route_total",
        "Router decisions on L3 frames (section 3.4).",
        by(ms, "route", |m| {
            let k = &m.counters;
            [("local", &k.route_local), ("escalate", &k.route_escalate), ("resample", &k.route_resample)]
        }),
    );
    f.counter(
        "atid_l4_escalations_total",
        "Escalations to L4 by outcome (busy: one was already in flight).",
        by(ms, "outcome", |m| {
            let k = &m.escalation.counters;
            [
                ("sent", &k.sent),
                ("merged", &k.merged),
                ("dropped_late_or_stale", &k.dropped),
                ("failed", &k.failed),
                ("infeasible", &k.infeasible),
                ("busy", &k.busy),
            ]
        }),
    );
    if let Some(l4) = hub.l4() {
        let st = l4.stats();
        let rows = [
            ("calls", st.calls),
            ("answers", st.answers),
            ("timeouts", st.timeouts),
            ("unavailable", st.unavailable),
            ("malformed", st.malformed),
            ("refused", st.refused),
            ("short_circuited", st.short_circuited),
        ]
        .map(|(o, v)| (vec![("outcome", o.to_string())], v as f64));
        f.counter(
            "atid_l4_calls_total",
            "Calls the L4 client made, by outcome (short_circuited: the breaker was open).",
            rows,
        );
    }
    // Each backend's own gauges and histograms, one family per name across the modalities that
    // report it.
    let mut own: Vec<(ati_runtime::Gauge, Vec<(Labels, f64)>)> = Vec::new();
    let mut own_h: Vec<(ati_runtime::NamedHistogram, Vec<(Labels, Snapshot)>)> = Vec::new();
    for m in ms {
        let Some(g) = m.runtime.gauges() else { continue };
        for v in g.read() {
            let row = (modality(m), v.value);
            match own.iter_mut().find(|(first, _)| first.name == v.name) {
                Some((_, rows)) => rows.push(row),
                None => own.push((v, vec![row])),
            }
        }
        for h in g.histograms() {
            let row = (modality(m), h.snapshot.clone());
            match own_h.iter_mut().find(|(first, _)| first.name == h.name) {
                Some((_, rows)) => rows.push(row),
                None => own_h.push((h, vec![row])),
            }
        }
    }
    for (first, rows) in own {
        let name = format!("atid_backend_{}", first.name);
        if first.counter { f.counter(&name, first.help, rows) } else { f.gauge(&name, first.help, rows) }
    }
    for (first, rows) in own_h {
        f.histogram(&format!("atid_backend_{}", first.name), first.help, rows);
    }
    f.histogram(
        "atid_frame_step_seconds",
        "Wall time of one loop step (readings to telemetry); 0.01 and 0.0334 are the audio and camera frame periods.",
        ms.iter().map(|m| (modality(m), m.times().wall.snapshot())),
    );
    f.histogram(
        "atid_frame_step_cpu_seconds",
        "The loop thread's CPU time for one step (excludes time off the CPU: waits, host preemption).",
        ms.iter().map(|m| (modality(m), m.times().cpu.snapshot())),
    );
    f.histogram(
        "atid_l3_inference_seconds",
        "One L3 inference in the loop (preprocessing and the model).",
        ms.iter().map(|m| (modality(m), m.times().l3.snapshot())),
    );
    f.histogram(
        "atid_rpc_seconds",
        "One gRPC call, to its response's headers (a unary call whole; a stream's start), by method.",
        hub.servers().rpc_times.snapshots().into_iter().map(|(method, s)| (vec![("method", method)], s)),
    );
    f.counter(
        "atid_deadline_misses_total",
        "Loop steps that ended after their frame's deadline (the next tick's due time; wall clock only).",
        per(&|m| c(&m.counters.deadline_misses)),
    );
    f.counter(
        "atid_frames_l4_outstanding_total",
        "Frames the loop finished while an escalation of the modality was outstanding.",
        per(&|m| c(&m.counters.frames_l4_outstanding)),
    );
    // Every lock the loop thread shares, by what it is shared with. None is shared with L4
    // (daemon/src/escalation.rs).
    let waits: Vec<(&Modality, &str, ati_runtime::Waits)> = ms
        .iter()
        .flat_map(|m| {
            let (t, d) = (&m.runtime.waits, &m.waits);
            [
                ("control", t.control.read()),
                ("backend", t.backend.read()),
                ("history", d.history.read()),
                ("log", d.log.read()),
                ("record", d.record.read()),
                ("live", d.live.read()),
            ]
            .map(|(on, w)| (m.as_ref(), on, w))
        })
        .collect();
    f.counter(
        "atid_loop_waits_total",
        "Times the loop thread waited for a lock another thread held (control: the control plane's decisions and \
            table edits; backend; history and live: dashboard and /metrics readers; log: a full decision queue; \
            record: a full recording queue).",
        waits.iter().map(|(m, on, w)| (with(m, "on", on), w.count as f64)),
    );
    f.counter(
        "atid_loop_wait_seconds_total",
        "Time the loop thread spent in those waits.",
        waits.iter().map(|(m, on, w)| (with(m, "on", on), w.nanos as f64 / 1e9)),
    );
    f.gauge(
        "atid_loop_wait_seconds_max",
        "The longest of those waits.",
        waits.iter().map(|(m, on, w)| (with(m, "on", on), w.max_nanos as f64 / 1e9)),
    );
    f.gauge(
        "atid_modality_serving",
        "1 while the modality serves (its link up, its readings fresh, L3 not failing), else 0; gRPC health's \
            ati.MODALITY.",
        per(&|m| f64::from(u8::from(m.health().is_none()))),
    );
    f.counter(
        "atid_health_transitions_total",
        "Times the modality's health changed, by the state it changed to.",
        by(ms, "to", |m| {
            let k = &m.counters;
            [("serving", &k.health_to_serving), ("not_serving", &k.health_to_not_serving)]
        }),
    );
    f.counter("atid_rpc_decisions_total", "Decisions served over the API.", per(&|m| c(&m.counters.rpc_decisions)));
    f.counter(
        "atid_detections_total",
        "Discrete L3 detections (keywords spotted).",
        per(&|m| c(&m.counters.detections)),
    );
    f.counter(
        "atid_skipped_ticks_total",
        "Ticks skipped because the loop fell more than 5 periods behind.",
        per(&|m| c(&m.counters.skipped_ticks)),
    );
    f.counter(
        "atid_input_dropped_total",
        "Input the backend dropped because the loop fell behind its source (audio frames).",
        per(&|m| c(&m.counters.input_dropped)),
    );
    f.counter(
        "atid_backend_errors_total",
        "Ticks on which the backend failed (logged, the loop goes on).",
        per(&|m| c(&m.counters.backend_errors)),
    );
    f.gauge(
        "atid_consolidated_contexts",
        "Contexts with a lookup-table entry.",
        per(&|m| m.episode_loop().l2.bandit.table().consolidated() as f64),
    );
    let log = hub.decisions().stats();
    f.counter("atid_decisions_logged_total", "Decisions written to the store.", one(log.logged as f64));
    f.gauge("atid_decisions_pending", "Decisions accepted and not yet written to the store.", one(log.pending as f64));
    f.gauge(
        "atid_store_writable",
        "1 while decision batches are written, 0 while they fail (held and retried).",
        one(if log.writable { 1.0 } else { 0.0 }),
    );
    f.counter("atid_store_write_errors_total", "Decision batches the store refused.", one(log.write_errors as f64));
    f.counter(
        "atid_decisions_dropped_total",
        "API decisions not logged because the writer queue was full.",
        one(log.dropped as f64),
    );
    f.counter(
        "atid_telemetry_dropped_total",
        "Telemetry events a slow subscriber missed.",
        one(c(&hub.servers().telemetry_dropped)),
    );
    let r = &hub.servers().grpc_refused;
    f.counter(
        "atid_connections_refused_total",
        "Connections closed before they reached a server (stalled: no HTTP/2 preface within the header timeout; \
            not_http2: another protocol; tls: a failed TLS handshake).",
        [("stalled", &r.stalled), ("not_http2", &r.not_http2), ("tls", &r.tls)]
            .map(|(why, a)| (vec![("listener", "grpc".to_string()), ("reason", why.to_string())], c(a))),
    );
    f.counter("atid_rerun_rows_total", "Rows sent to the Rerun sink.", one(c(&hub.servers().rerun_rows)));
    f.gauge("atid_uptime_seconds", "Seconds since start.", one(hub.uptime().as_secs_f64()));
    // The process's CPU time to the nanosecond (the process collector's counts whole seconds).
    f.counter(
        "process_cpu_seconds_total",
        "Total user and system CPU time spent in seconds.",
        one(crate::timing::process_cpu().as_secs_f64()),
    );
    let mut families = f.0;
    // Resident memory, open and maximum descriptors, threads, start time (Linux procfs).
    families.extend(
        prometheus::process_collector::ProcessCollector::for_self()
            .collect()
            .into_iter()
            .filter(|m| m.name() != "process_cpu_seconds_total"),
    );
    families
}
