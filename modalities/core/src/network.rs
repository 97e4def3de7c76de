//! Network conditions for escalation experiments (§6: routing under a varying network): a round
//! trip drawn from a log-normal distribution with a given mean and jitter (its standard
//! deviation), a loss probability, and a bandwidth that adds the payload's transfer time.
//! Written as `rtt=MS,jitter=MS,loss=P,bw=MBPS` (any subset; the rest default).

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::rng::Rng;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NetworkProfile {
    /// Mean round trip, ms.
    pub rtt_ms: f64,
    /// Standard deviation of the round trip, ms (0: constant).
    pub jitter_ms: f64,
    /// Probability that a request or its answer is lost.
    pub loss: f64,
    /// Uplink bandwidth, Mbit/s (0: unlimited).
    pub bandwidth_mbps: f64,
}

impl Default for NetworkProfile {
    fn default() -> Self {
        Self { rtt_ms: 100.0, jitter_ms: 0.0, loss: 0.0, bandwidth_mbps: 0.0 }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("network profile `{spec}`: {reason}")]
pub struct NetworkSpecError {
    pub spec: String,
    pub reason: String,
}

impl std::str::FromStr for NetworkProfile {
    type Err = NetworkSpecError;

    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |reason: String| NetworkSpecError { spec: spec.into(), reason };
        let mut p = Self::default();
        for part in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| err(format!("`{part}` is not key=value")))?;
            let x: f64 = v.trim().parse().map_err(|_| err(format!("`{v}` is not a number")))?;
            if !x.is_finite() || x < 0.0 {
                return Err(err(format!("{k} must be finite and >= 0, got {v}")));
            }
            match k.trim() {
                "rtt" => p.rtt_ms = x,
                "jitter" => p.jitter_ms = x,
                "loss" if x <= 1.0 => p.loss = x,
                "loss" => return Err(err(format!("loss is a probability, got {v}"))),
                "bw" => p.bandwidth_mbps = x,
                other => return Err(err(format!("unknown key `{other}` (rtt, jitter, loss, bw)"))),
            }
        }
        Ok(p)
    }
}

impl std::fmt::Display for NetworkProfile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "rtt={},jitter={},loss={},bw={}", self.rtt_ms, self.jitter_ms, self.loss, self.bandwidth_mbps)
    }
}

impl NetworkProfile {
    /// One exchange carrying `payload_bytes` up: its network time, or `None` if lost.
    pub fn sample(&self, payload_bytes: usize, rng: &mut Rng) -> Option<Duration> {
        if rng.f64() < self.loss {
            return None;
        }
        let rtt = if self.jitter_ms > 0.0 && self.rtt_ms > 0.0 {
            // Log-normal with the requested mean and standard deviation.
            let s2 = (1.0 + (self.jitter_ms / self.rtt_ms).powi(2)).ln();
            let mu = self.rtt_ms.ln() - s2 / 2.0;
            (mu + s2.sqrt() * rng.normal()).exp()
        } else {
            self.rtt_ms
        };
        let transfer =
            if self.bandwidth_mbps > 0.0 { payload_bytes as f64 * 8.0 / (self.bandwidth_mbps * 1e3) } else { 0.0 };
        Some(Duration::from_secs_f64((rtt + transfer) / 1e3))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_names_bad_parts() {
        let p: NetworkProfile = "rtt=80,jitter=20,loss=0.1,bw=10".parse().unwrap();
        assert_eq!(p, NetworkProfile { rtt_ms: 80.0, jitter_ms: 20.0, loss: 0.1, bandwidth_mbps: 10.0 });
        assert_eq!(p.to_string().parse::<NetworkProfile>().unwrap(), p);
        assert_eq!(
            "loss=2".parse::<NetworkProfile>().unwrap_err().to_string(),
            "network profile `loss=2`: loss is a probability, got 2"
        );
        assert!("rtt=-1".parse::<NetworkProfile>().is_err());
        assert!("latency=3".parse::<NetworkProfile>().unwrap_err().to_string().contains("unknown key `latency`"));
        assert!("rtt".parse::<NetworkProfile>().is_err());
    }

    #[test]
    fn samples_have_the_mean_jitter_loss_and_transfer_asked_for() {
        let p: NetworkProfile = "rtt=200,jitter=50,loss=0.2,bw=8".parse().unwrap();
        let mut rng = Rng::seed(9);
        let xs: Vec<Option<Duration>> = (0..20_000).map(|_| p.sample(100_000, &mut rng)).collect();
        let lost = xs.iter().filter(|x| x.is_none()).count() as f64 / xs.len() as f64;
        assert!((lost - 0.2).abs() < 0.02, "loss {lost}");
        // 100 kB at 8 Mbit/s = 100 ms on top of the round trip.
        let ms: Vec<f64> = xs.iter().flatten().map(|d| d.as_secs_f64() * 1e3 - 100.0).collect();
        let mean = ms.iter().sum::<f64>() / ms.len() as f64;
        let sd = (ms.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / ms.len() as f64).sqrt();
        assert!((mean - 200.0).abs() < 3.0 && (sd - 50.0).abs() < 3.0, "mean {mean} sd {sd}");
    }
}
