//! Writes every lap of a bench run to the store (laps, their frames, and L2's decisions with
//! propensities), in one transaction per few hundred laps.

use ati_camera::experiment::{Inference, LapRecord};
use ati_core::Timestamp;
use ati_core::router::lap::LapRule;
use sqlx::Row;

use super::laps::LapsRun;
use crate::store::{LoggedDecision, Store, StoreError};

const LAPS_PER_TX: usize = 200;

pub async fn record(store: &Store, run: &LapsRun, rule: &LapRule) -> Result<(), StoreError> {
    let rig = &run.rig;
    let names = &run.class_names;
    let label = |c: usize| names.get(c).cloned().unwrap_or_default();
    for chunk in run.laps.chunks(LAPS_PER_TX) {
        let mut tx = store.pool().begin().await?;
        for (phase, lap) in chunk {
            let scene = &run.scenes[lap.scene];
            let outcomes: serde_json::Map<String, serde_json::Value> = Inference::ALL
                .iter()
                .map(|inf| {
                    let o = rig.outcome(scene, lap, *inf, rule);
                    let v = serde_json::json!({
                        "label": o.prediction.map(|p| label(p.class)), "confidence": o.prediction.map(|p| p.confidence),
                        "correct": o.correct, "l4_called": o.l4_called, "decision_s": o.decision_s,
                    });
                    (inf.name().to_string(), v)
                })
                .collect();
            let (exp, iso) = lap.mean_setting();
            let id: i64 = sqlx::query(
                "INSERT INTO laps (run_id, phase, sensing, scene, lap, light, best_frame, l3_label, l3_conf, best_laplacian_var, \
                 l4_best_label, l4_best_conf, l4_sharpest_label, l4_sharpest_conf, l2_context, l2_arm, l2_propensity, l2_reward, \
                 mean_exposure_s, mean_iso, outcomes) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?) RETURNING id",
            )
            .bind(run.run_id)
            .bind(phase)
            .bind(lap.sensing.name())
            .bind(&scene.name)
            .bind(lap.lap as i64)
            .bind(if lap.light == ati_camera::track::Light::Bright { "bright" } else { "dark" })
            .bind(lap.best.map(|b| i64::from(b.0)))
            .bind(lap.best.map(|b| label(b.1.class)))
            .bind(lap.best.map(|b| f64::from(b.1.confidence)))
            .bind(lap.best.map(|b| b.2))
            .bind(lap.l4_best.map(|p| label(p.class)))
            .bind(lap.l4_best.map(|p| f64::from(p.confidence)))
            .bind(lap.l4_sharpest.map(|p| label(p.1.class)))
            .bind(lap.l4_sharpest.map(|p| f64::from(p.1.confidence)))
            .bind(lap.l2.map(|r| i64::from(r.context)))
            .bind(lap.l2.map(|r| i64::from(r.arm)))
            .bind(lap.l2.map(|r| r.propensity))
            .bind(lap.l2.and_then(|r| r.reward))
            .bind(exp)
            .bind(iso)
            .bind(serde_json::Value::Object(outcomes).to_string())
            .fetch_one(&mut *tx)
            .await?
            .get(0);
            let mut qb = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                "INSERT INTO lap_frames (lap_id, frame, t_s, lux, acc, gyro, exposure_s, iso, clamped, visible, qv, l3_label, l3_conf) ",
            );
            qb.push_values(&lap.frames, |mut b, f| {
                b.push_bind(id)
                    .push_bind(i64::from(f.index))
                    .push_bind(f.t_s)
                    .push_bind(f.lux_reading)
                    .push_bind(f.acc)
                    .push_bind(f.gyro)
                    .push_bind(f.exposure_s)
                    .push_bind(f.iso)
                    .push_bind(f.clamped)
                    .push_bind(f.visible)
                    .push_bind(f.qv.map(|q| serde_json::to_string(&q).unwrap_or_default()))
                    .push_bind(f.l3.map(|(c, _)| label(c)))
                    .push_bind(f.l3.map(|(_, p)| f64::from(p)));
            });
            if !lap.frames.is_empty() {
                qb.build().execute(&mut *tx).await?;
            }
        }
        tx.commit().await?;
    }
    // L2's choices, with propensities, as decisions of the modality `bench:camera`.
    let decisions: Vec<LoggedDecision> = run
        .laps
        .iter()
        .filter_map(|(_, lap): &(String, LapRecord)| {
            let r = lap.l2?;
            Some(LoggedDecision {
                at: Timestamp::from_secs_f64(lap.frames.first().map_or(0.0, |f| f.t_s)),
                context: r.context,
                arm: r.arm,
                propensity: r.propensity,
                reward: r.reward,
                setting: Vec::new(),
                clamped: lap.frames.iter().any(|f| f.clamped),
            })
        })
        .collect();
    store.log_decisions(run.run_id, "bench:camera", &decisions).await?;
    Ok(())
}
