//! How long things take. Each RPC, per method, as histograms (`atid_rpc_seconds` in `/metrics`):
//! an axum middleware around the gRPC routes, timing each call to its response's headers (for a
//! unary call, the whole call; for a stream, its start). And the CPU time a thread or the whole
//! process has used, to the nanosecond the kernel keeps.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ati_runtime::Histogram;
use ati_runtime::histogram::{Snapshot, buckets};
use axum::extract::{Request, State};
use axum::middleware::Next;
use axum::response::Response;

/// Distinct methods kept at most; any further path (a client probing names) counts as `other`.
const MAX_METHODS: usize = 64;

/// Per method (`/ati.v1.Decision/Decide`), its histogram.
#[derive(Default)]
pub struct RpcTimes {
    methods: Mutex<BTreeMap<String, Arc<Histogram>>>,
}

impl RpcTimes {
    fn histogram(&self, path: &str) -> Arc<Histogram> {
        let mut m = self.methods.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(h) = m.get(path) {
            return h.clone();
        }
        let key = if m.len() < MAX_METHODS { path } else { "other" };
        m.entry(key.to_string()).or_insert_with(|| Arc::new(Histogram::new(buckets::RPC))).clone()
    }

    /// (method, histogram) for every method called so far.
    pub fn snapshots(&self) -> Vec<(String, Snapshot)> {
        self.methods.lock().unwrap_or_else(|p| p.into_inner()).iter().map(|(k, h)| (k.clone(), h.snapshot())).collect()
    }
}

/// The middleware: `axum::middleware::from_fn_with_state(times, timing::rpc)`.
pub async fn rpc(State(times): State<Arc<RpcTimes>>, req: Request, next: Next) -> Response {
    let h = times.histogram(req.uri().path());
    let t = Instant::now();
    let r = next.run(req).await;
    h.observe(t.elapsed());
    r
}

/// CPU time this thread has used: a loop step's CPU time excludes the time it was off the CPU
/// (waiting, or preempted by the host), which its wall time includes.
pub fn thread_cpu() -> Duration {
    cpu_clock(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time the whole process has used, user and system (`process_cpu_seconds_total`).
pub fn process_cpu() -> Duration {
    cpu_clock(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn cpu_clock(id: libc::clockid_t) -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec and both CPU-time clocks are supported on every
    // Linux since 2.6.12; on failure the value is left at zero.
    let r = unsafe { libc::clock_gettime(id, &mut ts) };
    if r != 0 {
        return Duration::ZERO;
    }
    Duration::new(ts.tv_sec.max(0) as u64, ts.tv_nsec.clamp(0, 999_999_999) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_beyond_the_cap_count_as_other() {
        let t = RpcTimes::default();
        for i in 0..MAX_METHODS + 5 {
            t.histogram(&format!("/x/M{i}")).observe(std::time::Duration::from_millis(1));
        }
        let s = t.snapshots();
        assert_eq!(s.len(), MAX_METHODS + 1);
        assert_eq!(s.iter().find(|(k, _)| k == "other").map(|(_, h)| h.count), Some(5));
    }

    #[test]
    fn cpu_clocks_count_the_work_done_to_below_a_second() {
        let (p0, t0) = (process_cpu(), thread_cpu());
        // Work until this thread has used 20 ms of CPU, however the host shares its cores.
        let (mut x, start) = (1u64, Instant::now());
        while thread_cpu() - t0 < Duration::from_millis(20) {
            assert!(start.elapsed() < Duration::from_secs(30), "the thread clock did not advance");
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let (p1, t1) = (process_cpu(), thread_cpu());
        // The process's clock includes this thread's, and both keep fractions of a second.
        assert!(p1 - p0 >= t1 - t0, "process {:?} < thread {:?}", p1 - p0, t1 - t0);
        assert_ne!((p1 - p0).subsec_nanos(), 0);
    }
}
