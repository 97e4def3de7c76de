//! Every modality at its own period on the injected clock. On a simulated clock the scheduler
//! moves time to the next due tick and runs exactly the ticks that are due, in modality order
//! (a deterministic replay); on the wall clock it sleeps until the next one is due. A modality
//! that falls more than [`MAX_LAG`] periods behind skips the ticks it missed and counts them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use ati_core::{Clock, SimClock, Timestamp};

/// Ticks a modality may fall behind on the wall clock before it skips ahead.
pub const MAX_LAG: u64 = 5;

/// One due tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// Which of the scheduled modalities.
    pub index: usize,
    pub tick: u64,
    /// When it was due (the sim clock's time on a simulated clock).
    pub due: Timestamp,
    /// Ticks skipped just before this one (the modality fell behind).
    pub skipped: u64,
}

/// Where the scheduler's time comes from.
pub enum Time<'a> {
    Wall(&'a dyn Clock),
    Sim(&'a SimClock),
}

impl Time<'_> {
    fn now(&self) -> Timestamp {
        match self {
            Time::Wall(c) => c.now(),
            Time::Sim(c) => c.now(),
        }
    }
}

fn ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX).max(1)
}

/// Runs `step` for every due tick of modalities with these `periods` until `stop` is set or the
/// clock reaches `end` (a tick runs if most of its period lies before it: 30 s at 30 Hz is 900
/// ticks). Tick k of a modality is due at
/// start + k·period.
pub fn run(
    periods: &[Duration],
    time: Time<'_>,
    stop: &AtomicBool,
    end: Option<Timestamp>,
    mut step: impl FnMut(Slot),
) {
    if periods.is_empty() {
        return;
    }
    let start = time.now();
    let mut next: Vec<u64> = vec![0; periods.len()];
    let due = |i: usize, k: u64| Timestamp(start.0.saturating_add(k.saturating_mul(ns(periods[i]))));
    loop {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        // The earliest due tick; ties in modality order. A tick runs if most of its period lies
        // before `end` (k·period is rounded to whole ns); a modality past it is done.
        let within = |i: usize, t: Timestamp| end.is_none_or(|e| t.0.saturating_add(ns(periods[i]) / 2) <= e.0);
        let Some((i, t)) = (0..periods.len())
            .map(|i| (i, due(i, next[i])))
            .filter(|&(i, t)| within(i, t))
            .min_by_key(|&(i, t)| (t, i))
        else {
            return;
        };
        match &time {
            Time::Sim(c) => {
                c.advance_to(t);
            }
            Time::Wall(c) => {
                let now = c.now();
                if t > now {
                    // Sleep in short slices so that a stop is seen promptly.
                    std::thread::sleep(Duration::from_nanos((t.0 - now.0).min(50_000_000)));
                    continue;
                }
            }
        }
        let mut skipped = 0;
        if let Time::Wall(c) = &time {
            let behind = c.now().0.saturating_sub(t.0) / ns(periods[i]);
            if behind > MAX_LAG {
                skipped = behind;
                next[i] += behind;
            }
        }
        let k = next[i];
        step(Slot { index: i, tick: k, due: due(i, k), skipped });
        next[i] = k + 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_interleaves_periods_deterministically() {
        let clock = SimClock::new(Timestamp::ZERO);
        let stop = AtomicBool::new(false);
        let mut seen = Vec::new();
        let periods = [Duration::from_millis(30), Duration::from_millis(10)];
        run(&periods, Time::Sim(&clock), &stop, Some(Timestamp(70_000_000)), |s| {
            seen.push((s.index, s.tick, s.due.0 / 1_000_000))
        });
        assert_eq!(
            seen,
            [(0, 0, 0), (1, 0, 0), (1, 1, 10), (1, 2, 20), (0, 1, 30), (1, 3, 30), (1, 4, 40), (1, 5, 50), (1, 6, 60)],
            "the 30 ms tick at 60 ms would run mostly past the end at 70 ms"
        );
        assert_eq!(clock.now(), Timestamp(60_000_000));
    }

    #[test]
    fn stop_ends_the_run() {
        let clock = SimClock::new(Timestamp::ZERO);
        let stop = AtomicBool::new(false);
        let mut n = 0;
        run(&[Duration::from_millis(1)], Time::Sim(&clock), &stop, None, |_| {
            n += 1;
            if n == 7 {
                stop.store(true, Ordering::Relaxed);
            }
        });
        assert_eq!(n, 7);
    }
}
