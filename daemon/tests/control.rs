//! The control plane's operations in-process, on a scripted source (no model needed) and a real
//! SQLite file: field-naming errors, all-or-nothing cell edits, learning from feedback, and
//! decisions logged with their propensities.

#![allow(clippy::unwrap_used)] // test and bench code: a failed unwrap is a failed run

use std::sync::Arc;

use ati_core::{Clock, SimClock, Timestamp};
use atid::config::Config;
use atid::control::{ApiError, CellEdit, DecideInput};
use atid::decisions::LogRow;
use atid::hub::Hub;
use atid::store::Store;
use tokio::sync::mpsc;

async fn hub(dir: &std::path::Path) -> (Arc<Hub>, mpsc::Receiver<LogRow>) {
    let mut cfg = Config::embedded().unwrap();
    cfg.modalities.truncate(1);
    cfg.modalities[0].source = toml::from_str(r#"kind = "scripted""#).unwrap();
    cfg.modalities[0].signals_from = None;
    let store = Store::open(&dir.join("ati.db")).await.unwrap();
    let bus = Arc::new(ati_runtime::Bus::default());
    let modalities = atid::serve::build_modalities(&cfg, &store, &bus).await.unwrap();
    let run = store.begin_run("test", None, "{}").await.unwrap();
    let clock: Arc<dyn Clock> = Arc::new(SimClock::new(Timestamp(5)));
    let (hub, rx) = Hub::new(modalities, store, clock, run, bus, &cfg, None);
    (Arc::new(hub), rx)
}

fn readings(lux: f64) -> DecideInput {
    DecideInput {
        readings: vec![("lux".into(), lux), ("acc".into(), 0.5), ("gyro".into(), 0.05)],
        ..DecideInput::default()
    }
}

fn field(e: ApiError) -> String {
    match e {
        ApiError::Invalid { field, .. } => field,
        other => panic!("expected an invalid-argument error, got {other}"),
    }
}

#[tokio::test]
async fn decide_names_the_bad_field_and_logs_good_decisions() {
    let dir = tempfile::tempdir().unwrap();
    let (hub, mut rx) = hub(dir.path()).await;
    let (i, m) = hub.modality("camera").unwrap();
    assert_eq!(field(hub.modality("sonar").err().expect("unknown modality")), "modality");
    assert_eq!(field(hub.decide(i, m, &readings(f64::NAN), None).unwrap_err()), "readings.lux");
    assert_eq!(field(hub.decide(i, m, &readings(-3.0), None).unwrap_err()), "readings.lux");
    let mut missing = readings(10.0);
    missing.readings.remove(1);
    assert_eq!(field(hub.decide(i, m, &missing, None).unwrap_err()), "readings.acc");
    let mut extra = readings(10.0);
    extra.readings.push(("sonar".into(), 1.0));
    assert_eq!(field(hub.decide(i, m, &extra, None).unwrap_err()), "readings.sonar");
    let mut bad_prev = readings(10.0);
    bad_prev.previous = vec![("exposure".into(), f64::INFINITY)];
    assert_eq!(field(hub.decide(i, m, &bad_prev, None).unwrap_err()), "previous.exposure");
    let mut frame = readings(10.0);
    frame.payload = Some(ati_core::escalation::Payload::Image { width: 4, height: 4, channels: 3, data: vec![0; 5] });
    assert_eq!(field(hub.decide(i, m, &frame, None).unwrap_err()), "payload", "a scripted source takes no payload");
    // Refused requests touched nothing: no decision was logged.
    assert!(rx.try_recv().is_err());

    let out = hub.decide(i, m, &readings(10.0), None).unwrap();
    let exposure = out.setting.iter().find(|k| k.name == "exposure").unwrap();
    assert!(exposure.value > 0.0 && exposure.value <= 0.25);
    assert!(out.propensity > 0.0 && out.propensity <= 1.0);
    let row = rx.try_recv().expect("the decision is queued for the store").row;
    assert_eq!((row.context, row.arm, row.propensity), (out.context, out.arm, out.propensity));
    // In bright light, faster rotation gives L1's rule (before L2's offsets) a shorter exposure.
    let base_exposure = |gyro: f64| {
        let mut r = readings(150.0);
        r.readings[2].1 = gyro;
        hub.decide(i, m, &r, None).unwrap().baseline.iter().find(|k| k.name == "exposure").unwrap().value
    };
    let (still, fast) = (base_exposure(0.05), base_exposure(3.0));
    assert!(fast < still, "faster motion, shorter exposure: {fast} vs {still}");
}

#[tokio::test]
async fn cell_edits_are_all_or_nothing_and_persist() {
    let dir = tempfile::tempdir().unwrap();
    let (hub, _rx) = hub(dir.path()).await;
    let (_, m) = hub.modality("camera").unwrap();
    let good = CellEdit { context: 3, arm: Some(2), clear: false, value: Some(0.4) };
    let bad = CellEdit { context: 3, arm: Some(9), clear: false, value: None };
    assert_eq!(field(hub.edit_cells(m, &[good.clone(), bad]).await.unwrap_err()), "cells[1].arm");
    assert!(!hub.table(m).cells[3].consolidated, "the good edit of a refused batch was not applied");
    let nan = CellEdit { value: Some(f64::NAN), ..good.clone() };
    assert_eq!(field(hub.edit_cells(m, &[nan]).await.unwrap_err()), "cells[0].value");
    let t = hub.edit_cells(m, &[good]).await.unwrap();
    assert!(t.cells[3].consolidated && t.cells[3].arm == 2);
    let stored = hub.store().load_table("camera", 25, 9).await.unwrap();
    assert_eq!(stored.get(3).map(|e| (e.arm, e.value)), Some((2, 0.4)));
    assert_eq!(field(hub.import(m, r#"{"contexts":2,"arms":9,"entries":[null,null]}"#).await.unwrap_err()), "json");
    hub.reset(m).await.unwrap();
    assert_eq!(hub.store().load_table("camera", 25, 9).await.unwrap().consolidated(), 0);
}

#[tokio::test]
async fn feedback_teaches_l2_until_consolidation() {
    let dir = tempfile::tempdir().unwrap();
    let (hub, _rx) = hub(dir.path()).await;
    let (_, m) = hub.modality("camera").unwrap();
    assert_eq!(field(hub.feedback(m, 0, 0, f64::NAN).unwrap_err()), "reward");
    assert_eq!(field(hub.feedback(m, 25, 0, 0.5).unwrap_err()), "context");
    assert_eq!(field(hub.feedback(m, 0, -1, 0.5).unwrap_err()), "arm");
    // Context 6: arm 7 clearly best.
    for round in 0..20 {
        for arm in 0..9 {
            let r = if arm == 7 { 0.9 } else { 0.2 } + 0.01 * f64::from(round % 3);
            hub.feedback(m, 6, arm, r).unwrap();
        }
    }
    let (added, t) = hub.consolidate(m).await.unwrap();
    assert_eq!(added, 1);
    assert_eq!((t.cells[6].consolidated, t.cells[6].arm), (true, 7));
}
