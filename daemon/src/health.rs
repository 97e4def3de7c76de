//! Health per modality: a modality serves while its backend's link is up (a backend that has
//! one), its readings are fresh and L3 is not failing. A watcher judges every modality every
//! [`EVERY`], sets gRPC health's service `ati.{modality}` (SERVING / NOT_SERVING), logs and
//! counts each transition; `/readyz` is every modality serving and the store writable.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use tokio::sync::watch;
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::hub::{Hub, Modality};

/// How often the watcher judges.
pub const EVERY: Duration = Duration::from_millis(200);
/// Readings are stale after this many of the modality's periods without an enforced frame, and
/// never sooner than [`STALE_MIN`]: a loop that skips a few ticks under load is not down.
pub const STALE_PERIODS: u32 = 10;
pub const STALE_MIN: Duration = Duration::from_secs(1);
/// L3 is failing after this many inferences in a row failed.
pub const L3_FAILURES: u64 = 3;

/// The gRPC health service name of a modality.
pub fn service(modality: &str) -> String {
    format!("ati.{modality}")
}

/// What the judgement reads.
#[derive(Debug, Clone, Copy)]
pub struct Signs {
    /// Since the hub started, ms.
    pub now_ms: u64,
    /// When the loop last enforced a frame (ms since the hub started), if it has.
    pub last_frame_ms: Option<u64>,
    pub period: Duration,
    pub link_up: Option<bool>,
    /// Since the device last sent a reading, ms (a backend that holds readings while it is silent).
    pub device_silent_ms: Option<u64>,
    pub l3_failures_in_a_row: u64,
}

/// `None` while serving, else why not.
pub fn judge(s: Signs) -> Option<String> {
    if s.link_up == Some(false) {
        return Some("the device's link is down".into());
    }
    let stale = (s.period * STALE_PERIODS).max(STALE_MIN).as_millis() as u64;
    if let Some(t) = s.device_silent_ms.filter(|t| *t > stale) {
        return Some(format!("readings stale: the device sent nothing for {t} ms (limit {stale} ms)"));
    }
    match s.last_frame_ms {
        None => return Some("no frame enforced yet".into()),
        Some(t) if s.now_ms.saturating_sub(t) > stale => {
            return Some(format!("readings stale: no frame enforced for {} ms (limit {stale} ms)", s.now_ms - t));
        }
        _ => {}
    }
    (s.l3_failures_in_a_row >= L3_FAILURES)
        .then(|| format!("L3 failing: the last {} inferences failed", s.l3_failures_in_a_row))
}

fn signs(hub: &Hub, m: &Modality) -> Signs {
    Signs {
        now_ms: hub.uptime_ms(),
        last_frame_ms: m.last_frame_ms(),
        period: m.runtime.caps.period,
        link_up: m.runtime.gauges().and_then(|g| g.link_up()),
        device_silent_ms: m.runtime.gauges().and_then(|g| g.readings_age()).map(|d| d.as_millis() as u64),
        l3_failures_in_a_row: m.l3_failures_in_a_row(),
    }
}

/// Judges every modality until `stop` turns true; `reporter` is gRPC health's, when gRPC serves.
pub async fn watch(hub: Arc<Hub>, reporter: Option<HealthReporter>, mut stop: watch::Receiver<bool>) {
    let mut tick = tokio::time::interval(EVERY);
    let mut first = true;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => return,
        }
        for m in hub.modalities() {
            let verdict = judge(signs(&hub, m));
            let changed = m.judge_health(verdict.clone());
            if !changed && !first {
                continue;
            }
            let serving = verdict.is_none();
            if !first {
                let c = if serving { &m.counters.health_to_serving } else { &m.counters.health_to_not_serving };
                c.fetch_add(1, Ordering::Relaxed);
                match &verdict {
                    None => tracing::info!(modality = %m.name, "serving again"),
                    Some(why) => tracing::warn!(modality = %m.name, reason = %why, "not serving"),
                }
            }
            if let Some(r) = &reporter {
                r.set_service_status(
                    service(&m.name),
                    if serving { ServingStatus::Serving } else { ServingStatus::NotServing },
                )
                .await;
            }
        }
        first = false;
    }
}

/// `/readyz`: `None` when every modality serves and the store takes writes, else the reasons.
pub fn not_ready(hub: &Hub) -> Option<Vec<String>> {
    let mut why: Vec<String> =
        hub.modalities().iter().filter_map(|m| m.health().map(|r| format!("{}: {r}", m.name))).collect();
    if !hub.decisions().stats().writable {
        why.push("store: decision batches cannot be written".into());
    }
    (!why.is_empty()).then_some(why)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fresh() -> Signs {
        Signs {
            now_ms: 10_000,
            last_frame_ms: Some(9_990),
            period: Duration::from_millis(33),
            link_up: None,
            device_silent_ms: None,
            l3_failures_in_a_row: 0,
        }
    }

    #[test]
    fn a_fresh_modality_serves() {
        assert_eq!(judge(fresh()), None);
        assert_eq!(judge(Signs { link_up: Some(true), ..fresh() }), None);
    }

    #[test]
    fn each_sign_of_trouble_is_named() {
        assert_eq!(judge(Signs { link_up: Some(false), ..fresh() }).as_deref(), Some("the device's link is down"));
        // A device that fell silent while its loop holds readings (a stalled phone agent).
        assert_eq!(judge(Signs { device_silent_ms: Some(1_000), ..fresh() }), None);
        assert_eq!(
            judge(Signs { device_silent_ms: Some(1_001), ..fresh() }).as_deref(),
            Some("readings stale: the device sent nothing for 1001 ms (limit 1000 ms)")
        );
        assert_eq!(judge(Signs { last_frame_ms: None, ..fresh() }).as_deref(), Some("no frame enforced yet"));
        // 30 fps: 10 periods is 333 ms, so the 1 s floor decides.
        assert_eq!(judge(Signs { last_frame_ms: Some(9_000), ..fresh() }), None);
        let stale = judge(Signs { last_frame_ms: Some(8_999), ..fresh() }).unwrap();
        assert!(stale.starts_with("readings stale: no frame enforced for 1001 ms (limit 1000 ms)"), "{stale}");
        // A slow modality (1 Hz): 10 periods.
        assert_eq!(judge(Signs { last_frame_ms: Some(1_000), period: Duration::from_secs(1), ..fresh() }), None);
        assert!(judge(Signs { l3_failures_in_a_row: 2, ..fresh() }).is_none());
        assert_eq!(
            judge(Signs { l3_failures_in_a_row: 3, ..fresh() }).as_deref(),
            Some("L3 failing: the last 3 inferences failed")
        );
    }
}
