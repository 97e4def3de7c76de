//! The escalation interface (L3 → L4): `escalate(payload, budget)`. Answers are advisory: each
//! carries the originating frame's timestamp and is dropped when it comes back after its
//! time-to-live or the deadline, or after the scene has changed. L4 never touches a sensor.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::clock::Timestamp;

/// What is sent: as little as the question needs (e.g. a cropped ROI).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Payload {
    /// Interleaved 8-bit pixels, row-major.
    Image { width: u32, height: u32, channels: u8, data: Vec<u8> },
    /// A preprocessed tensor.
    Tensor { shape: Vec<u32>, data: Vec<f32> },
    /// Mono 16-bit PCM.
    Audio { sample_rate: u32, samples: Vec<i16> },
}

impl Payload {
    pub fn bytes(&self) -> usize {
        match self {
            Payload::Image { data, .. } => data.len(),
            Payload::Tensor { data, .. } => data.len() * 4,
            Payload::Audio { samples, .. } => samples.len() * 2,
        }
    }
    /// Checks that the declared shape matches the data.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Payload::Image { width, height, channels, data } => {
                let want = u64::from(*width) * u64::from(*height) * u64::from(*channels);
                if *channels == 0 || want != data.len() as u64 {
                    return Err(format!("image {width}×{height}×{channels} needs {want} bytes, got {}", data.len()));
                }
            }
            Payload::Tensor { shape, data } => {
                let want: u64 = shape.iter().map(|d| u64::from(*d)).product();
                if shape.is_empty() || want != data.len() as u64 {
                    return Err(format!("tensor of shape {shape:?} needs {want} values, got {}", data.len()));
                }
                if data.iter().any(|v| !v.is_finite()) {
                    return Err("tensor holds a non-finite value".into());
                }
            }
            Payload::Audio { sample_rate, samples } => {
                if *sample_rate == 0 || samples.is_empty() {
                    return Err("audio needs a sample rate and samples".into());
                }
            }
        }
        Ok(())
    }
}

/// How long and how much an escalation may take.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// The answer is useless after this instant.
    pub deadline: Timestamp,
    /// Largest payload allowed, bytes (0 = no limit).
    pub max_bytes: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EscalationRequest {
    pub id: u64,
    /// Capture time of the originating frame.
    pub origin: Timestamp,
    /// The scene the frame belongs to (lap, utterance, …); answers about an older scene are dropped.
    pub scene: u64,
    pub payload: Payload,
    pub budget: Budget,
    /// Oldest an answer may be, measured from `origin`.
    pub ttl: Duration,
}

/// L4's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Advice {
    pub request_id: u64,
    /// Echo of the request's origin timestamp.
    pub origin: Timestamp,
    pub label: String,
    pub confidence: f64,
    pub answered_at: Timestamp,
}

/// Why an answer was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub enum Dropped {
    #[error("answer for request {got} does not match request {want}")]
    Mismatched { want: u64, got: u64 },
    #[error("answer carries origin {got:?}, request was {want:?}")]
    WrongOrigin { want: Timestamp, got: Timestamp },
    #[error("late: {age_ms} ms after the frame, TTL {ttl_ms} ms")]
    Late { age_ms: u64, ttl_ms: u64 },
    #[error("arrived after the deadline")]
    PastDeadline,
    #[error("the scene changed ({then} → {now})")]
    SceneChanged { then: u64, now: u64 },
    #[error("confidence {0} is not in [0, 1]")]
    BadConfidence(f64),
}

impl EscalationRequest {
    /// Whether a round trip of `rtt + inference` started `now` can meet the deadline.
    pub fn feasible(&self, now: Timestamp, rtt: Duration, inference: Duration) -> bool {
        now.after(rtt).after(inference) <= self.budget.deadline
            && self.origin.after(self.ttl) >= now.after(rtt).after(inference)
    }

    /// Accepts `a` if it answers this request, arrived (`now`) within TTL and deadline, and the
    /// scene is still `scene_now`.
    pub fn accept(&self, a: Advice, now: Timestamp, scene_now: u64) -> Result<Advice, Dropped> {
        if a.request_id != self.id {
            return Err(Dropped::Mismatched { want: self.id, got: a.request_id });
        }
        if a.origin != self.origin {
            return Err(Dropped::WrongOrigin { want: self.origin, got: a.origin });
        }
        if !(0.0..=1.0).contains(&a.confidence) {
            return Err(Dropped::BadConfidence(a.confidence));
        }
        let age = now.since(self.origin);
        if age > self.ttl {
            return Err(Dropped::Late { age_ms: age.as_millis() as u64, ttl_ms: self.ttl.as_millis() as u64 });
        }
        if now > self.budget.deadline {
            return Err(Dropped::PastDeadline);
        }
        if scene_now != self.scene {
            return Err(Dropped::SceneChanged { then: self.scene, now: scene_now });
        }
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req() -> EscalationRequest {
        EscalationRequest {
            id: 7,
            origin: Timestamp(1_000_000_000),
            scene: 3,
            payload: Payload::Image { width: 2, height: 1, channels: 3, data: vec![0; 6] },
            budget: Budget { deadline: Timestamp(4_000_000_000), max_bytes: 0 },
            ttl: Duration::from_millis(2500),
        }
    }
    fn advice(at: u64) -> Advice {
        Advice {
            request_id: 7,
            origin: Timestamp(1_000_000_000),
            label: "orange".into(),
            confidence: 0.8,
            answered_at: Timestamp(at),
        }
    }

    #[test]
    fn late_stale_and_foreign_answers_are_dropped() {
        let r = req();
        assert!(r.accept(advice(0), Timestamp(3_000_000_000), 3).is_ok());
        assert!(matches!(r.accept(advice(0), Timestamp(3_600_000_000), 3), Err(Dropped::Late { .. })));
        assert!(matches!(r.accept(advice(0), Timestamp(2_000_000_000), 4), Err(Dropped::SceneChanged { .. })));
        let mut a = advice(0);
        a.request_id = 8;
        assert!(matches!(r.accept(a, Timestamp(2_000_000_000), 3), Err(Dropped::Mismatched { .. })));
        let mut a = advice(0);
        a.confidence = f64::NAN;
        assert!(matches!(r.accept(a, Timestamp(2_000_000_000), 3), Err(Dropped::BadConfidence(_))));
        let mut short = req();
        short.budget.deadline = Timestamp(1_500_000_000);
        assert_eq!(short.accept(advice(0), Timestamp(2_000_000_000), 3), Err(Dropped::PastDeadline));
    }

    #[test]
    fn feasibility_follows_the_paper_latencies() {
        let r = req();
        let now = Timestamp(1_000_000_000);
        assert!(r.feasible(now, Duration::from_millis(2220), Duration::ZERO));
        assert!(!r.feasible(now, Duration::from_millis(3100), Duration::ZERO));
    }

    #[test]
    fn payload_shapes_are_checked() {
        assert!(req().payload.validate().is_ok());
        assert!(Payload::Tensor { shape: vec![1, 3], data: vec![0.0; 2] }.validate().is_err());
        assert!(Payload::Image { width: 2, height: 2, channels: 3, data: vec![0; 6] }.validate().is_err());
    }
}
