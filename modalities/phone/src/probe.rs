//! `atid phone probe`: reach the agent as the backend would, report its hello and camera, ask
//! for one setting (or for the phone's own AE) and time the first frame that applied it.

use std::time::{Duration, Instant};

use crate::bridge::{self, Body, Camera, Frame, Hello};
use crate::link::{LinkConfig, LinkError, Wanted, handshake, reach};

/// What the probe asks the phone for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ask {
    /// One manual exposure and ISO.
    Manual(Wanted),
    /// The phone's own auto exposure (`CONTROL_AE_MODE_ON`), watched for `frames` frames after
    /// the first frame that runs it.
    Ae { frames: u64 },
}

#[derive(Debug)]
pub struct Probe {
    pub serial: String,
    pub hello: Hello,
    pub camera: Camera,
    /// The first frame, before the control.
    pub first: Option<Frame>,
    /// The first frame that applied the control, and how long after sending it.
    pub applied: Option<(Frame, Duration)>,
    /// With [`Ask::Ae`]: the frame `frames` after the first one under AE.
    pub settled: Option<Frame>,
    pub frames: u64,
    pub sensor_samples: u64,
}

/// Probes the agent: sends `ask` once, reads until a frame applies it (and, for AE, the frames
/// after it) or `limit` passes.
pub async fn probe(cfg: &LinkConfig, ask: Ask, limit: Duration) -> Result<Probe, LinkError> {
    let (serial, stream) = reach(cfg).await?;
    let (mut r, mut w) = stream.into_split();
    let (hello, camera) = handshake(&mut r, &mut w).await?;
    let limit_bytes = hello.max_message.clamp(1024, bridge::MAX_MESSAGE);
    let mut p =
        Probe { serial, hello, camera, first: None, applied: None, settled: None, frames: 0, sensor_samples: 0 };
    let deadline = Instant::now() + limit;
    let mut sent: Option<Instant> = None;
    let watch = match ask {
        Ask::Manual(_) => 0,
        Ask::Ae { frames } => frames,
    };
    let mut since = 0u64;
    while p.applied.is_none() || (watch > 0 && p.settled.is_none()) {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(next) = tokio::time::timeout(left, bridge::read(&mut r, limit_bytes)).await else { break };
        match next? {
            Some(Body::Frame(mut f)) => {
                p.frames += 1;
                let id = f.applied.as_ref().map_or(0, |a| a.control_id);
                if p.applied.is_some() {
                    since += 1;
                    if since >= watch {
                        f.data = Vec::new();
                        p.settled = Some(f);
                    }
                } else if let Some(at) = sent
                    && id >= 1
                {
                    f.data = Vec::new();
                    p.applied = Some((f, at.elapsed()));
                } else if p.first.is_none() {
                    f.data.truncate(0);
                    p.first = Some(f);
                    let c = match ask {
                        Ask::Manual(want) => Wanted { ae: false, ..want }.control(1),
                        Ask::Ae { .. } => Wanted { exposure_ns: 0, iso: 0, ae: true }.control(1),
                    };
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
