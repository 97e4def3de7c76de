//! The loop's hand-off to L4 (§3.4–3.5): the loop thread asks, a task on the runtime sends the
//! request and merges the answer, and the answer comes back on a channel that the loop drains
//! without waiting.
//!
//! What the loop thread does with anything L4 also touches — and nothing else:
//! - the [`Lane`]'s in-flight flag (an atomic swap: one escalation per modality at a time);
//! - `UnboundedSender::send` of the job to the dispatcher (lock-free: an atomic block list and
//!   an atomic waker);
//! - `UnboundedReceiver::try_recv` of the merged advice (lock-free, never blocks).
//!
//! It takes no lock, waits on no channel and spawns no task (spawning from outside the runtime
//! takes the runtime's injection-queue lock, which wake-ups of the L4 tasks also take). The loop's
//! waits on L4 are therefore zero by construction; the waits it does make, on locks it shares
//! with the control plane, are counted where they happen (`ati_runtime::waits`,
//! `atid_loop_waits_total` in `/metrics`).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ati_core::escalation::{Advice, Budget, Dropped, EscalationRequest, Payload};
use ati_core::{Clock, Timestamp};
use ati_l4::Escalator;
use ati_l4::escalate::NoAdvice;
use tokio::sync::{broadcast, mpsc};

use crate::config::EscalationConfig;

/// Escalations a lane keeps for the live view.
pub const RECENT: usize = 20;

/// One escalation to L4 and what became of it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EscalationRow {
    /// The frame's time on the loop's clock, and its scene.
    pub origin_ns: u64,
    pub scene: u64,
    /// merged | late | dropped | infeasible | failed
    pub outcome: &'static str,
    /// From the hand-off to the outcome, wall clock.
    pub round_trip_ms: f64,
    pub label: Option<String>,
    pub confidence: Option<f64>,
    /// Why it was not merged.
    pub reason: Option<String>,
}

/// Escalations of one modality by outcome (`atid_l4_escalations_total`).
#[derive(Debug, Default)]
pub struct Counters {
    pub sent: AtomicU64,
    pub merged: AtomicU64,
    /// Late or about an older scene.
    pub dropped: AtomicU64,
    pub failed: AtomicU64,
    pub infeasible: AtomicU64,
    /// Not sent: one was already in flight.
    pub busy: AtomicU64,
}

/// One modality's side of the hand-off: at most one escalation in flight, the scene that answers
/// must still be about, the channel merged answers come back on, and what became of each.
pub struct Lane {
    modality: String,
    pub counters: Counters,
    in_flight: AtomicBool,
    scene: AtomicU64,
    advice_tx: mpsc::UnboundedSender<Advice>,
    advice_rx: Mutex<Option<mpsc::UnboundedReceiver<Advice>>>,
    rows: broadcast::Sender<Arc<EscalationRow>>,
    recent: Mutex<VecDeque<EscalationRow>>,
}

impl Lane {
    pub fn new(modality: &str) -> Self {
        let (advice_tx, advice_rx) = mpsc::unbounded_channel();
        Self {
            modality: modality.to_string(),
            counters: Counters::default(),
            in_flight: AtomicBool::new(false),
            scene: AtomicU64::new(0),
            advice_tx,
            advice_rx: Mutex::new(Some(advice_rx)),
            rows: broadcast::channel(64).0,
            recent: Mutex::new(VecDeque::with_capacity(RECENT)),
        }
    }

    /// Whether an escalation is outstanding.
    pub fn in_flight(&self) -> bool {
        self.in_flight.load(Ordering::Relaxed)
    }

    /// The scene (episode) the loop is in: answers about an older one are dropped.
    pub fn enter_scene(&self, scene: u64) {
        self.scene.store(scene, Ordering::Relaxed);
    }

    /// The merged answers' receiving end, for the one loop thread that runs the modality (`None`
    /// once taken). Drained with `try_recv`: the loop never waits on it.
    pub fn take_advice(&self) -> Option<mpsc::UnboundedReceiver<Advice>> {
        self.advice_rx.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    /// What becomes of each escalation from now on (Rerun's event log).
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<EscalationRow>> {
        self.rows.subscribe()
    }

    /// The last [`RECENT`] escalations, oldest first.
    pub fn recent(&self) -> Vec<EscalationRow> {
        self.recent.lock().unwrap_or_else(|p| p.into_inner()).iter().cloned().collect()
    }

    /// Keeps what became of an escalation and frees the lane for the next.
    fn settle(&self, row: EscalationRow) {
        // No watcher is not an error.
        let _ = self.rows.send(Arc::new(row.clone()));
        let mut recent = self.recent.lock().unwrap_or_else(|p| p.into_inner());
        if recent.len() == RECENT {
            recent.pop_front();
        }
        recent.push_back(row);
        drop(recent);
        self.in_flight.store(false, Ordering::Release);
    }
}

/// One escalation for the dispatcher.
pub struct Job {
    lane: Arc<Lane>,
    request: EscalationRequest,
}

fn ms(v: f64) -> Duration {
    Duration::from_secs_f64(v.max(0.0) / 1e3)
}

/// The loop's end of the dispatcher: its queue and the budget each request gets.
pub struct Handoff {
    jobs: mpsc::UnboundedSender<Job>,
    deadline: Duration,
    ttl: Duration,
}

impl Handoff {
    /// Starts the dispatcher on the current tokio runtime; it ends when the hand-off is dropped.
    pub fn start(l4: Arc<dyn Escalator>, clock: Arc<dyn Clock>, e: &EscalationConfig) -> Self {
        let (jobs, rx) = mpsc::unbounded_channel();
        tokio::spawn(dispatch(l4, clock, ms(e.rtt_ms), ms(e.l4_inference_ms), rx));
        Self { jobs, deadline: ms(e.deadline_ms), ttl: ms(e.ttl_ms) }
    }

    /// Asks for one escalation (called by the loop thread; never waits). At most one is in flight
    /// per lane: while one is, this counts `busy` and returns.
    pub fn submit(&self, lane: &Arc<Lane>, payload: Payload, now: Timestamp, scene: u64) {
        let c = &lane.counters;
        if lane.in_flight.swap(true, Ordering::AcqRel) {
            c.busy.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let request = EscalationRequest {
            id: now.0,
            origin: now,
            scene,
            payload,
            budget: Budget { deadline: now.after(self.deadline), max_bytes: 0 },
            ttl: self.ttl,
        };
        c.sent.fetch_add(1, Ordering::Relaxed);
        if self.jobs.send(Job { lane: lane.clone(), request }).is_err() {
            // The dispatcher is gone (shutdown): nothing is in flight.
            c.failed.fetch_add(1, Ordering::Relaxed);
            lane.in_flight.store(false, Ordering::Release);
        }
    }
}

/// The dispatcher, on the runtime: one task per job. An answer is merged only if it is within its
/// TTL, before the deadline and about the same scene (`ati_l4::escalate::escalate`).
async fn dispatch(
    l4: Arc<dyn Escalator>,
    clock: Arc<dyn Clock>,
    rtt: Duration,
    inference: Duration,
    mut jobs: mpsc::UnboundedReceiver<Job>,
) {
    while let Some(Job { lane, request }) = jobs.recv().await {
        let (l4, clock) = (l4.clone(), clock.clone());
        tokio::spawn(async move {
            let scene_now = || lane.scene.load(Ordering::Relaxed);
            let started = std::time::Instant::now();
            let r = ati_l4::escalate::escalate(l4.as_ref(), clock.as_ref(), &request, rtt, inference, scene_now).await;
            let c = &lane.counters;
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
                    c.merged.fetch_add(1, Ordering::Relaxed);
                    (row.label, row.confidence) = (Some(a.label.clone()), Some(a.confidence));
                    // The loop thread holds the receiver for the whole run; if it has ended, the
                    // answer has no one to go to.
                    let _ = lane.advice_tx.send(a);
                }
                Err(NoAdvice::Dropped(d)) => {
                    c.dropped.fetch_add(1, Ordering::Relaxed);
                    row.outcome =
                        if matches!(d, Dropped::Late { .. } | Dropped::PastDeadline) { "late" } else { "dropped" };
                    row.reason = Some(d.to_string());
                }
                Err(NoAdvice::Infeasible) => {
                    c.infeasible.fetch_add(1, Ordering::Relaxed);
                    row.outcome = "infeasible";
                    row.reason = Some(NoAdvice::Infeasible.to_string());
                }
                Err(e) => {
                    c.failed.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(modality = %lane.modality, error = %e, "L4 gave no advice");
                    row.outcome = "failed";
                    row.reason = Some(e.to_string());
                }
            }
            lane.settle(row);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lane_keeps_the_last_twenty_and_frees_itself_on_each() {
        let lane = Lane::new("camera");
        for i in 0..25 {
            lane.in_flight.store(true, Ordering::Relaxed);
            lane.settle(EscalationRow {
                origin_ns: i,
                scene: 0,
                outcome: "late",
                round_trip_ms: 1.0,
                label: None,
                confidence: None,
                reason: Some("late".into()),
            });
            assert!(!lane.in_flight());
        }
        let recent = lane.recent();
        assert_eq!(recent.len(), RECENT);
        assert_eq!(recent.first().map(|e| e.origin_ns), Some(5));
    }
}
