//! The circuit breaker every remote L4 sits behind: after `failures` consecutive failures it opens
//! and fails fast until its back-off has passed (doubling per failed probe), so a dead server costs
//! the loop nothing. It reads time from the injected [`Clock`], so a simulated run backs off in
//! simulated time.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use ati_core::{Clock, SystemClock, Timestamp};

use crate::answer::L4Error;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BreakerConfig {
    /// Consecutive failures that open the circuit.
    pub failures: u32,
    /// First back-off; doubles on each failed probe, up to `max_backoff`.
    pub backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for BreakerConfig {
    fn default() -> Self {
        Self { failures: 3, backoff: Duration::from_millis(500), max_backoff: Duration::from_secs(30) }
    }
}

#[derive(Debug)]
struct State {
    consecutive: u32,
    open_until: Option<Timestamp>,
    backoff: Duration,
}

/// A breaker on a clock. Cheap to share: the state is behind one mutex, held for a few loads.
pub struct Breaker {
    cfg: BreakerConfig,
    clock: Arc<dyn Clock>,
    state: Mutex<State>,
}

impl Breaker {
    /// A breaker on the wall clock.
    pub fn new(cfg: BreakerConfig) -> Self {
        Self::on(cfg, Arc::new(SystemClock::new()))
    }

    pub fn on(cfg: BreakerConfig, clock: Arc<dyn Clock>) -> Self {
        Self { cfg, clock, state: Mutex::new(State { consecutive: 0, open_until: None, backoff: cfg.backoff }) }
    }

    pub fn config(&self) -> BreakerConfig {
        self.cfg
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// `Err(CircuitOpen)` while backing off.
    pub fn check(&self) -> Result<(), L4Error> {
        let now = self.clock.now();
        let s = self.state();
        match s.open_until {
            Some(t) if now < t => {
                Err(L4Error::CircuitOpen { failures: s.consecutive, remaining_ms: (t.0 - now.0) / 1_000_000 })
            }
            _ => Ok(()),
        }
    }

    /// Records a call's outcome: an answer closes the circuit; a refusal (the server is up and
    /// said no) is no reason to back off; anything else counts toward opening it.
    pub fn record<T>(&self, r: &Result<T, L4Error>) {
        let now = self.clock.now();
        let mut s = self.state();
        match r {
            Ok(_) => {
                s.consecutive = 0;
                s.open_until = None;
                s.backoff = self.cfg.backoff;
            }
            Err(L4Error::Refused(_) | L4Error::CircuitOpen { .. } | L4Error::Endpoint(..)) => {}
            Err(_) => {
                s.consecutive += 1;
                if s.consecutive >= self.cfg.failures {
                    s.open_until = Some(now.after(s.backoff));
                    s.backoff = (s.backoff * 2).min(self.cfg.max_backoff);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ati_core::SimClock;

    #[test]
    fn opens_after_consecutive_failures_and_backs_off_in_simulated_time() {
        let clock = SimClock::new(Timestamp(0));
        let b = Breaker::on(
            BreakerConfig { failures: 2, backoff: Duration::from_secs(1), max_backoff: Duration::from_secs(3) },
            Arc::new(clock.clone()),
        );
        let down: Result<(), L4Error> = Err(L4Error::Unavailable("x".into()));
        b.record(&down);
        assert!(b.check().is_ok(), "one failure does not open it");
        b.record(&Err::<(), _>(L4Error::Refused("no".into())));
        b.record(&down);
        assert!(matches!(b.check(), Err(L4Error::CircuitOpen { failures: 2, remaining_ms: 1000 })));
        clock.advance(Duration::from_millis(999));
        assert!(b.check().is_err());
        clock.advance(Duration::from_millis(1));
        assert!(b.check().is_ok(), "half-open after the back-off");
        b.record(&down);
        assert!(matches!(b.check(), Err(L4Error::CircuitOpen { remaining_ms: 2000, .. })), "the back-off doubled");
        clock.advance(Duration::from_secs(2));
        b.record(&down);
        assert!(matches!(b.check(), Err(L4Error::CircuitOpen { remaining_ms: 3000, .. })), "capped at max_backoff");
        clock.advance(Duration::from_secs(3));
        b.record(&Ok(()));
        assert!(b.check().is_ok());
        b.record(&down);
        assert!(b.check().is_ok(), "an answer resets the count");
    }
}
