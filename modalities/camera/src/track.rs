//! The lap scenario of §4.1: a car circles a closed track (~3 s a lap, 30 fps) with a camera
//! looking sideways; once a lap one object passes through view. Per frame it gives the IMU and
//! light-sensor readings and the scene layers to render. Everything is a deterministic function of
//! (seed, lap), shared by every sensing strategy, so strategies see the same laps.

use std::f64::consts::{PI, TAU};

use ati_core::rng::Rng;

use crate::photo::LinearImage;
use crate::sensor::{Layer, SensorModel};

/// Lighting per lap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Light {
    Bright,
    Dark,
    /// Dark and bright alternate at the start of each lap (§5.5).
    Alternating,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackConfig {
    pub fps: f64,
    pub lap_s: f64,
    /// Track radius, m.
    pub radius_m: f64,
    pub bright_lux: f64,
    pub dark_lux: f64,
    /// Chassis vibration: angular rate RMS (rad/s) and acceleration RMS (m/s²).
    pub vibration_gyro: f64,
    pub vibration_acc: f64,
    /// Distance from the track to the object, m (drawn per lap in this range).
    pub object_distance_m: (f64, f64),
    /// Object height in the frame at 1 m, as a fraction of the frame height.
    pub object_height_at_1m: f64,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            fps: 30.0,
            lap_s: 3.0,
            radius_m: 0.5,
            bright_lux: 150.0,
            dark_lux: 10.0,
            vibration_gyro: 0.15,
            vibration_acc: 1.0,
            object_distance_m: (0.9, 1.3),
            object_height_at_1m: 0.8,
        }
    }
}

/// The sensor readings of one frame (what L1 and AE see) and the truth used to render it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameState {
    pub lap: u64,
    pub index: u32,
    pub t_s: f64,
    /// Light-sensor reading (with sensor noise) and the true illuminance.
    pub lux_reading: f64,
    pub lux: f64,
    /// |linear acceleration| and |angular rate| readings.
    pub acc: f64,
    pub gyro: f64,
    /// Angular rates (yaw, pitch), rad/s.
    pub yaw_rate: f64,
    pub pitch_rate: f64,
    /// Camera heading, rad.
    pub heading: f64,
}

/// One lap: frame states plus the object's placement.
#[derive(Debug, Clone)]
pub struct Lap {
    pub lap: u64,
    pub light: Light,
    pub frames: Vec<FrameState>,
    pub object_distance_m: f64,
    /// Heading at which the object is centred in view, rad.
    pub object_heading: f64,
    pub object_vertical: f64,
}

pub struct Track {
    pub cfg: TrackConfig,
    pub model: SensorModel,
    seed: u64,
    background: LinearImage,
}

impl Track {
    /// A track whose background panorama is rendered at `height` pixels for frames of `width`.
    pub fn new(cfg: TrackConfig, model: SensorModel, seed: u64, width: usize, height: usize) -> Self {
        let f = model.focal_px(width);
        let pano_w = (TAU * f).round() as usize;
        Self { cfg, model, seed, background: background(pano_w, height, seed) }
    }

    pub fn frames_per_lap(&self) -> u32 {
        (self.cfg.fps * self.cfg.lap_s).round() as u32
    }

    pub fn yaw_rate(&self) -> f64 {
        TAU / self.cfg.lap_s
    }

    /// Light of lap `lap` under `light`.
    pub fn lap_lux(&self, light: Light, lap: u64) -> f64 {
        match light {
            Light::Bright => self.cfg.bright_lux,
            Light::Dark => self.cfg.dark_lux,
            Light::Alternating => {
                if lap.is_multiple_of(2) {
                    self.cfg.dark_lux
                } else {
                    self.cfg.bright_lux
                }
            }
        }
    }

    /// Lap `lap` (deterministic for the track's seed).
    pub fn lap(&self, light: Light, lap: u64) -> Lap {
        let mut rng = Rng::seed(self.seed ^ lap.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0x1a9);
        let n = self.frames_per_lap();
        let (d0, d1) = self.cfg.object_distance_m;
        let distance = d0 + (d1 - d0) * rng.f64();
        let object_heading = PI + 0.3 * (rng.f64() - 0.5);
        let object_vertical = 0.15 * (rng.f64() - 0.5);
        let lux = self.lap_lux(light, lap);
        let omega = self.yaw_rate();
        let centripetal = omega * omega * self.cfg.radius_m;
        let frames = (0..n)
            .map(|i| {
                let t = f64::from(i) / self.cfg.fps;
                let yaw_rate = omega + self.cfg.vibration_gyro * rng.normal();
                let pitch_rate = self.cfg.vibration_gyro * rng.normal();
                let ax = centripetal + self.cfg.vibration_acc * rng.normal();
                let ay = self.cfg.vibration_acc * rng.normal();
                let lux_true = lux * (1.0 + 0.03 * rng.normal()).max(0.5);
                FrameState {
                    lap,
                    index: i,
                    t_s: lap as f64 * self.cfg.lap_s + t,
                    lux_reading: (lux_true * (1.0 + 0.05 * rng.normal())).max(0.0),
                    lux: lux_true,
                    acc: (ax * ax + ay * ay).sqrt(),
                    gyro: (yaw_rate * yaw_rate + pitch_rate * pitch_rate).sqrt(),
                    yaw_rate,
                    pitch_rate,
                    heading: omega * t,
                }
            })
            .collect();
        Lap { lap, light, frames, object_distance_m: distance, object_heading, object_vertical }
    }

    /// The scene layers of frame `f` of `lap` at `width`×`height`, and whether the object is
    /// (partly) in view. `zoom` > 1 narrows the field of view (EIS crop).
    pub fn layers(
        &self,
        lap: &Lap,
        f: &FrameState,
        photo: &LinearImage,
        width: usize,
        height: usize,
        zoom: f64,
    ) -> (Vec<Layer>, f64) {
        let fpx = self.model.focal_px(width) * zoom;
        let bg_scale = self.background.height as f64 / height as f64 / zoom;
        let base_f = self.model.focal_px(width);
        let mut bg = LinearImage::new(width, height);
        let cx = f.heading * base_f * (self.background.height as f64 / height as f64);
        // Bilinear taps per column (wrapping around the panorama) and per row, computed once.
        let (bw, bh) = (self.background.width, self.background.height);
        let cols: Vec<(usize, usize, f32)> = (0..width)
            .map(|x| {
                let sx = cx + (x as f64 + 0.5 - width as f64 / 2.0) * bg_scale - 0.5;
                let x0 = sx.floor();
                let i0 = (x0 as i64).rem_euclid(bw as i64) as usize;
                (i0 * 3, ((i0 + 1) % bw) * 3, (sx - x0) as f32)
            })
            .collect();
        let data = &self.background.data;
        for (y, out) in bg.data.chunks_exact_mut(width * 3).enumerate() {
            let sy =
                (bh as f64 / 2.0 + (y as f64 + 0.5 - height as f64 / 2.0) * bg_scale - 0.5).clamp(0.0, (bh - 1) as f64);
            let y0 = sy as usize;
            let y1 = (y0 + 1).min(bh - 1);
            let ay = (sy - y0 as f64) as f32;
            let (r0, r1) = (&data[y0 * bw * 3..(y0 + 1) * bw * 3], &data[y1 * bw * 3..(y1 + 1) * bw * 3]);
            for (px, &(i0, i1, ax)) in out.chunks_exact_mut(3).zip(&cols) {
                for k in 0..3 {
                    let top = r0[i0 + k] + (r0[i1 + k] - r0[i0 + k]) * ax;
                    let bot = r1[i0 + k] + (r1[i1 + k] - r1[i0 + k]) * ax;
                    px[k] = top + (bot - top) * ay;
                }
            }
        }
        let v_speed = self.yaw_rate() * self.cfg.radius_m;
        let bg_layer = Layer { image: bg, alpha: None, motion_px_s: (f.yaw_rate * fpx, f.pitch_rate * fpx) };
        // The object: angular offset from the view centre, plus parallax from the car's speed.
        let rel = f.heading - lap.object_heading;
        let parallax = 1.0 + v_speed / (self.yaw_rate() * lap.object_distance_m);
        let ox = width as f64 / 2.0 - rel * fpx * parallax;
        let oy = height as f64 * (0.5 + lap.object_vertical);
        let oh = height as f64 * zoom * self.cfg.object_height_at_1m / lap.object_distance_m;
        let ow = oh * photo.width as f64 / photo.height as f64;
        let (x0, y0) = (ox - ow / 2.0, oy - oh / 2.0);
        let mut img = LinearImage::new(width, height);
        let mut alpha = vec![0.0f32; width * height];
        let mut covered = 0usize;
        let sx = photo.width as f64 / ow;
        let sy = photo.height as f64 / oh;
        let (xa, xb) = (x0.floor().max(0.0) as usize, (x0 + ow).ceil().clamp(0.0, width as f64) as usize);
        let (ya, yb) = (y0.floor().max(0.0) as usize, (y0 + oh).ceil().clamp(0.0, height as f64) as usize);
        // Per column and per row: coverage of the pixel by the photo's rectangle (anti-aliased
        // edges) and the bilinear taps into the photo.
        let taps = |a: usize, b: usize, o: f64, len: f64, scale: f64, n: usize| -> Vec<(f32, usize, usize, f32)> {
            (a..b)
                .map(|i| {
                    let p = i as f64 + 0.5;
                    let cov = ((p + 0.5).min(o + len) - (p - 0.5).max(o)).clamp(0.0, 1.0) as f32;
                    let s = ((p - o) * scale - 0.5).clamp(0.0, (n - 1) as f64);
                    let i0 = s as usize;
                    (cov, i0, (i0 + 1).min(n - 1), (s - i0 as f64) as f32)
                })
                .collect()
        };
        let cols = taps(xa, xb, x0, ow, sx, photo.width);
        let rows = taps(ya, yb, y0, oh, sy, photo.height);
        let pw = photo.width;
        for (y, &(cy, r0, r1, ay)) in (ya..yb).zip(&rows) {
            if cy <= 0.0 {
                continue;
            }
            let (row0, row1) =
                (&photo.data[r0 * pw * 3..(r0 + 1) * pw * 3], &photo.data[r1 * pw * 3..(r1 + 1) * pw * 3]);
            for (x, &(cx_, c0, c1, ax)) in (xa..xb).zip(&cols) {
                let a = cx_ * cy;
                if a <= 0.0 {
                    continue;
                }
                let o = (y * width + x) * 3;
                for k in 0..3 {
                    let top = row0[c0 * 3 + k] + (row0[c1 * 3 + k] - row0[c0 * 3 + k]) * ax;
                    let bot = row1[c0 * 3 + k] + (row1[c1 * 3 + k] - row1[c0 * 3 + k]) * ax;
                    img.data[o + k] = top + (bot - top) * ay;
                }
                alpha[y * width + x] = a;
                covered += 1;
            }
        }
        let visible = covered as f64 / (ow * oh).max(1.0);
        let obj_layer =
            Layer { image: img, alpha: Some(alpha), motion_px_s: (f.yaw_rate * fpx * parallax, f.pitch_rate * fpx) };
        (vec![bg_layer, obj_layer], visible)
    }
}

/// A deterministic, low-contrast, wrapped value-noise panorama (a neutral track-side backdrop).
fn background(width: usize, height: usize, seed: u64) -> LinearImage {
    let mut rng = Rng::seed(seed ^ 0xb6);
    let cell = 24usize;
    let (gw, gh) = (width.div_ceil(cell) + 1, height.div_ceil(cell) + 2);
    let grid: Vec<f64> = (0..gw * gh).map(|_| rng.f64()).collect();
    let mut img = LinearImage::new(width, height);
    let gwrap = width.div_ceil(cell);
    for y in 0..height {
        for x in 0..width {
            let (fx, fy) = (x as f64 / cell as f64, y as f64 / cell as f64);
            let (ix, iy) = (fx as usize, fy as usize);
            let (ax, ay) = (fx - ix as f64, fy - iy as f64);
            let g = |i: usize, j: usize| grid[j * gw + (i % gwrap)];
            let top = g(ix, iy) * (1.0 - ax) + g(ix + 1, iy) * ax;
            let bot = g(ix, iy + 1) * (1.0 - ax) + g(ix + 1, iy + 1) * ax;
            let v = 0.10 + 0.10 * (top * (1.0 - ay) + bot * ay);
            let o = (y * width + x) * 3;
            img.data[o] = v as f32;
            img.data[o + 1] = (v * 0.95) as f32;
            img.data[o + 2] = (v * 0.9) as f32;
        }
    }
    img
}
