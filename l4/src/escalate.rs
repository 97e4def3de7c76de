//! The paper's `escalate(payload, budget)` over any [`Escalator`] (remote or in-process): refuse when the deadline
//! cannot
//! be met, call with a deadline derived from the budget, and merge the answer only when it is
//! still fresh (TTL), before the deadline and about the current scene. The loop never waits on
//! this: callers run it on a task and read the outcome when it comes.

use std::time::Duration;

use ati_core::escalation::{Advice, Dropped, EscalationRequest};
use ati_core::{Clock, Timestamp};

use crate::answer::L4Error;
use crate::escalator::Escalator;

/// Why there is no advice.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoAdvice {
    #[error("deadline infeasible: rtt + inference do not fit before the deadline or the TTL")]
    Infeasible,
    #[error("payload: {0}")]
    Payload(String),
    #[error(transparent)]
    L4(#[from] L4Error),
    #[error("dropped: {0}")]
    Dropped(#[from] Dropped),
}

/// Sends `req` if it is feasible with the expected `rtt` and `inference` time; the answer is
/// checked against the request at its arrival time on `clock`, against `scene_now()` then.
pub async fn escalate(
    l4: &dyn Escalator,
    clock: &dyn Clock,
    req: &EscalationRequest,
    rtt: Duration,
    inference: Duration,
    scene_now: impl Fn() -> u64,
) -> Result<Advice, NoAdvice> {
    let now = clock.now();
    if !req.feasible(now, rtt, inference) {
        return Err(NoAdvice::Infeasible);
    }
    req.payload.validate().map_err(NoAdvice::Payload)?;
    l4.accepts(&req.payload).map_err(NoAdvice::Payload)?;
    let until = req.budget.deadline.min(req.origin.after(req.ttl));
    let deadline = Duration::from_nanos(until.0.saturating_sub(now.0)).max(Duration::from_millis(1));
    let a = l4.ask(&req.payload, deadline).await?;
    let answered_at: Timestamp = clock.now();
    let advice = Advice {
        request_id: req.id,
        origin: req.origin,
        label: a.label,
        confidence: f64::from(a.confidence),
        answered_at,
    };
    Ok(req.accept(advice, answered_at, scene_now())?)
}
