//! Values one modality publishes and another reads, by topic `"{modality}/{name}"`: the runtime
//! publishes every modality's validated readings (`imu/acc`, `imu/gyro`), backends publish raw
//! samples (`camera/imu_sample`). A read sees the latest value; there is no queue.

use std::collections::HashMap;
use std::sync::Mutex;

#[derive(Debug, Default)]
pub struct Bus {
    topics: Mutex<HashMap<String, Vec<f64>>>,
}

impl Bus {
    pub fn topic(modality: &str, name: &str) -> String {
        format!("{modality}/{name}")
    }

    /// Replaces the topic's value.
    pub fn publish(&self, topic: &str, values: &[f64]) {
        let mut t = self.topics.lock().unwrap_or_else(|p| p.into_inner());
        match t.get_mut(topic) {
            Some(v) => {
                v.clear();
                v.extend_from_slice(values);
            }
            None => {
                t.insert(topic.to_string(), values.to_vec());
            }
        }
    }

    /// Copies the topic's latest value into `out`; false if nothing was published yet.
    pub fn read_into(&self, topic: &str, out: &mut Vec<f64>) -> bool {
        let t = self.topics.lock().unwrap_or_else(|p| p.into_inner());
        match t.get(topic) {
            Some(v) => {
                out.clear();
                out.extend_from_slice(v);
                true
            }
            None => false,
        }
    }

    /// The topic's first value, if any.
    pub fn scalar(&self, topic: &str) -> Option<f64> {
        self.topics.lock().unwrap_or_else(|p| p.into_inner()).get(topic).and_then(|v| v.first().copied())
    }

    /// Takes the topic's value (a reader that must see each sample once).
    pub fn take(&self, topic: &str) -> Option<Vec<f64>> {
        self.topics.lock().unwrap_or_else(|p| p.into_inner()).remove(topic)
    }
}

/// The topic a backend publishes raw 3-axis IMU samples under (`{modality}/imu_sample`):
/// `[t_s, gyro_x, gyro_y, gyro_z, acc_x, acc_y, acc_z]`, rad/s and m/s², in the body frame
/// (x forward, y left, z up). A simulated IMU reads it.
pub const IMU_SAMPLE: &str = "imu_sample";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latest_value_wins_and_take_empties() {
        let b = Bus::default();
        let t = Bus::topic("imu", "gyro");
        assert_eq!(b.scalar(&t), None);
        b.publish(&t, &[1.0]);
        b.publish(&t, &[2.0, 3.0]);
        let mut out = Vec::new();
        assert!(b.read_into(&t, &mut out));
        assert_eq!(out, [2.0, 3.0]);
        assert_eq!(b.take(&t), Some(vec![2.0, 3.0]));
        assert_eq!(b.scalar(&t), None);
    }
}
