//! Rest detection and online gyro-bias estimation. Samples are grouped in blocks of `block_s`;
//! a block is at rest when the gyro's and the accelerometer's standard deviations are both small
//! (a constant bias does not look like motion), and each rest block pulls the bias estimate toward
//! that block's mean gyro reading.

use nalgebra::Vector3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestConfig {
    pub block_s: f64,
    /// Per-axis gyro standard deviation below which the device is still, rad/s.
    pub gyro_sd: f64,
    /// Accelerometer standard deviation bound, m/s².
    pub acc_sd: f64,
    /// Fraction of the way toward a rest block's mean per block.
    pub rate: f64,
    /// Bias magnitudes above this are not believed (a slow turn, not a bias), rad/s.
    pub max_bias: f64,
}

impl Default for RestConfig {
    fn default() -> Self {
        Self { block_s: 0.25, gyro_sd: 0.01, acc_sd: 0.08, rate: 0.2, max_bias: 0.1 }
    }
}

#[derive(Debug, Clone)]
pub struct GyroBias {
    pub cfg: RestConfig,
    bias: Vector3<f64>,
    n: u32,
    t0: Option<f64>,
    sum_g: Vector3<f64>,
    sum_g2: Vector3<f64>,
    sum_a: Vector3<f64>,
    sum_a2: Vector3<f64>,
    at_rest: bool,
    rest_blocks: u32,
}

impl GyroBias {
    pub fn new(cfg: RestConfig) -> Self {
        Self {
            cfg,
            bias: Vector3::zeros(),
            n: 0,
            t0: None,
            sum_g: Vector3::zeros(),
            sum_g2: Vector3::zeros(),
            sum_a: Vector3::zeros(),
            sum_a2: Vector3::zeros(),
            at_rest: false,
            rest_blocks: 0,
        }
    }

    pub fn bias(&self) -> Vector3<f64> {
        self.bias
    }

    /// Whether the last complete block was at rest.
    pub fn at_rest(&self) -> bool {
        self.at_rest
    }

    pub fn rest_blocks(&self) -> u32 {
        self.rest_blocks
    }

    /// Feeds one raw sample; returns the bias-corrected gyro.
    pub fn observe(&mut self, t_s: f64, gyro: &Vector3<f64>, acc: &Vector3<f64>) -> Vector3<f64> {
        let t0 = *self.t0.get_or_insert(t_s);
        self.n += 1;
        self.sum_g += gyro;
        self.sum_g2 += gyro.component_mul(gyro);
        self.sum_a += acc;
        self.sum_a2 += acc.component_mul(acc);
        if t_s - t0 >= self.cfg.block_s && self.n >= 4 {
            let n = f64::from(self.n);
            let sd = |s: &Vector3<f64>, s2: &Vector3<f64>| {
                (s2 / n - (s / n).component_mul(&(s / n))).map(|v| v.max(0.0).sqrt()).max()
            };
            let mean_g = self.sum_g / n;
            self.at_rest = sd(&self.sum_g, &self.sum_g2) < self.cfg.gyro_sd
                && sd(&self.sum_a, &self.sum_a2) < self.cfg.acc_sd
                && mean_g.norm() < self.cfg.max_bias;
            if self.at_rest {
                self.bias += self.cfg.rate * (mean_g - self.bias);
                self.rest_blocks += 1;
            }
            self.n = 0;
            self.t0 = None;
            self.sum_g = Vector3::zeros();
            self.sum_g2 = Vector3::zeros();
            self.sum_a = Vector3::zeros();
            self.sum_a2 = Vector3::zeros();
        }
        gyro - self.bias
    }
}
