//! A physics-grounded phone-camera sensor. Constants are those of a phone-class main camera, fixed
//! here before any benchmark was run (see the README's "Camera simulator"):
//!
//! - optics: f/1.8, lens transmission 0.9, 74° horizontal field of view (a 24 mm-equivalent main
//!   camera);
//! - sensor (2×2-binned output pixels): full well 20 000 e⁻, read noise 2.0 e⁻ RMS, base ISO 50,
//!   10-bit ADC;
//! - sensitivity from the ISO 12232 saturation-based speed: at ISO S the sensor saturates at a
//!   focal-plane exposure of 78 / S lux·s, so at base ISO 1 lux·s yields `full_well · 50 / 78` e⁻;
//! - focal-plane illuminance of a Lambertian scene of reflectance ρ under illuminance E:
//!   `ρ · E · T / (4 N²)`.
//!
//! Rendering: motion blur on the linear scene (per layer: the background moves with the camera's
//! rotation, a near object also with parallax), then photo-electrons = ρ·E·T/(4N²)·t·k, shot noise
//! (Poisson, sampled by its normal approximation with variance = mean), full-well clipping, analog
//! gain = ISO / base ISO, read noise, ADC clipping and quantisation, and the sRGB curve. The blur
//! kernel is the product of a horizontal and a vertical box whose lengths are the motion's
//! components over the exposure (exact for axis-aligned motion). Deterministic for a seed.

use std::sync::LazyLock;

use ati_core::rng::Rng;

use crate::photo::{Frame, LinearImage, linear_to_srgb};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    pub f_number: f64,
    pub transmission: f64,
    pub hfov_deg: f64,
    pub full_well_e: f64,
    pub read_noise_e: f64,
    pub base_iso: f64,
    pub adc_bits: u32,
}

impl SensorModel {
    /// The phone-class main camera described in the module docs.
    pub const PHONE: SensorModel = SensorModel {
        f_number: 1.8,
        transmission: 0.9,
        hfov_deg: 74.0,
        full_well_e: 20_000.0,
        read_noise_e: 2.0,
        base_iso: 50.0,
        adc_bits: 10,
    };

    /// Photo-electrons per lux·second of focal-plane exposure (ISO 12232 saturation speed).
    pub fn electrons_per_lux_s(&self) -> f64 {
        self.full_well_e * self.base_iso / 78.0
    }

    /// Focal-plane illuminance per unit of scene illuminance for reflectance 1.
    pub fn focal_plane_factor(&self) -> f64 {
        self.transmission / (4.0 * self.f_number * self.f_number)
    }

    /// Mean photo-electrons for a pixel of reflectance `rho` (before clipping).
    pub fn electrons(&self, rho: f64, lux: f64, exposure_s: f64) -> f64 {
        rho * lux * self.focal_plane_factor() * exposure_s * self.electrons_per_lux_s()
    }

    /// Focal length in pixels for a frame `width` pixels wide.
    pub fn focal_px(&self, width: usize) -> f64 {
        (width as f64 / 2.0) / (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// The linear output value (0..1 of ADC full scale) of a noiseless pixel.
    pub fn expected_output(&self, rho: f64, lux: f64, exposure_s: f64, iso: f64) -> f64 {
        let e = self.electrons(rho, lux, exposure_s).min(self.full_well_e);
        (e * (iso / self.base_iso) / self.full_well_e).clamp(0.0, 1.0)
    }

    /// Inverts the model for scene illuminance, assuming an 18 % grey scene: the "estimated lux"
    /// of the QV, from a frame's mean linear output.
    pub fn estimate_lux(&self, mean_linear: f64, exposure_s: f64, iso: f64) -> f64 {
        let e = mean_linear * self.full_well_e / (iso / self.base_iso);
        e / (0.18 * self.focal_plane_factor() * exposure_s * self.electrons_per_lux_s())
    }
}

/// What the sensor was told to do for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capture {
    pub exposure_s: f64,
    pub iso: f64,
}

/// One depth layer of the scene at render resolution: linear reflectance, optional coverage, and
/// its image-plane motion in pixels per second.
#[derive(Debug, Clone)]
pub struct Layer {
    pub image: LinearImage,
    /// Coverage in [0, 1] per pixel; `None` = opaque.
    pub alpha: Option<Vec<f32>>,
    pub motion_px_s: (f64, f64),
}

/// 65 536 standard-normal samples, drawn once from a fixed seed; noise indexes into it.
static NORMALS: LazyLock<Vec<f32>> = LazyLock::new(|| {
    let mut rng = Rng::seed(0x5eed_0f_a7_1);
    (0..65_536).map(|_| rng.normal() as f32).collect()
});

impl SensorModel {
    /// Renders one frame of `layers` (bottom first) under `lux` with `capture`; `noise_seed` fixes
    /// the noise.
    pub fn render(&self, layers: &[Layer], lux: f64, capture: Capture, noise_seed: u64) -> Frame {
        let (w, h) = layers.first().map_or((0, 0), |l| (l.image.width, l.image.height));
        let mut scene = vec![0.0f32; w * h * 3];
        for layer in layers {
            let bx = (layer.motion_px_s.0 * capture.exposure_s).abs() as f32;
            let by = (layer.motion_px_s.1 * capture.exposure_s).abs() as f32;
            let mut img = layer.image.data.clone();
            match &layer.alpha {
                None => {
                    box_blur(&mut img, w, h, 3, bx, by);
                    scene.copy_from_slice(&img);
                }
                Some(a) => {
                    // Premultiplied: blur colour·α and α together, then composite over.
                    let mut a = a.clone();
                    for (px, al) in img.chunks_exact_mut(3).zip(&a) {
                        px.iter_mut().for_each(|c| *c *= al);
                    }
                    box_blur(&mut img, w, h, 3, bx, by);
                    box_blur(&mut a, w, h, 1, bx, by);
                    for ((s, c), al) in scene.chunks_exact_mut(3).zip(img.chunks_exact(3)).zip(&a) {
                        for k in 0..3 {
                            s[k] = s[k] * (1.0 - al) + c[k];
                        }
                    }
                }
            }
        }
        self.expose(&scene, w, h, lux, capture, noise_seed)
    }

    /// Photo-electrons, noise, gain, ADC and sRGB for a linear scene image.
    pub fn expose(&self, scene: &[f32], w: usize, h: usize, lux: f64, capture: Capture, noise_seed: u64) -> Frame {
        let dn_max = ((1u32 << self.adc_bits) - 1) as f32;
        let raw = self.expose_raw(scene, lux, capture, noise_seed);
        let rgb = raw.iter().map(|dn| linear_to_srgb(f32::from(*dn) / dn_max)).collect();
        Frame { width: w, height: h, rgb }
    }

    /// The ADC codes (0 ..= 2^bits − 1) of a linear scene image, before the sRGB curve.
    pub fn expose_raw(&self, scene: &[f32], lux: f64, capture: Capture, noise_seed: u64) -> Vec<u16> {
        let k = (lux * self.focal_plane_factor() * capture.exposure_s * self.electrons_per_lux_s()) as f32;
        let fw = self.full_well_e as f32;
        let gain = (capture.iso / self.base_iso) as f32;
        let read = self.read_noise_e as f32;
        let to_out = gain / fw; // electrons → fraction of ADC full scale
        let dn_max = ((1u32 << self.adc_bits) - 1) as f32;
        let normals = &*NORMALS;
        let mut rng = Rng::seed(noise_seed);
        let mut bits = 0u64;
        let mut left = 0u32;
        let mut normal = || {
            if left == 0 {
                bits = rng.next_u64();
                left = 4;
            }
            left -= 1;
            let i = (bits & 0xffff) as usize;
            bits >>= 16;
            normals[i]
        };
        scene
            .iter()
            .map(|rho| {
                let mean = rho.max(0.0) * k;
                let shot = (mean + mean.sqrt() * normal()).max(0.0);
                let e = shot.min(fw) + read * normal();
                (e * to_out * dn_max).round().clamp(0.0, dn_max) as u16
            })
            .collect()
    }
}

/// In-place box blur of an interleaved image with `ch` channels: horizontal length `lx`, vertical
/// `ly` pixels (fractional lengths are exact: the box integrates the piecewise-constant image).
pub fn box_blur(img: &mut [f32], w: usize, h: usize, ch: usize, lx: f32, ly: f32) {
    let mut line = Vec::new();
    let mut prefix = Vec::new();
    if lx > 1e-3 && w > 1 {
        for y in 0..h {
            for c in 0..ch {
                line.clear();
                line.extend((0..w).map(|x| img[(y * w + x) * ch + c]));
                blur_line(&line, lx, &mut prefix, |x, v| img[(y * w + x) * ch + c] = v);
            }
        }
    }
    if ly > 1e-3 && h > 1 {
        for x in 0..w {
            for c in 0..ch {
                line.clear();
                line.extend((0..h).map(|y| img[(y * w + x) * ch + c]));
                blur_line(&line, ly, &mut prefix, |y, v| img[(y * w + x) * ch + c] = v);
            }
        }
    }
}

fn blur_line(f: &[f32], len: f32, prefix: &mut Vec<f32>, mut put: impl FnMut(usize, f32)) {
    let n = f.len();
    prefix.clear();
    prefix.push(0.0);
    let mut acc = 0.0f32;
    for v in f {
        acc += v;
        prefix.push(acc);
    }
    // Integral of the edge-extended signal from 0 to p.
    let integral = |p: f32| -> f32 {
        if p <= 0.0 {
            p * f[0]
        } else if p >= n as f32 {
            prefix[n] + (p - n as f32) * f[n - 1]
        } else {
            let i = p as usize;
            prefix[i] + (p - i as f32) * f[i]
        }
    };
    let half = len / 2.0;
    for i in 0..n {
        let c = i as f32 + 0.5;
        put(i, (integral(c + half) - integral(c - half)) / len);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_blur_preserves_mean_and_spreads_an_edge_by_its_length() {
        let w = 64;
        let mut img: Vec<f32> = (0..w).map(|x| if x >= 32 { 1.0 } else { 0.0 }).collect();
        let before: f32 = img.iter().sum();
        box_blur(&mut img, w, 1, 1, 10.0, 0.0);
        let after: f32 = img.iter().sum();
        assert!((before - after).abs() < 1e-3);
        // The ramp spans 10 pixels: from 27 to 37.
        assert!(img[26] < 1e-6 && img[37] > 1.0 - 1e-6, "{:?}", &img[24..40]);
        assert!((img[31] - 0.45).abs() < 1e-5 && (img[32] - 0.55).abs() < 1e-5);
    }

    #[test]
    fn sensitivity_follows_iso_12232() {
        let m = SensorModel::PHONE;
        // At base ISO, 78/50 lux·s at the focal plane saturates the full well.
        let lux_s = 78.0 / 50.0;
        let e = lux_s * m.electrons_per_lux_s();
        assert!((e - m.full_well_e).abs() < 1e-6);
        // Estimated lux inverts the forward model for an 18 % grey scene.
        let y = m.expected_output(0.18, 150.0, 1.0 / 60.0, 324.0);
        assert!((m.estimate_lux(y, 1.0 / 60.0, 324.0) - 150.0).abs() < 1e-6);
    }
}
