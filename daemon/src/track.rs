//! A scripted reading source for the foundation loop: the paper's closed track as a deterministic
//! function of time — laps of `lap_s` seconds, alternating bright and dark light, cornering
//! rotation and chassis vibration. It stands in for the sensors until a modality backend supplies
//! real readings (the camera simulator drives the same signals).

use ati_core::envelope::Envelope;
use ati_core::rng::Rng;

pub struct ScriptedTrack {
    pub lap_s: f64,
    pub bright_lux: f64,
    pub dark_lux: f64,
    rng: Rng,
}

impl ScriptedTrack {
    pub fn new(seed: u64) -> Self {
        Self { lap_s: 3.0, bright_lux: 150.0, dark_lux: 10.0, rng: Rng::seed(seed) }
    }

    /// The lap number at time `t_s`.
    pub fn lap(&self, t_s: f64) -> u64 {
        (t_s / self.lap_s).max(0.0) as u64
    }

    /// One reading per signal of `env`, in its order and canonical units.
    pub fn readings(&mut self, env: &Envelope, t_s: f64) -> Vec<f64> {
        let phase = (t_s / self.lap_s).fract() * std::f64::consts::TAU;
        let lap = self.lap(t_s);
        env.signals()
            .iter()
            .map(|s| {
                let v = match s.name.as_str() {
                    "lux" => {
                        let base = if lap % 2 == 0 { self.bright_lux } else { self.dark_lux };
                        base * (1.0 + 0.05 * self.rng.normal())
                    }
                    "acc" => (1.2 + 0.8 * (2.0 * phase).sin().abs() + 0.3 * self.rng.normal()).abs(),
                    "gyro" => (0.4 + 0.5 * phase.sin().max(0.0) + 0.05 * self.rng.normal()).abs(),
                    _ => s.min,
                };
                v.clamp(s.min, s.max)
            })
            .collect()
    }
}
