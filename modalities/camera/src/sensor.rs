//! A physics-grounded phone-camera sensor. Constants are those of a phone-class main camera (the
//! Galaxy S25's 50 MP main camera read out 2×2-binned), fixed before any benchmark was run (see the
//! docs/design/camera-simulator.md):
//!
//! - optics: f/1.8, lens transmission 0.9, 74° horizontal field of view (a 24 mm-equivalent main
//!   camera);
//! - sensor (2×2-binned pixels): full well 20 000 e⁻, read noise 2.0 e⁻ RMS, base ISO 50, 10-bit
//!   ADC, a binned readout of 4080 × 3060 pixels (12.5 MP);
//! - sensitivity from the ISO 12232 saturation-based speed: at ISO S the sensor saturates at a
//!   focal-plane exposure of 78 / S lux·s, so at base ISO 1 lux·s yields `full_well · 50 / 78` e⁻;
//! - focal-plane illuminance of a Lambertian scene of reflectance ρ under illuminance E:
//!   `ρ · E · T / (4 N²)`.
//!
//! **Pixel pipeline.** A phone delivers a 320×240 analysis stream by scaling the binned readout
//! down; each output pixel is the area average of the N = (4080 / (w·z)) · (3060 / (h·z)) binned
//! pixels it covers (N ≈ 163 at 320×240, 41 at 640×480, and N / z² for a crop of factor z, see
//! [`SensorModel::pixels_per_output`]). No other ISP denoising is modelled: the scaler's average
//! is the dominant noise reduction at analysis resolution, and a spatial denoiser would trade
//! sharpness for noise in a way this model could only guess. Per output pixel: photo-electrons
//! e = ρ·E·T/(4N_f²)·k per binned pixel, averaged over N pixels, with shot, read and ADC
//! quantisation noise each averaged: σ² = (e + σ_read² + q²/12) / N, q = full well / (gain ·
//! 2^bits) electrons (normal approximation, deterministic for a seed); clipped at the full well
//! and at the ADC's full scale; gain = ISO / base ISO; then the sRGB curve at the ISP's 12-bit
//! precision.
//!
//! Rendering: motion blur on the linear scene (per layer: the background moves with the camera's
//! rotation, a near object also with parallax), then the pixel pipeline above. The blur kernel is
//! the product of a horizontal and a vertical box whose lengths are the motion's components over
//! the exposure (exact for axis-aligned motion). Blur integrated during the exposure stays in the
//! frame whatever happens to the frame afterwards (stabilisation, cropping).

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
    /// The binned readout the output stream is scaled from, pixels.
    pub readout: (u32, u32),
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
        readout: (4080, 3060),
    };

    /// Binned pixels averaged into one pixel of a `width`×`height` output that shows 1/`crop` of
    /// the field of view per axis (`crop` = 1: the whole field); at least 1.
    pub fn pixels_per_output(&self, width: usize, height: usize, crop: f64) -> f64 {
        let crop = crop.max(1.0);
        let along = |readout: u32, out: usize| f64::from(readout) / crop / out.max(1) as f64;
        (along(self.readout.0, width) * along(self.readout.1, height)).max(1.0)
    }

    /// The ADC step in electrons at `iso`.
    pub fn quantum_e(&self, iso: f64) -> f64 {
        self.full_well_e / ((iso / self.base_iso) * f64::from((1u32 << self.adc_bits) - 1))
    }

    /// Noise σ of one output pixel in electrons (per binned pixel, after averaging `pixels` of
    /// them) for a mean of `electrons` per binned pixel at `iso`.
    pub fn output_noise_e(&self, electrons: f64, iso: f64, pixels: f64) -> f64 {
        let q = self.quantum_e(iso);
        ((electrons.max(0.0) + self.read_noise_e * self.read_noise_e + q * q / 12.0) / pixels.max(1.0)).sqrt()
    }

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

/// The sRGB curve on 4096 linear levels (the ISP's output precision), to 8 bits.
static SRGB_12BIT: LazyLock<Vec<u8>> =
    LazyLock::new(|| (0..4096u32).map(|i| linear_to_srgb(i as f32 / 4095.0)).collect());

/// 65 536 standard-normal samples, drawn once from a fixed seed; noise indexes into it.
static NORMALS: LazyLock<Vec<f32>> = LazyLock::new(|| {
    let mut rng = Rng::seed(0x0005_eed0_fa71);
    (0..65_536).map(|_| rng.normal() as f32).collect()
});

impl SensorModel {
    /// Renders one frame of `layers` (bottom first, the bottom one opaque) under `lux` with
    /// `capture`, the frame showing 1/`crop` of the field per axis; `noise_seed` fixes the noise.
    /// The layers are consumed (blurred in place).
    pub fn render(&self, layers: Vec<Layer>, lux: f64, capture: Capture, crop: f64, noise_seed: u64) -> Frame {
        let (w, h) = layers.first().map_or((0, 0), |l| (l.image.width, l.image.height));
        let mut scene: Vec<f32> = Vec::new();
        for layer in layers {
            let bx = (layer.motion_px_s.0 * capture.exposure_s).abs() as f32;
            let by = (layer.motion_px_s.1 * capture.exposure_s).abs() as f32;
            let mut img = layer.image.data;
            match layer.alpha {
                None => {
                    box_blur(&mut img, w, h, 3, bx, by);
                    scene = img;
                }
                Some(mut a) => {
                    if scene.is_empty() {
                        scene = vec![0.0; w * h * 3];
                    }
                    // Premultiplied: blur colour·α and α together, then composite over.
                    for (px, al) in img.chunks_exact_mut(3).zip(&a) {
                        px.iter_mut().for_each(|c| *c *= al);
                    }
                    // Only the rows the object covers, plus the vertical blur, need blurring.
                    let margin = by.ceil() as usize + 2;
                    let first = a.chunks_exact(w.max(1)).position(|r| r.iter().any(|v| *v > 0.0)).unwrap_or(h);
                    let last = a.chunks_exact(w.max(1)).rposition(|r| r.iter().any(|v| *v > 0.0)).map_or(0, |l| l + 1);
                    if first >= last {
                        continue;
                    }
                    let rows = first.saturating_sub(margin)..(last + margin).min(h);
                    box_blur_rows(&mut img, w, h, 3, bx, by, rows.clone());
                    box_blur_rows(&mut a, w, h, 1, bx, by, rows.clone());
                    let (lo, hi) = (rows.start * w, rows.end * w);
                    for ((s, c), al) in scene[lo * 3..hi * 3]
                        .chunks_exact_mut(3)
                        .zip(img[lo * 3..hi * 3].chunks_exact(3))
                        .zip(&a[lo..hi])
                    {
                        for k in 0..3 {
                            s[k] = s[k] * (1.0 - al) + c[k];
                        }
                    }
                }
            }
        }
        self.expose(&scene, w, h, lux, capture, crop, noise_seed)
    }

    /// The pixel pipeline (module doc) and the sRGB curve for a linear scene image.
    #[allow(clippy::too_many_arguments)]
    pub fn expose(
        &self,
        scene: &[f32],
        w: usize,
        h: usize,
        lux: f64,
        capture: Capture,
        crop: f64,
        noise_seed: u64,
    ) -> Frame {
        let lut = &*SRGB_12BIT;
        let top = (lut.len() - 1) as f32;
        let lin = self.expose_linear(scene, w, h, lux, capture, crop, noise_seed);
        // Non-negative, so +0.5 and truncation round to nearest.
        let rgb = lin.iter().map(|v| lut[(v * top + 0.5) as usize]).collect();
        Frame { width: w, height: h, rgb }
    }

    /// The linear output (0..1 of the ADC's full scale) of each pixel of a linear scene image
    /// rendered at `w`×`h`, before the sRGB curve.
    #[allow(clippy::too_many_arguments)]
    pub fn expose_linear(
        &self,
        scene: &[f32],
        w: usize,
        h: usize,
        lux: f64,
        capture: Capture,
        crop: f64,
        noise_seed: u64,
    ) -> Vec<f32> {
        let k = (lux * self.focal_plane_factor() * capture.exposure_s * self.electrons_per_lux_s()) as f32;
        let fw = self.full_well_e as f32;
        let gain = (capture.iso / self.base_iso) as f32;
        let n = self.pixels_per_output(w, h, crop);
        let q = self.quantum_e(capture.iso);
        // σ² = e / N + (σ_read² + q²/12) / N, per output pixel in electrons.
        let (shot_per_e, floor) = ((1.0 / n) as f32, ((self.read_noise_e.powi(2) + q * q / 12.0) / n) as f32);
        let to_out = gain / fw; // electrons → fraction of ADC full scale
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
                let e = (mean + (mean * shot_per_e + floor).sqrt() * normal()).clamp(0.0, fw);
                (e * to_out).min(1.0)
            })
            .collect()
    }
}

/// In-place box blur of an interleaved image with `ch` channels: horizontal length `lx`, vertical
/// `ly` pixels (fractional lengths are exact: the box integrates the piecewise-constant image, with
/// the edges extended).
pub fn box_blur(img: &mut [f32], w: usize, h: usize, ch: usize, lx: f32, ly: f32) {
    box_blur_rows(img, w, h, ch, lx, ly, 0..h);
}

/// [`box_blur`] restricted to the rows `rows` — exact when the image is zero outside them, apart
/// from a margin of the vertical blur length, which the caller includes.
pub fn box_blur_rows(img: &mut [f32], w: usize, h: usize, ch: usize, lx: f32, ly: f32, rows: std::ops::Range<usize>) {
    let rows = rows.start.min(h)..rows.end.min(h);
    if rows.is_empty() || w == 0 {
        return;
    }
    let stride = w * ch;
    let mut prefix = Vec::new();
    if lx > 1e-3 && w > 1 {
        for y in rows.clone() {
            blur_row(&mut img[y * stride..(y + 1) * stride], w, ch, lx, &mut prefix);
        }
    }
    if ly > 1e-3 && rows.len() > 1 {
        blur_columns(&mut img[rows.start * stride..rows.end * stride], stride, rows.len(), ly, &mut prefix);
    }
}

/// A box of length `len` centred on each pixel, as weights on the prefix sums of a signal padded by
/// `pad` samples at each end: `out[i] = wb0·P[i+ib] + wb1·P[i+ib+1] − wa0·P[i+ia] − wa1·P[i+ia+1]`.
/// The fractional parts are the same for every pixel, so the filter is branch-free.
struct BoxTaps {
    pad: usize,
    ia: usize,
    ib: usize,
    wa: (f32, f32),
    wb: (f32, f32),
}

impl BoxTaps {
    fn new(len: f32) -> Self {
        let half = len / 2.0;
        let pad = half.ceil() as usize + 2;
        // Integral up to position p (in padded coordinates) = P[⌊p⌋] + frac(p)·(P[⌊p⌋+1] − P[⌊p⌋]).
        let a = pad as f32 + 0.5 - half;
        let b = pad as f32 + 0.5 + half;
        let (ia, ta) = (a.floor(), a - a.floor());
        let (ib, tb) = (b.floor(), b - b.floor());
        let inv = 1.0 / len;
        BoxTaps {
            pad,
            ia: ia as usize,
            ib: ib as usize,
            wa: ((1.0 - ta) * inv, ta * inv),
            wb: ((1.0 - tb) * inv, tb * inv),
        }
    }
}

fn blur_row(row: &mut [f32], w: usize, ch: usize, len: f32, pre: &mut Vec<f32>) {
    let t = BoxTaps::new(len);
    let n = w + 2 * t.pad;
    pre.clear();
    pre.resize(ch, 0.0);
    let mut acc = vec![0.0f32; ch];
    let first = &row[..ch];
    let last = &row[(w - 1) * ch..];
    let padded = std::iter::repeat_n(first, t.pad).chain(row.chunks_exact(ch)).chain(std::iter::repeat_n(last, t.pad));
    for px in padded.take(n) {
        for (a, v) in acc.iter_mut().zip(px) {
            *a += v;
        }
        pre.extend_from_slice(&acc);
    }
    apply_taps(row, pre, &t, ch);
}

/// `out[k] = wb0·P[k+ib] + wb1·P[k+ib+step] − wa0·P[k+ia] − wa1·P[k+ia+step]` over all of `out`.
fn apply_taps(out: &mut [f32], pre: &[f32], t: &BoxTaps, step: usize) {
    let len = out.len();
    let (ia, ib) = (t.ia * step, t.ib * step);
    let a0 = &pre[ia..ia + len];
    let a1 = &pre[ia + step..ia + step + len];
    let b0 = &pre[ib..ib + len];
    let b1 = &pre[ib + step..ib + step + len];
    for ((((o, a0), a1), b0), b1) in out.iter_mut().zip(a0).zip(a1).zip(b0).zip(b1) {
        *o = t.wb.0 * b0 + t.wb.1 * b1 - t.wa.0 * a0 - t.wa.1 * a1;
    }
}

/// Vertical pass: prefix sums down the columns, a whole row at a time (cache- and SIMD-friendly).
fn blur_columns(img: &mut [f32], stride: usize, n: usize, len: f32, pre: &mut Vec<f32>) {
    let t = BoxTaps::new(len);
    let m = n + 2 * t.pad;
    pre.clear();
    pre.resize((m + 1) * stride, 0.0);
    for y in 0..m {
        let src = y.saturating_sub(t.pad).min(n - 1);
        let (done, rest) = pre.split_at_mut((y + 1) * stride);
        let prev = &done[y * stride..];
        let cur = &mut rest[..stride];
        for ((o, p), v) in cur.iter_mut().zip(prev).zip(&img[src * stride..(src + 1) * stride]) {
            *o = p + v;
        }
    }
    for (y, row) in img[..n * stride].chunks_exact_mut(stride).enumerate() {
        apply_taps(row, &pre[y * stride..], &t, stride);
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
