//! How long each RPC takes, per method, as histograms (`atid_rpc_seconds` in `/metrics`): an
//! axum middleware around the gRPC routes, timing each call to its response's headers (for a
//! unary call, the whole call; for a stream, its start).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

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
}
