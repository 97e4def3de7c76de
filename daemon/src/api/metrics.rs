//! Prometheus text exposition of the daemon's counters (`GET /metrics`).

use std::fmt::Write;
use std::sync::atomic::Ordering;

use crate::hub::Hub;

pub fn render(hub: &Hub) -> String {
    let mut out = String::with_capacity(4096);
    let mut family = |name: &str, kind: &str, help: &str, rows: Vec<(String, f64)>| {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        for (labels, v) in rows {
            let _ = writeln!(out, "{name}{labels} {v}");
        }
    };
    let per = |f: &dyn Fn(&crate::hub::Modality) -> f64| -> Vec<(String, f64)> {
        hub.modalities.iter().map(|m| (format!("{{modality=\"{}\"}}", m.name), f(m))).collect()
    };
    let c = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed) as f64;
    family("atid_frames_total", "counter", "Frames enforced by L1 in the loop.", per(&|m| c(&m.counters.frames)));
    family("atid_clamped_frames_total", "counter", "Frames whose proposal L1 clamped.", per(&|m| c(&m.counters.clamped)));
    family("atid_violations_total", "counter", "Frames with a kinematic limit exceeded (e-stop).", per(&|m| c(&m.counters.violations)));
    family(
        "atid_reading_faults_total",
        "counter",
        "Readings rejected (NaN, out of range); the loop held the last good one.",
        per(&|m| c(&m.counters.reading_faults)),
    );
    family("atid_episodes_total", "counter", "Episodes (laps) ended, each one L2 decision.", per(&|m| c(&m.counters.episodes)));
    family("atid_l3_inferences_total", "counter", "L3 inferences in the loop.", per(&|m| c(&m.counters.l3_runs)));
    family("atid_l3_errors_total", "counter", "L3 inferences that failed.", per(&|m| c(&m.counters.l3_errors)));
    family("atid_l3_seconds_sum", "counter", "Total L3 inference time in the loop.", per(&|m| c(&m.counters.l3_micros) / 1e6));
    let routes: Vec<(String, f64)> = hub
        .modalities
        .iter()
        .flat_map(|m| {
            [("local", &m.counters.route_local), ("escalate", &m.counters.route_escalate), ("resample", &m.counters.route_resample)]
                .map(|(r, a)| (format!("{{modality=\"{}\",route=\"{r}\"}}", m.name), c(a)))
        })
        .collect();
    family("atid_route_total", "counter", "Router decisions on L3 frames (§3.4).", routes);
    let l4: Vec<(String, f64)> = hub
        .modalities
        .iter()
        .flat_map(|m| {
            let k = &m.counters;
            [
                ("sent", &k.l4_sent),
                ("merged", &k.l4_merged),
                ("dropped_late_or_stale", &k.l4_dropped),
                ("failed", &k.l4_failed),
                ("infeasible", &k.l4_infeasible),
                ("busy", &k.l4_busy),
            ]
            .map(|(o, a)| (format!("{{modality=\"{}\",outcome=\"{o}\"}}", m.name), c(a)))
        })
        .collect();
    // Each backend's own gauges, one family per name across the modalities that report it.
    struct Family {
        first: ati_runtime::Gauge,
        rows: Vec<(String, f64)>,
    }
    let mut own: Vec<Family> = Vec::new();
    for m in &hub.modalities {
        for g in m.core.gauges().map(|g| g.read()).unwrap_or_default() {
            let row = (format!("{{modality=\"{}\"}}", m.name), g.value);
            match own.iter_mut().find(|f| f.first.name == g.name) {
                Some(f) => f.rows.push(row),
                None => own.push(Family { first: g, rows: vec![row] }),
            }
        }
    }
    for f in own {
        family(&format!("atid_backend_{}", f.first.name), if f.first.counter { "counter" } else { "gauge" }, f.first.help, f.rows);
    }
    family("atid_l4_escalations_total", "counter", "Escalations to L4 by outcome (busy: one was already in flight).", l4);
    if let Some(l4) = &hub.l4 {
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
        .map(|(o, v)| (format!("{{outcome=\"{o}\"}}"), v as f64))
        .to_vec();
        family("atid_l4_calls_total", "counter", "Calls the L4 client made, by outcome (short_circuited: the breaker was open).", rows);
    }
    let quantiles = hub.modalities.iter().filter_map(|m| m.step_quantiles().map(|q| (m, q))).collect::<Vec<_>>();
    let rows = |pick: &dyn Fn(&(crate::hub::StepQuantiles, crate::hub::StepQuantiles)) -> crate::hub::StepQuantiles| -> Vec<(String, f64)> {
        quantiles
            .iter()
            .flat_map(|(m, q)| {
                let q = pick(q);
                [("0.5", q.p50), ("0.99", q.p99), ("1", q.max)].map(|(k, v)| (format!("{{modality=\"{}\",quantile=\"{k}\"}}", m.name), v))
            })
            .collect()
    };
    family("atid_frame_step_seconds", "summary", "Wall time of one loop step (readings to telemetry), over the last 4096 frames.", rows(&|q| q.0));
    family(
        "atid_frame_step_cpu_seconds",
        "summary",
        "The loop thread's CPU time for one step (excludes time off the CPU: waits, host preemption), over the last 4096 frames.",
        rows(&|q| q.1),
    );
    family(
        "atid_deadline_misses_total",
        "counter",
        "Loop steps that ended after their frame's deadline (the next tick's due time; wall clock only).",
        per(&|m| c(&m.counters.deadline_misses)),
    );
    family(
        "atid_frames_l4_outstanding_total",
        "counter",
        "Frames the loop finished while an escalation of the modality was outstanding.",
        per(&|m| c(&m.counters.frames_l4_outstanding)),
    );
    // Every lock the loop thread shares, by what it is shared with. None is shared with L4
    // (daemon/src/escalation.rs).
    let waits: Vec<(&crate::hub::Modality, &str, ati_runtime::Waits)> = hub
        .modalities
        .iter()
        .flat_map(|m| {
            let (t, d) = (&m.core.waits, &m.waits);
            [
                ("control", t.control.read()),
                ("backend", t.backend.read()),
                ("history", d.history.read()),
                ("steps", d.steps.read()),
                ("log", d.log.read()),
                ("record", d.record.read()),
            ]
            .map(|(on, w)| (m.as_ref(), on, w))
        })
        .collect();
    let label = |m: &crate::hub::Modality, on: &str| format!("{{modality=\"{}\",on=\"{on}\"}}", m.name);
    family(
        "atid_loop_waits_total",
        "counter",
        "Times the loop thread waited for a lock another thread held (control: the control plane's decisions and table edits; backend; history and steps: dashboard and /metrics readers; log: a full decision queue).",
        waits.iter().map(|(m, on, w)| (label(m, on), w.count as f64)).collect(),
    );
    family(
        "atid_loop_wait_seconds_total",
        "counter",
        "Time the loop thread spent in those waits.",
        waits.iter().map(|(m, on, w)| (label(m, on), w.nanos as f64 / 1e9)).collect(),
    );
    family(
        "atid_loop_wait_seconds_max",
        "gauge",
        "The longest of those waits.",
        waits.iter().map(|(m, on, w)| (label(m, on), w.max_nanos as f64 / 1e9)).collect(),
    );
    family("atid_rpc_decisions_total", "counter", "Decisions served over the API.", per(&|m| c(&m.counters.rpc_decisions)));
    family("atid_detections_total", "counter", "Discrete L3 detections (keywords spotted).", per(&|m| c(&m.counters.detections)));
    family("atid_skipped_ticks_total", "counter", "Ticks skipped because the loop fell more than 5 periods behind.", per(&|m| c(&m.counters.skipped_ticks)));
    family(
        "atid_input_dropped_total",
        "counter",
        "Input the backend dropped because the loop fell behind its source (audio frames).",
        per(&|m| c(&m.counters.input_dropped)),
    );
    family("atid_backend_errors_total", "counter", "Ticks on which the backend failed (logged, the loop goes on).", per(&|m| c(&m.counters.backend_errors)));
    family("atid_consolidated_contexts", "gauge", "Contexts with a lookup-table entry.", per(&|m| m.rt().l2.bandit.table().consolidated() as f64));
    family("atid_decisions_logged_total", "counter", "Decisions written to the store.", vec![(String::new(), c(&hub.decisions_logged))]);
    family("atid_decisions_pending", "gauge", "Decisions accepted and not yet written to the store.", vec![(String::new(), c(&hub.decisions_pending))]);
    family(
        "atid_store_writable",
        "gauge",
        "1 while decision batches are written, 0 while they fail (held and retried).",
        vec![(String::new(), if hub.store_writable.load(Ordering::Relaxed) { 1.0 } else { 0.0 })],
    );
    family("atid_store_write_errors_total", "counter", "Decision batches the store refused.", vec![(String::new(), c(&hub.store_write_errors))]);
    family(
        "atid_decisions_dropped_total",
        "counter",
        "API decisions not logged because the writer queue was full.",
        vec![(String::new(), c(&hub.decisions_dropped))],
    );
    family("atid_telemetry_dropped_total", "counter", "Telemetry events a slow subscriber missed.", vec![(String::new(), c(&hub.telemetry_dropped))]);
    let r = &hub.grpc_refused;
    family(
        "atid_connections_refused_total",
        "counter",
        "Connections closed before they reached a server (stalled: no HTTP/2 preface within the header timeout; not_http2: another protocol).",
        vec![("{listener=\"grpc\",reason=\"stalled\"}".into(), c(&r.stalled)), ("{listener=\"grpc\",reason=\"not_http2\"}".into(), c(&r.not_http2))],
    );
    family("atid_rerun_rows_total", "counter", "Rows sent to the Rerun sink.", vec![(String::new(), c(&hub.rerun_rows))]);
    family("atid_uptime_seconds", "gauge", "Seconds since start.", vec![(String::new(), hub.started.elapsed().as_secs_f64())]);
    out
}
