//! The camera's quality vector: variance of the Laplacian of the 2×-downsampled grayscale frame
//! (raw, on the 8-bit scale, and normalised to [0, 1]), saturation and dark ratios, mean luminance,
//! and the illuminance estimated from the frame and its exposure.

use ati_core::{Metric, QualityVector};

use crate::photo::{Frame, srgb_to_linear_table};
use crate::sensor::{Capture, SensorModel};

/// Laplacian variance at which the normalised sharpness reaches 1 (log scale in between).
pub const SHARPNESS_FULL_SCALE: f64 = 1000.0;

/// Computes the QV of `frame`, taken with `capture`, reusing `scratch` for the grayscale buffer.
/// On x86-64 CPUs with AVX2 the same code is compiled with AVX2 enabled (identical results: no
/// float reassociation either way).
pub fn quality(frame: &Frame, capture: Capture, model: &SensorModel, scratch: &mut Vec<f32>) -> QualityVector {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { quality_avx2(frame, capture, model, scratch) };
    }
    quality_impl(frame, capture, model, scratch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn quality_avx2(frame: &Frame, capture: Capture, model: &SensorModel, scratch: &mut Vec<f32>) -> QualityVector {
    quality_impl(frame, capture, model, scratch)
}

/// The portable QV (what [`quality`] runs without AVX2); public for the benchmark.
#[doc(hidden)]
pub fn quality_portable(frame: &Frame, capture: Capture, model: &SensorModel, scratch: &mut Vec<f32>) -> QualityVector {
    quality_impl(frame, capture, model, scratch)
}

#[inline(always)]
fn quality_impl(frame: &Frame, capture: Capture, model: &SensorModel, scratch: &mut Vec<f32>) -> QualityVector {
    let (w, h) = (frame.width, frame.height);
    let (dw, dh) = (w / 2, h / 2);
    scratch.clear();
    scratch.resize(dw * dh, 0.0);
    let lut = srgb_to_linear_table();
    let (mut sat, mut dark, mut lin_sum) = (0u32, 0u32, 0.0f64);
    // Per full-resolution row: luma (BT.601 weights ×1024) and the brightest channel of each pixel,
    // in straight loops the compiler vectorises; then 2×2 box sums.
    let mut luma = [vec![0u32; w], vec![0u32; w]];
    let mut peak = vec![0u8; w];
    for (y, out) in scratch.chunks_exact_mut(dw.max(1)).enumerate().take(dh) {
        for (half, l) in luma.iter_mut().enumerate() {
            let row = &frame.rgb[(2 * y + half) * w * 3..][..w * 3];
            for ((o, m), px) in l.iter_mut().zip(peak.iter_mut()).zip(row.chunks_exact(3)) {
                let (r, g, b) = (u32::from(px[0]), u32::from(px[1]), u32::from(px[2]));
                *o = 306 * r + 601 * g + 117 * b;
                *m = px[0].max(px[1]).max(px[2]);
            }
            sat += peak[..2 * dw].iter().map(|m| u32::from(*m >= 250)).sum::<u32>();
            dark += peak[..2 * dw].iter().map(|m| u32::from(*m <= 5)).sum::<u32>();
        }
        let mut row_lin = 0.0f32;
        for ((o, a), b) in out.iter_mut().zip(luma[0].chunks_exact(2)).zip(luma[1].chunks_exact(2)) {
            let acc = a[0] + a[1] + b[0] + b[1];
            *o = acc as f32 * (1.0 / 4096.0);
            row_lin += lut[(acc >> 12) as usize];
        }
        lin_sum += f64::from(row_lin);
    }
    let n_full = (4 * dw * dh).max(1) as f64;
    // 4-neighbour Laplacian over the interior.
    let (mut s, mut s2, mut n) = (0.0f64, 0.0f64, 0u32);
    for y in 1..dh.saturating_sub(1) {
        let row = &scratch[y * dw..(y + 1) * dw];
        let up = &scratch[(y - 1) * dw..y * dw];
        let dn = &scratch[(y + 1) * dw..(y + 2) * dw];
        let (mut rs, mut rs2) = (0.0f32, 0.0f32);
        for x in 1..dw - 1 {
            let l = up[x] + dn[x] + row[x - 1] + row[x + 1] - 4.0 * row[x];
            rs += l;
            rs2 += l * l;
        }
        s += f64::from(rs);
        s2 += f64::from(rs2);
        n += (dw - 2) as u32;
    }
    let var = if n > 1 {
        let m = s / f64::from(n);
        (s2 / f64::from(n) - m * m).max(0.0)
    } else {
        0.0
    };
    let mean_lin = lin_sum / (dw * dh).max(1) as f64;
    QualityVector::new()
        .with(Metric::LaplacianVar, var)
        .with(Metric::Sharpness, normalised_sharpness(var))
        .with(Metric::SaturationRatio, f64::from(sat) / n_full)
        .with(Metric::DarkRatio, f64::from(dark) / n_full)
        .with(Metric::MeanLuminance, mean_lin)
        .with(Metric::EstimatedLux, model.estimate_lux(mean_lin, capture.exposure_s, capture.iso))
}

/// `ln(1 + var) / ln(1 + SHARPNESS_FULL_SCALE)`, clamped to [0, 1].
pub fn normalised_sharpness(var: f64) -> f64 {
    ((1.0 + var.max(0.0)).ln() / (1.0 + SHARPNESS_FULL_SCALE).ln()).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dispatched_and_the_portable_paths_agree_exactly() {
        let (w, h) = (224, 224);
        let mut x = 12345u32;
        let rgb: Vec<u8> = (0..w * h * 3)
            .map(|_| {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (x >> 16) as u8
            })
            .collect();
        let frame = Frame { width: w, height: h, rgb };
        let cap = Capture { exposure_s: 1.0 / 60.0, iso: 200.0 };
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let fast = quality(&frame, cap, &SensorModel::PHONE, &mut a);
        let portable = quality_portable(&frame, cap, &SensorModel::PHONE, &mut b);
        for m in Metric::ALL {
            assert_eq!(fast.get(*m).map(f64::to_bits), portable.get(*m).map(f64::to_bits), "{m:?}");
        }
        assert!(fast.get(Metric::SaturationRatio).is_some_and(|s| s > 0.0));
    }
}
