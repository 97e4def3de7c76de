//! The store against a real SQLite file in a temp dir.

use ati_core::Timestamp;
use ati_core::calibration::ope::{TablePolicy, evaluate};
use ati_core::calibration::table::{LookupTable, TableEntry};
use ati_core::calibration::{Bandit, Strategy};
use ati_core::rng::Rng;
use atid::store::{LoggedDecision, Store, StoreError};

fn entry(arm: u16, value: f64) -> TableEntry {
    TableEntry { arm, value, visits: 40, consolidated_at: Timestamp(123_456_789) }
}

#[tokio::test]
async fn a_consolidated_table_survives_reopening_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ati.db");
    // Learn and consolidate a real bandit, then store its table and statistics.
    let mut b = Bandit::new(25, 9, 4, Strategy::Lucb { uniform: 0.0 }, 3);
    let mut rng = Rng::seed(1);
    for _ in 0..20_000 {
        let c = rng.below(25) as u16;
        let ch = b.select(c);
        let mu = if ch.arm == c % 9 { 0.8 } else { 0.3 };
        b.update(c, ch.arm, (mu + 0.1 * rng.normal()).clamp(0.0, 1.0)).unwrap();
    }
    assert!(b.consolidate(Timestamp(77)) > 10);
    {
        let s = Store::open(&path).await.unwrap();
        assert_eq!(s.journal_mode().await.unwrap(), "wal");
        s.register_policy("camera", "sim-camera", 25, 9).await.unwrap();
        s.save_table("camera", b.table(), &|a| vec![a as i8 / 3 - 1, a as i8 % 3 - 1]).await.unwrap();
        s.save_stats("camera", &b).await.unwrap();
        s.checkpoint().await.unwrap();
        s.pool().close().await;
    }
    let s = Store::open(&path).await.unwrap();
    let t = s.load_table("camera", 25, 9).await.unwrap();
    assert_eq!(&t, b.table());
    let mut restored = Bandit::new(25, 9, 4, Strategy::default(), 3);
    s.load_stats("camera", &mut restored).await.unwrap();
    for c in 0..25 {
        assert_eq!(restored.stats(c), b.stats(c));
    }
    // The same device with another shape is refused, not mis-read.
    let e = s.register_policy("camera", "sim-camera", 25, 4).await.unwrap_err();
    assert!(matches!(e, StoreError::PolicyChanged { .. }), "{e}");
    assert!(s.load_table("camera", 10, 9).await.is_err());
}

#[tokio::test]
async fn decisions_keep_their_propensities_and_late_rewards() {
    let dir = tempfile::tempdir().unwrap();
    let s = Store::open(&dir.path().join("log.db")).await.unwrap();
    let run = s.begin_run("test", Some(9), "{}").await.unwrap();
    let rows: Vec<LoggedDecision> = (0..1234u64)
        .map(|i| LoggedDecision {
            at: Timestamp(i * 1000),
            context: (i % 25) as u16,
            arm: (i % 9) as u16,
            propensity: 1.0 / 9.0,
            reward: (i % 2 == 0).then_some(0.5),
            setting: vec![i as u16 % 34, 3],
            clamped: i % 3 == 0,
        })
        .collect();
    let first = s.log_decisions(run, "camera", &rows).await.unwrap().unwrap();
    s.set_reward(first + 1, 0.25).await.unwrap();
    let back = s.decisions("camera", Some(run)).await.unwrap();
    assert_eq!(back.len(), rows.len());
    assert_eq!(back[1].reward, Some(0.25));
    assert_eq!(back[3].propensity, 1.0 / 9.0);
    assert_eq!(back[1233].context, (1233 % 25) as u16);
    assert!(s.decisions("camera", Some(run + 1)).await.unwrap().is_empty());
    // A propensity outside (0, 1] violates the schema: nothing of that batch is written.
    let bad = vec![LoggedDecision { propensity: 0.0, ..rows[0].clone() }, rows[1].clone()];
    assert!(s.log_decisions(run, "camera", &bad).await.is_err());
    assert_eq!(s.decisions("camera", None).await.unwrap().len(), rows.len());
    s.finish_run(run, "finished").await.unwrap();
    // OPE straight from the store: under a uniform logger every table is scored from its matches.
    let mut t = LookupTable::empty(25, 9);
    t.entries[0] = Some(entry(0, 0.5));
    let est = evaluate(&s.decisions("camera", None).await.unwrap(), &TablePolicy { table: &t, fallback: 4 });
    assert_eq!(est.n + est.skipped, rows.len());
    assert!(est.ips.is_finite());
}

/// `--db new/folder/run.db` works: the folder is made; a name with `?` or `#` is a file name, not
/// a URL; a folder that cannot be made is named in the error.
#[tokio::test]
async fn a_store_gets_its_folder_and_its_exact_file_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("runs/2026-12-17/a?b#c.db");
    let s = Store::open(&path).await.unwrap();
    s.register_policy("camera", "sim-camera", 25, 9).await.unwrap();
    s.pool().close().await;
    assert!(path.is_file(), "{} was not created", path.display());
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"not a folder").unwrap();
    let e = Store::open(&blocker.join("sub/x.db")).await.unwrap_err();
    assert!(matches!(e, StoreError::Folder { .. }), "{e}");
    assert!(e.to_string().contains(&blocker.join("sub").display().to_string()), "{e}");
}
