//! `atid phone probe`: reach the agent as the backend would, report its hello and camera, ask
//! for one setting and time the first frame that applied it.

use std::time::{Duration, Instant};

use crate::bridge::{self, Body, Camera, Control, Frame, Hello};
use crate::link::{LinkConfig, LinkError, Wanted, handshake, reach};

#[derive(Debug)]
pub struct Probe {
    pub serial: String,
    pub hello: Hello,
    pub camera: Camera,
    /// The first frame, before the control.
    pub first: Option<Frame>,
    /// The first frame that applied the control, and how long after sending it.
    pub applied: Option<(Frame, Duration)>,
    pub frames: u64,
    pub sensor_samples: u64,
}

/// Probes the agent: sends `want` once, reads until a frame applies it or `limit` passes.
pub async fn probe(cfg: &LinkConfig, want: Wanted, limit: Duration) -> Result<Probe, LinkError> {
    let (serial, stream) = reach(cfg).await?;
    let (mut r, mut w) = stream.into_split();
    let (hello, camera) = handshake(&mut r, &mut w).await?;
    let limit_bytes = hello.max_message.clamp(1024, bridge::MAX_MESSAGE);
    let mut p = Probe { serial, hello, camera, first: None, applied: None, frames: 0, sensor_samples: 0 };
    let deadline = Instant::now() + limit;
    let mut sent: Option<Instant> = None;
    while p.applied.is_none() {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(next) = tokio::time::timeout(left, bridge::read(&mut r, limit_bytes)).await else { break };
        match next? {
            Some(Body::Frame(mut f)) => {
                p.frames += 1;
                let id = f.applied.as_ref().map_or(0, |a| a.control_id);
                if let Some(at) = sent
                    && id >= 1
                {
                    f.data = Vec::new();
                    p.applied = Some((f, at.elapsed()));
                } else if p.first.is_none() {
                    f.data.truncate(0);
                    p.first = Some(f);
                    let c = Control { id: 1, exposure_ns: Some(want.exposure_ns), iso: Some(want.iso), ae: Some(false), ..Control::default() };
                    bridge::write(&mut w, Body::Control(c)).await?;
                    sent = Some(Instant::now());
                }
            }
            Some(Body::Sensor(_)) => p.sensor_samples += 1,
            Some(Body::Goodbye(g)) => return Err(bridge::BridgeError::Goodbye(g.reason).into()),
            Some(_) => {}
            None => break,
        }
    }
    let _ = bridge::write(&mut w, Body::Goodbye(bridge::Goodbye { reason: "probe done".into() })).await;
    Ok(p)
}
