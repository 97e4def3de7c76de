//! Logging 10k decisions to a real SQLite file (WAL, one transaction, multi-row inserts).

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use ati_core::Timestamp;
use atid::store::{LoggedDecision, Store};
use criterion::{Criterion, criterion_group, criterion_main};

fn store(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let store = rt.block_on(Store::open(&dir.path().join("bench.db"))).unwrap();
    let rows: Vec<LoggedDecision> = (0..10_000u64)
        .map(|i| LoggedDecision {
            at: Timestamp(i * 33_333_333),
            context: (i % 25) as u16,
            arm: (i % 9) as u16,
            propensity: 0.3,
            reward: Some(0.7),
            setting: vec![(i % 34) as u16, (i % 19) as u16],
            clamped: i % 4 == 0,
        })
        .collect();
    let mut g = c.benchmark_group("store");
    g.sample_size(20);
    // Each iteration is a new run appending 10k decisions, as a daemon does (the log grows).
    g.bench_function("log_10k_decisions", |b| {
        b.iter_custom(|iters| {
            rt.block_on(async {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    let run = store.begin_run("bench", None, "{}").await.unwrap();
                    let t = std::time::Instant::now();
                    store.log_decisions(run, "camera", &rows).await.unwrap();
                    total += t.elapsed();
                }
                total
            })
        })
    });
    g.finish();
}

criterion_group!(benches, store);
criterion_main!(benches);
