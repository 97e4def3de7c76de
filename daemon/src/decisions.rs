//! The decision log: every decision (the loop's episodes, the RPCs' decisions) queued for the
//! store without making its sender wait, written in batches by one task, and held in memory and
//! retried while the store cannot be written.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use ati_runtime::WaitCounter;
use tokio::sync::mpsc;
use tracing::{info, warn};

use crate::store::{LoggedDecision, RunId, Store, StoreError};

/// The queue's length: a whole queue behind is when RPC decisions start being dropped.
pub const QUEUE: usize = 65_536;

/// A decision to log, from the loop or from an RPC.
#[derive(Debug, Clone)]
pub struct LogRow {
    pub modality: usize,
    pub row: LoggedDecision,
}

/// The log's state as `/metrics` and `/healthz` show it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogStats {
    pub logged: u64,
    pub dropped: u64,
    /// Accepted but not yet written.
    pub pending: u64,
    /// False while decision batches fail (they are held and retried).
    pub writable: bool,
    pub write_errors: u64,
}

/// The senders' end of the log and its counters; [`DecisionLog::write`] is the writer.
pub struct DecisionLog {
    tx: mpsc::Sender<LogRow>,
    logged: AtomicU64,
    dropped: AtomicU64,
    pending: AtomicU64,
    writable: AtomicBool,
    write_errors: AtomicU64,
}

/// Decisions held per modality while the store cannot be written (≈ 30 min at 100 Hz); past it
/// the oldest are dropped, counted in `atid_decisions_dropped_total` and logged.
const MAX_PENDING: usize = 200_000;

impl DecisionLog {
    /// A log of `capacity` queued rows, and the queue's receiving end for [`DecisionLog::write`].
    pub fn new(capacity: usize) -> (Self, mpsc::Receiver<LogRow>) {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let log = Self {
            tx,
            logged: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            pending: AtomicU64::new(0),
            writable: AtomicBool::new(true),
            write_errors: AtomicU64::new(0),
        };
        (log, rx)
    }

    /// Queues an RPC's decision without blocking the caller; if the writer has fallen a whole
    /// queue behind, the row is dropped and counted (`atid_decisions_dropped_total`).
    pub fn from_rpc(&self, modality: usize, row: LoggedDecision) {
        if self.tx.try_send(LogRow { modality, row }).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues an episode's decision from a loop thread: back-pressure rather than loss (one row
    /// per episode never fills the queue in practice; if it does, the wait is counted in `waits`).
    pub fn from_loop(&self, modality: usize, row: LoggedDecision, waits: &WaitCounter) {
        match self.tx.try_send(LogRow { modality, row }) {
            Ok(()) | Err(mpsc::error::TrySendError::Closed(_)) => {}
            Err(mpsc::error::TrySendError::Full(row)) => {
                let w = Instant::now();
                let _ = self.tx.blocking_send(row);
                waits.add(w.elapsed().as_nanos() as u64);
            }
        }
    }

    /// Queues a decision at shutdown (an episode ended without a reward), waiting for room.
    pub async fn last(&self, modality: usize, row: LoggedDecision) {
        let _ = self.tx.send(LogRow { modality, row }).await;
    }

    pub fn stats(&self) -> LogStats {
        LogStats {
            logged: self.logged.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            pending: self.pending.load(Ordering::Relaxed),
            writable: self.writable.load(Ordering::Relaxed),
            write_errors: self.write_errors.load(Ordering::Relaxed),
        }
    }

    /// The writer task: batches decision rows per modality into the store. When a batch fails (the
    /// store is locked by another connection past its busy timeout, the disk is full, …) the rows are
    /// kept and retried on the next tick while the loops go on; `/healthz`, `/metrics` and the log say
    /// so. When `finish` fires (the loop and the servers have stopped), it drains the queue and writes
    /// the rest, or returns the error with the rows still unwritten.
    pub async fn write(
        &self,
        store: &Store,
        run: RunId,
        modalities: &[String],
        mut rx: mpsc::Receiver<LogRow>,
        mut finish: tokio::sync::oneshot::Receiver<()>,
    ) -> Result<u64, StoreError> {
        let mut pending: Vec<Vec<LoggedDecision>> = modalities.iter().map(|_| Vec::new()).collect();
        let mut total = 0u64;
        // Rows are written in batches (at most every 100 ms, or per 256 rows): one transaction per
        // row would cost more than the decision itself at thousands of RPCs per second.
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            let (done, ticked) = tokio::select! {
                row = rx.recv() => match row {
                    Some(r) => { pending[r.modality].push(r.row); (false, false) }
                    None => (true, false),
                },
                _ = tick.tick() => (false, true),
                _ = &mut finish => (true, false),
            };
            if done {
                while let Ok(r) = rx.try_recv() {
                    pending[r.modality].push(r.row);
                }
            }
            let writable = self.writable.load(Ordering::Relaxed);
            // While the store fails, retry once per tick rather than per row.
            if done || ticked || (writable && pending.iter().any(|p| p.len() >= 256)) {
                let mut failed = None;
                for (i, p) in pending.iter_mut().enumerate() {
                    if p.is_empty() {
                        continue;
                    }
                    match store.log_decisions(run, &modalities[i], p).await {
                        Ok(_) => {
                            total += p.len() as u64;
                            self.logged.fetch_add(p.len() as u64, Ordering::Relaxed);
                            p.clear();
                        }
                        Err(e) => {
                            failed = Some(e);
                            break;
                        }
                    }
                }
                match failed {
                    None if !writable => {
                        self.writable.store(true, Ordering::Relaxed);
                        info!(written = total, "the store is writable again; held decisions written");
                    }
                    None => {}
                    Some(e) => {
                        self.write_errors.fetch_add(1, Ordering::Relaxed);
                        if done {
                            return Err(e);
                        }
                        if writable {
                            self.writable.store(false, Ordering::Relaxed);
                            warn!(error = %e, "cannot write decisions to the store; holding them in memory and \
                                retrying every 100 ms (the loops go on)");
                        }
                    }
                }
            }
            for p in &mut pending {
                if p.len() > MAX_PENDING {
                    let n = p.len() - MAX_PENDING;
                    p.drain(..n);
                    self.dropped.fetch_add(n as u64, Ordering::Relaxed);
                    warn!(
                        dropped = n,
                        "the store has been unwritable too long: the oldest held decisions were dropped"
                    );
                }
            }
            self.pending.store(pending.iter().map(|p| p.len() as u64).sum(), Ordering::Relaxed);
            if done {
                return Ok(total);
            }
        }
    }
}
