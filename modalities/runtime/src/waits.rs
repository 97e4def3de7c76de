//! The loop's waits, counted where they happen.
//!
//! Every lock the loop thread shares with another thread (the control plane, another loop, a
//! subscriber) is taken through [`WaitCounter::lock`]: it tries first, and only when another
//! thread holds the lock does it wait — counting the wait and timing it. A loop that never waits
//! reads 0 here; one that does says how often and for how long, per lock.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, TryLockError};
use std::time::Instant;

/// Waits on one lock: how many, and their total and longest wall time.
#[derive(Debug, Default)]
pub struct WaitCounter {
    count: AtomicU64,
    nanos: AtomicU64,
    max_nanos: AtomicU64,
}

/// A snapshot of a [`WaitCounter`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Waits {
    pub count: u64,
    pub nanos: u64,
    pub max_nanos: u64,
}

impl WaitCounter {
    /// Takes `m`, counting a wait if another thread holds it. A poisoned lock is taken over: every
    /// update under the locks this guards is a whole step.
    pub fn lock<'a, T>(&self, m: &'a Mutex<T>) -> MutexGuard<'a, T> {
        match m.try_lock() {
            Ok(g) => g,
            Err(TryLockError::Poisoned(p)) => p.into_inner(),
            Err(TryLockError::WouldBlock) => {
                let t = Instant::now();
                let g = m.lock().unwrap_or_else(|p| p.into_inner());
                self.add(t.elapsed().as_nanos() as u64);
                g
            }
        }
    }

    /// Counts one wait of `nanos` (for waits that are not on a mutex: a full channel).
    pub fn add(&self, nanos: u64) {
        self.count.fetch_add(1, Ordering::Relaxed);
        self.nanos.fetch_add(nanos, Ordering::Relaxed);
        self.max_nanos.fetch_max(nanos, Ordering::Relaxed);
    }

    pub fn read(&self) -> Waits {
        Waits {
            count: self.count.load(Ordering::Relaxed),
            nanos: self.nanos.load(Ordering::Relaxed),
            max_nanos: self.max_nanos.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::time::Duration;

    #[test]
    fn an_uncontended_lock_is_no_wait() {
        let (w, m) = (WaitCounter::default(), Mutex::new(1));
        for _ in 0..100 {
            *w.lock(&m) += 1;
        }
        assert_eq!(w.read(), Waits::default());
        assert_eq!(*m.lock().unwrap(), 101);
    }

    #[test]
    fn a_lock_held_elsewhere_is_counted_and_timed() {
        let (w, m) = (Arc::new(WaitCounter::default()), Arc::new(Mutex::new(0)));
        let (held_tx, held_rx) = std::sync::mpsc::channel();
        let holder = {
            let m = m.clone();
            std::thread::spawn(move || {
                let g = m.lock().unwrap();
                held_tx.send(()).unwrap();
                std::thread::sleep(Duration::from_millis(200));
                drop(g);
            })
        };
        held_rx.recv().unwrap();
        *w.lock(&m) += 1;
        holder.join().unwrap();
        let r = w.read();
        assert_eq!(r.count, 1);
        // The holder keeps it for 200 ms after it says so: long enough that this thread finds it held.
        assert!(r.nanos > 0 && r.max_nanos == r.nanos, "{r:?}");
    }

    #[test]
    fn a_poisoned_lock_is_taken_over() {
        let (w, m) = (WaitCounter::default(), Arc::new(Mutex::new(5)));
        let m2 = m.clone();
        let _ = std::thread::spawn(move || {
            let _g = m2.lock().unwrap();
            panic!("poison");
        })
        .join();
        assert_eq!(*w.lock(&m), 5);
    }
}
