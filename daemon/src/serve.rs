//! `atid serve`: runs every configured modality's L1/L2 loop at 30 Hz on the injected clock (wall
//! time, or simulated time with `--sim-time` for a deterministic replay), logs decisions to the
//! store in batches, and on SIGINT/SIGTERM (or after `--duration`) flushes and exits 0.

use std::sync::Arc;
use std::time::Duration;

use ati_core::{Clock, SimClock, SystemClock, Timestamp};
use tracing::{info, warn};

use crate::config::Config;
use crate::runtime::ModalityRuntime;
use crate::store::{LoggedDecision, Store, StoreError};
use crate::track::ScriptedTrack;

pub const FRAME: Duration = Duration::from_nanos(33_333_333);

#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub duration: Option<Duration>,
    pub sim_time: bool,
}

#[derive(Debug, Default, Clone, PartialEq)]
pub struct Summary {
    /// Frames enforced by L1.
    pub frames: u64,
    /// L2 decisions logged (one per episode).
    pub decisions: u64,
    pub clamped: u64,
    pub reading_faults: u64,
    pub run: i64,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Spec(#[from] ati_core::SpecError),
}

/// Runs until `opts.duration` elapses on the loop's clock or a shutdown signal arrives.
pub async fn serve(cfg: &Config, store: &Store, opts: &ServeOptions) -> Result<Summary, ServeError> {
    let mut loops = Vec::new();
    for m in &cfg.modalities {
        let mut rt = ModalityRuntime::new(m)?;
        let b = &mut rt.l2.bandit;
        store.register_policy(&rt.name, rt.reflex.envelope().device(), b.contexts(), b.arms()).await?;
        let table = store.load_table(&rt.name, b.contexts(), b.arms()).await?;
        info!(modality = %rt.name, device = %rt.device_file, consolidated = table.consolidated(), mode = ?b.mode(), "modality ready");
        b.set_table(table).map_err(|source| StoreError::Shape { modality: rt.name.clone(), source })?;
        store.load_stats(&rt.name, b).await?;
        loops.push((rt, ScriptedTrack::new(m.seed), Vec::<LoggedDecision>::new()));
    }
    let config_json = serde_json::json!({ "modalities": cfg.modalities.iter().map(|m| &m.name).collect::<Vec<_>>() }).to_string();
    let run = store.begin_run("serve", None, &config_json).await?;
    let sim = opts.sim_time.then(|| SimClock::new(Timestamp::ZERO));
    let clock: Arc<dyn Clock> = match &sim {
        Some(s) => Arc::new(s.clone()),
        None => Arc::new(SystemClock::new()),
    };
    // Frame times are rounded to the nanosecond: stop within half a frame of the end.
    let end = opts.duration.map(|d| Timestamp::ZERO.after(d.saturating_sub(FRAME / 2)));
    let mut summary = Summary { run, ..Summary::default() };
    let mut ticker = tokio::time::interval(FRAME);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    let mut frame: u64 = 0;
    info!(run, sim_time = opts.sim_time, "serving; Ctrl-C to stop");
    loop {
        if sim.is_none() {
            tokio::select! {
                _ = ticker.tick() => {}
                _ = &mut shutdown => { info!("shutdown signal"); break; }
            }
        } else if frame % 300 == 0 {
            // Simulated time runs flat out; still yield so a signal can stop it.
            tokio::task::yield_now().await;
            if futures_ready(&mut shutdown).await {
                break;
            }
        }
        let now = clock.now();
        if end.is_some_and(|e| now > e) {
            break;
        }
        for (rt, track, pending) in &mut loops {
            let t = now.as_secs_f64();
            let values = track.readings(rt.reflex.envelope(), t);
            if frame > 0 && track.lap(t) != track.lap(t - FRAME.as_secs_f64()) {
                // No L3 yet in this loop: episodes end without a reward.
                if let Some(row) = rt.end_episode(None) {
                    pending.push(row);
                }
            }
            let Some(f) = rt.frame(now, &values) else { continue };
            if let Some(e) = &f.fault {
                warn!(modality = %rt.name, error = %e, "bad reading; holding the last good one");
            }
            summary.frames += 1;
            summary.clamped += u64::from(f.enforcement.was_clamped());
            if pending.len() >= 64 {
                summary.decisions += pending.len() as u64;
                store.log_decisions(run, &rt.name, pending).await?;
                pending.clear();
            }
        }
        frame += 1;
        if let Some(s) = &sim {
            s.advance(FRAME);
        }
    }
    for (rt, _, pending) in &mut loops {
        pending.extend(rt.end_episode(None));
        summary.decisions += pending.len() as u64;
        store.log_decisions(run, &rt.name, pending).await?;
        pending.clear();
        store.save_stats(&rt.name, &rt.l2.bandit).await?;
        let arms = rt.l2.arms.clone();
        store.save_table(&rt.name, rt.l2.bandit.table(), &|a| arms.offsets(a).to_vec()).await?;
        summary.reading_faults += rt.reading_faults;
    }
    store.finish_run(run, "finished").await?;
    store.checkpoint().await?;
    info!(?summary, "stopped");
    Ok(summary)
}

async fn futures_ready<F: std::future::Future<Output = ()> + Unpin>(f: &mut F) -> bool {
    tokio::select! {
        biased;
        _ = f => true,
        _ = std::future::ready(()) => false,
    }
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
