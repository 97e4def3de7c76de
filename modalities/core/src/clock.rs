//! The injected clock. Every loop reads time through [`Clock`], so a run can be driven in simulated
//! time and replayed deterministically (the copper-rs discipline).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A point on a clock's timeline, in nanoseconds since that clock's origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, serde::Serialize, serde::Deserialize)]
pub struct Timestamp(pub u64);

impl Timestamp {
    pub const ZERO: Timestamp = Timestamp(0);

    pub fn from_secs_f64(s: f64) -> Self {
        Timestamp((s.max(0.0) * 1e9) as u64)
    }
    pub fn as_nanos(self) -> u64 {
        self.0
    }
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }
    /// `self + d`, saturating at the end of the timeline.
    pub fn after(self, d: Duration) -> Self {
        Timestamp(self.0.saturating_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)))
    }
    /// Time from `earlier` to `self`, zero if `earlier` is later.
    pub fn since(self, earlier: Timestamp) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }
}

/// A source of time. Implementations must be monotonic.
pub trait Clock: Send + Sync {
    fn now(&self) -> Timestamp;
}

/// Wall-clock time, measured from the moment the clock was created.
#[derive(Debug, Clone)]
pub struct SystemClock {
    origin: Instant,
}

impl SystemClock {
    pub fn new() -> Self {
        Self { origin: Instant::now() }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Timestamp {
        Timestamp(u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX))
    }
}

/// Simulated time: it only moves when the simulation advances it. Clones share one timeline.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    nanos: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new(start: Timestamp) -> Self {
        Self { nanos: Arc::new(AtomicU64::new(start.0)) }
    }
    pub fn advance(&self, d: Duration) -> Timestamp {
        let step = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let prev = self.nanos.fetch_add(step, Ordering::AcqRel);
        Timestamp(prev.saturating_add(step))
    }
    /// Moves the clock to `t` if `t` is later; a simulated clock never goes backwards.
    pub fn advance_to(&self, t: Timestamp) -> Timestamp {
        let prev = self.nanos.fetch_max(t.0, Ordering::AcqRel);
        Timestamp(prev.max(t.0))
    }
}

impl Clock for SimClock {
    fn now(&self) -> Timestamp {
        Timestamp(self.nanos.load(Ordering::Acquire))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_moves_only_when_advanced_and_never_back() {
        let c = SimClock::new(Timestamp(5));
        assert_eq!(c.now(), Timestamp(5));
        let shared = c.clone();
        c.advance(Duration::from_millis(2));
        assert_eq!(shared.now(), Timestamp(2_000_005));
        c.advance_to(Timestamp(10));
        assert_eq!(c.now(), Timestamp(2_000_005));
    }

    #[test]
    fn timestamp_arithmetic_saturates() {
        assert_eq!(Timestamp(3).since(Timestamp(5)), Duration::ZERO);
        assert_eq!(Timestamp(u64::MAX).after(Duration::from_secs(1)), Timestamp(u64::MAX));
        let s = SystemClock::new();
        assert!(s.now() <= s.now());
    }
}
