//! The loop's hand-off to L4 (§3.4–3.5): the loop thread asks, a task on the runtime sends the
//! request and merges the answer, and the answer comes back on a channel that the loop drains
//! without waiting.
//!
//! What the loop thread does with anything L4 also touches — and nothing else:
//! - `l4_inflight.swap` (an atomic flag: one escalation per modality at a time);
//! - `UnboundedSender::send` of the job to the dispatcher (lock-free: an atomic block list and
//!   an atomic waker);
//! - `UnboundedReceiver::try_recv` of the merged advice (lock-free, never blocks).
//!
//! It takes no lock, waits on no channel and spawns no task (spawning from outside the runtime
//! takes the runtime's injection-queue lock, which wake-ups of the L4 tasks also take). The loop's
//! waits on L4 are therefore zero by construction; the waits it does make, on locks it shares
//! with the control plane, are counted where they happen (`ati_runtime::waits`,
//! `atid_loop_waits_total` in `/metrics`).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use ati_core::escalation::{Budget, Dropped, EscalationRequest, Payload};
use ati_core::{Clock, Timestamp};
use ati_l4::Escalator;
use ati_l4::escalate::NoAdvice;
use tokio::sync::mpsc;

use crate::config::EscalationConfig;
use crate::hub::{EscalationRow, Hub, Modality};

/// One escalation for the dispatcher.
pub struct Job {
    modality: Arc<Modality>,
    request: EscalationRequest,
}

fn ms(v: f64) -> Duration {
    Duration::from_secs_f64(v.max(0.0) / 1e3)
}

/// Asks for one escalation (called by the loop thread; never waits). At most one is in flight per
/// modality: while one is, this counts `busy` and returns.
pub fn submit(hub: &Hub, m: &Arc<Modality>, payload: Payload, now: Timestamp, scene: u64) {
    let Some(jobs) = &hub.l4_jobs else { return };
    let c = &m.counters;
    if m.l4_inflight.swap(true, Ordering::AcqRel) {
        c.l4_busy.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let e = &hub.escalation;
    let request = EscalationRequest {
        id: now.0,
        origin: now,
        scene,
        payload,
        budget: Budget { deadline: now.after(ms(e.deadline_ms)), max_bytes: 0 },
        ttl: ms(e.ttl_ms),
    };
    c.l4_sent.fetch_add(1, Ordering::Relaxed);
    if jobs.send(Job { modality: m.clone(), request }).is_err() {
        // The dispatcher is gone (shutdown): nothing is in flight.
        c.l4_failed.fetch_add(1, Ordering::Relaxed);
        m.l4_inflight.store(false, Ordering::Release);
    }
}

/// The dispatcher, on the runtime: one task per job. An answer is merged only if it is within its
/// TTL, before the deadline and about the same scene (`ati_l4::escalate::escalate`). Ends when the
/// hub (the queue's sender) is dropped.
pub async fn dispatch(
    l4: Arc<dyn Escalator>,
    clock: Arc<dyn Clock>,
    e: EscalationConfig,
    mut jobs: mpsc::UnboundedReceiver<Job>,
) {
    let (rtt, inference) = (ms(e.rtt_ms), ms(e.l4_inference_ms));
    while let Some(Job { modality: m, request }) = jobs.recv().await {
        let (l4, clock) = (l4.clone(), clock.clone());
        tokio::spawn(async move {
            let scene_now = || m.scene.load(Ordering::Relaxed);
            let started = std::time::Instant::now();
            let r = ati_l4::escalate::escalate(l4.as_ref(), clock.as_ref(), &request, rtt, inference, scene_now).await;
            let c = &m.counters;
            let mut row = EscalationRow {
                origin_ns: request.origin.0,
                scene: request.scene,
                outcome: "merged",
                round_trip_ms: started.elapsed().as_secs_f64() * 1e3,
                label: None,
                confidence: None,
                reason: None,
            };
            match r {
                Ok(a) => {
                    c.l4_merged.fetch_add(1, Ordering::Relaxed);
                    (row.label, row.confidence) = (Some(a.label.clone()), Some(a.confidence));
                    // The loop thread holds the receiver for the whole run; if it has ended, the
                    // answer has no one to go to.
                    let _ = m.advice_tx.send(a);
                }
                Err(NoAdvice::Dropped(d)) => {
                    c.l4_dropped.fetch_add(1, Ordering::Relaxed);
                    row.outcome =
                        if matches!(d, Dropped::Late { .. } | Dropped::PastDeadline) { "late" } else { "dropped" };
                    row.reason = Some(d.to_string());
                }
                Err(NoAdvice::Infeasible) => {
                    c.l4_infeasible.fetch_add(1, Ordering::Relaxed);
                    row.outcome = "infeasible";
                    row.reason = Some(NoAdvice::Infeasible.to_string());
                }
                Err(e) => {
                    c.l4_failed.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(modality = %m.name, error = %e, "L4 gave no advice");
                    row.outcome = "failed";
                    row.reason = Some(e.to_string());
                }
            }
            m.record_escalation(row);
            m.l4_inflight.store(false, Ordering::Release);
        });
    }
}
