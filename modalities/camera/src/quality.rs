//! The camera's quality vector: variance of the Laplacian of the 2×-downsampled grayscale frame
//! (raw, on the 8-bit scale), the sharpness (that variance less the part sensor noise alone
//! explains, normalised to [0, 1]), saturation and dark ratios, mean luminance, and the
//! illuminance estimated from the frame and its exposure.
//!
//! Noise inflates the Laplacian's variance: for white noise of variance σ² the 4-neighbour
//! Laplacian's variance is 20σ² (the kernel's squared weights sum to 20). σ is estimated from the
//! same grid with Immerkær's mask (Immerkær 1996, "Fast noise variance estimation"), which cancels
//! smooth structure: σ = √(π/2) · Σ|I ∗ N| / (6 (W − 2)(H − 2)), N = [1 −2 1; −2 4 −2; 1 −2 1].
//! Sharpness uses max(0, var − 20σ²), so a dark, high-gain frame does not look sharp for its
//! noise. (Edges also answer N, so σ errs high on busy frames and sharpness errs low: the
//! correction never rewards noise, at the price of under-rating texture.)
//!
//! Everything is computed from exact integer sums: BT.601 luma ×1024 summed over 2×2 blocks, the
//! Laplacian of that grid, a fixed-point sRGB → linear table looked up with the grid's top 8 bits,
//! and counts. So the result does not depend on summation order, and the SIMD path (x86-64 with
//! AVX2 and POPCNT) and the portable path agree bit for bit.

use ati_core::{Metric, QualityVector};

use crate::photo::{Frame, srgb_to_linear_table};
use crate::sensor::{Capture, SensorModel};

/// Laplacian variance at which the normalised sharpness reaches 1 (log scale in between).
pub const SHARPNESS_FULL_SCALE: f64 = 1000.0;

/// Reusable buffers for [`quality`]: the 2×2-summed luma grid.
#[derive(Debug, Default, Clone)]
pub struct QvScratch {
    luma: Vec<u32>,
}

/// The exact sums a QV is computed from.
#[derive(Debug, Default)]
struct Sums {
    saturated: u64,
    dark: u64,
    /// Σ over the grid of [`LINEAR_FIXED`]`[block luma >> 12]`.
    linear: u64,
    lap_sum: i64,
    lap_sq: u128,
    lap_n: u64,
    /// Σ |I ∗ N| over the grid's interior (Immerkær's mask).
    noise_abs: u64,
}

/// BT.601 luma weights ×1024 (they sum to 1024).
const WR: u32 = 306;
const WG: u32 = 601;
const WB: u32 = 117;
/// A pixel whose brightest channel is at or above this is saturated; at or below `DARK`, dark.
const SATURATED: u8 = 250;
const DARK: u8 = 5;
/// The scale of [`LINEAR_FIXED`].
const LINEAR_ONE: f64 = (1u64 << 31) as f64;

/// The sRGB → linear table in fixed point (×2^31, rounded), so that its sums are exact.
static LINEAR_FIXED: std::sync::LazyLock<[u32; 256]> =
    std::sync::LazyLock::new(|| srgb_to_linear_table().map(|l| (f64::from(l) * LINEAR_ONE).round() as u32));

/// Computes the QV of `frame`, taken with `capture`, reusing `scratch`.
pub fn quality(frame: &Frame, capture: Capture, model: &SensorModel, scratch: &mut QvScratch) -> QualityVector {
    let sums = sums(frame, scratch, simd_available());
    finish(&sums, noise_sd(&sums, frame), frame, capture, model)
}

/// The QV without SIMD (what [`quality`] runs where AVX2 is missing); for tests and benches.
#[doc(hidden)]
pub fn quality_portable(
    frame: &Frame,
    capture: Capture,
    model: &SensorModel,
    scratch: &mut QvScratch,
) -> QualityVector {
    let sums = sums(frame, scratch, false);
    finish(&sums, noise_sd(&sums, frame), frame, capture, model)
}

/// Immerkær's noise estimate on the luma grid, on the 8-bit scale (from the exact sum, so both
/// paths agree).
fn noise_sd(s: &Sums, frame: &Frame) -> f64 {
    let (dw, dh) = (frame.width / 2, frame.height / 2);
    if dw < 3 || dh < 3 {
        return 0.0;
    }
    let cells = ((dw - 2) * (dh - 2)) as f64;
    (std::f64::consts::FRAC_PI_2).sqrt() * s.noise_abs as f64 / (6.0 * cells) / 4096.0
}

/// Σ |I ∗ N| over columns `from..dw − 1` of a grid row (`r`, between `u` and `d`). A grid cell is
/// at most 4 · 1024 · 255 < 2^20 and |I ∗ N| ≤ 8 · that < 2^23, so an i32 holds it and 256 of
/// them fit a u32: the row is summed in runs of 256 columns, widened after each.
#[inline(always)]
fn immerkaer(u: &[u32], r: &[u32], d: &[u32], from: usize, dw: usize) -> u64 {
    let mut sum = 0u64;
    let mut x = from;
    while x + 1 < dw {
        let m = (dw - 1 - x).min(256);
        let (ul, uc, ur) = (&u[x - 1..][..m], &u[x..][..m], &u[x + 1..][..m]);
        let (rl, rc, rr) = (&r[x - 1..][..m], &r[x..][..m], &r[x + 1..][..m]);
        let (dl, dc, dr) = (&d[x - 1..][..m], &d[x..][..m], &d[x + 1..][..m]);
        let mut part = 0u32;
        for i in 0..m {
            let v = |row: &[u32]| row[i] as i32;
            let n = v(ul) + v(ur) + v(dl) + v(dr) + 4 * v(rc) - 2 * (v(uc) + v(dc) + v(rl) + v(rr));
            part += n.unsigned_abs();
        }
        sum += u64::from(part);
        x += m;
    }
    sum
}

fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

fn sums(frame: &Frame, scratch: &mut QvScratch, simd: bool) -> Sums {
    let (w, h) = (frame.width, frame.height);
    let (dw, dh) = (w / 2, h / 2);
    let grid = &mut scratch.luma;
    // Every cell is written below (no clearing pass), except when there is no frame to read.
    grid.resize(dw * dh, 0);
    if dw == 0 || dh == 0 || frame.rgb.len() < w * h * 3 {
        grid.fill(0);
        return Sums::default();
    }
    let lin = &*LINEAR_FIXED;
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is true only when AVX2 and POPCNT were detected (`simd_available`).
        return unsafe { x86::sums(&frame.rgb, w, grid, dw, lin) };
    }
    let _ = simd;
    let mut s = Sums::default();
    for (y, out) in grid.chunks_exact_mut(dw).enumerate() {
        box_rows(
            &frame.rgb[2 * y * w * 3..][..2 * dw * 3],
            &frame.rgb[(2 * y + 1) * w * 3..][..2 * dw * 3],
            out,
            lin,
            &mut s,
        );
    }
    for y in 1..dh - 1 {
        let (up, row, dn) = (&grid[(y - 1) * dw..], &grid[y * dw..], &grid[(y + 1) * dw..]);
        laplacian(up, row, dn, 1, dw, &mut s);
        s.noise_abs += immerkaer(up, row, dn, 1, dw);
    }
    s
}

fn finish(s: &Sums, noise_sd: f64, frame: &Frame, capture: Capture, model: &SensorModel) -> QualityVector {
    let (dw, dh) = (frame.width / 2, frame.height / 2);
    let n_full = (4 * dw * dh).max(1) as f64;
    let mean_lin = s.linear as f64 / LINEAR_ONE / (dw * dh).max(1) as f64;
    // The grid holds 2×2 sums of luma ×1024: 4096 × the 8-bit grayscale.
    let var = if s.lap_n > 1 {
        let n = s.lap_n as f64;
        let m = s.lap_sum as f64 / n;
        ((s.lap_sq as f64 / n - m * m) / (4096.0 * 4096.0)).max(0.0)
    } else {
        0.0
    };
    QualityVector::new()
        .with(Metric::LaplacianVar, var)
        .with(Metric::Sharpness, normalised_sharpness((var - 20.0 * noise_sd * noise_sd).max(0.0)))
        .with(Metric::SaturationRatio, s.saturated as f64 / n_full)
        .with(Metric::DarkRatio, s.dark as f64 / n_full)
        .with(Metric::MeanLuminance, mean_lin)
        .with(Metric::EstimatedLux, model.estimate_lux(mean_lin, capture.exposure_s, capture.iso))
}

/// Two full-resolution rows (`r0`, `r1`, RGB8) → one row of 2×2 luma sums (`out`); counts
/// saturated and dark pixels and sums the linear luminance.
#[inline(always)]
fn box_rows(r0: &[u8], r1: &[u8], out: &mut [u32], lin: &[u32; 256], s: &mut Sums) {
    for ((o, a), b) in out.iter_mut().zip(r0.chunks_exact(6)).zip(r1.chunks_exact(6)) {
        let mut acc = 0;
        for px in [&a[..3], &a[3..], &b[..3], &b[3..]] {
            acc += WR * u32::from(px[0]) + WG * u32::from(px[1]) + WB * u32::from(px[2]);
            let peak = px[0].max(px[1]).max(px[2]);
            s.saturated += u64::from(peak >= SATURATED);
            s.dark += u64::from(peak <= DARK);
        }
        *o = acc;
        s.linear += u64::from(lin[(acc >> 12) as usize]);
    }
}

/// The 4-neighbour Laplacian of a grid row (`row`, between `up` and `dn`) over columns
/// `from..dw - 1`.
#[inline(always)]
fn laplacian(up: &[u32], row: &[u32], dn: &[u32], from: usize, dw: usize, s: &mut Sums) {
    for x in from..dw - 1 {
        let l =
            i64::from(up[x]) + i64::from(dn[x]) + i64::from(row[x - 1]) + i64::from(row[x + 1]) - 4 * i64::from(row[x]);
        s.lap_sum += l;
        s.lap_sq += (l * l) as u128;
        s.lap_n += 1;
    }
}

/// The same sums with AVX2: 32 pixels of a row pair per step (two 16-pixel blocks, one per
/// 128-bit lane), 8 Laplacian columns per step; the ragged ends through the portable code.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::{DARK, SATURATED, Sums, WB, WG, WR, box_rows, immerkaer, laplacian};

    /// `pshufb` masks that gather channel `ch` of 16 RGB pixels from their `k`-th 16 bytes.
    const fn mask(ch: usize, k: usize) -> [u8; 16] {
        let mut m = [0x80u8; 16];
        let mut i = 0;
        while i < 16 {
            let src = 3 * i + ch;
            if src / 16 == k {
                m[i] = (src % 16) as u8;
            }
            i += 1;
        }
        m
    }
    static MASKS: [[u8; 16]; 9] =
        [mask(0, 0), mask(0, 1), mask(0, 2), mask(1, 0), mask(1, 1), mask(1, 2), mask(2, 0), mask(2, 1), mask(2, 2)];

    /// 16 bytes at `p` and 16 bytes at `p + 48` (the next block) in one register.
    #[target_feature(enable = "avx2,popcnt")]
    #[inline]
    unsafe fn load2(p: *const u8) -> __m256i {
        // SAFETY: the caller guarantees that 16 bytes at `p` and 16 at `p + 48` are readable.
        unsafe { _mm256_loadu2_m128i(p.add(48).cast(), p.cast()) }
    }

    /// Two 16-pixel blocks (96 bytes at `p`) → R, G, B (block 0 in the low lane, block 1 in the
    /// high lane); adds the saturated and dark pixel counts.
    #[target_feature(enable = "avx2,popcnt")]
    #[inline]
    unsafe fn channels(p: *const u8, m: &[__m256i; 9], s: &mut Sums) -> [__m256i; 3] {
        // SAFETY: the caller guarantees that 96 bytes from `p` are readable.
        let (a, b, c) = unsafe { (load2(p), load2(p.add(16)), load2(p.add(32))) };
        let ch = |k: usize| {
            _mm256_or_si256(
                _mm256_or_si256(_mm256_shuffle_epi8(a, m[3 * k]), _mm256_shuffle_epi8(b, m[3 * k + 1])),
                _mm256_shuffle_epi8(c, m[3 * k + 2]),
            )
        };
        let rgb = [ch(0), ch(1), ch(2)];
        let peak = _mm256_max_epu8(rgb[0], _mm256_max_epu8(rgb[1], rgb[2]));
        let sat = _mm256_cmpeq_epi8(_mm256_max_epu8(peak, _mm256_set1_epi8(SATURATED as i8)), peak);
        let dark = _mm256_cmpeq_epi8(_mm256_min_epu8(peak, _mm256_set1_epi8(DARK as i8)), peak);
        s.saturated += u64::from(_mm256_movemask_epi8(sat).count_ones());
        s.dark += u64::from(_mm256_movemask_epi8(dark).count_ones());
        rgb
    }

    #[target_feature(enable = "avx2,popcnt")]
    #[inline]
    fn lanes(v: __m256i) -> [u64; 4] {
        let mut out = [0u64; 4];
        // SAFETY: `out` is 32 bytes.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), v) };
        out
    }

    /// The whole frame (`rgb`, `w` pixels a row) into `grid` (`dw` columns) and its sums.
    #[target_feature(enable = "avx2,popcnt")]
    pub(super) unsafe fn sums(rgb: &[u8], w: usize, grid: &mut [u32], dw: usize, lin: &[u32; 256]) -> Sums {
        let mut s = Sums::default();
        let m: [__m256i; 9] = std::array::from_fn(|i| {
            // SAFETY: each mask is 16 bytes.
            unsafe { _mm256_broadcastsi128_si256(_mm_loadu_si128(MASKS[i].as_ptr().cast())) }
        });
        let ones = _mm256_set1_epi8(1);
        let (wrg, wb) = (_mm256_set1_epi32((WR | (WG << 16)) as i32), _mm256_set1_epi32(WB as i32));
        let zero = _mm256_setzero_si256();
        // 16 outputs per step, from 96 bytes of each row.
        let steps = dw / 16;
        for (y, out) in grid.chunks_exact_mut(dw).enumerate() {
            let r0 = &rgb[2 * y * w * 3..][..2 * dw * 3];
            let r1 = &rgb[(2 * y + 1) * w * 3..][..2 * dw * 3];
            // Four independent sums of table lookups (a gather is slower here).
            let mut part = [0u64; 4];
            for i in 0..steps {
                // SAFETY: 96 * (i + 1) <= 6 * dw, the length of both rows.
                let (a, b) = unsafe {
                    (channels(r0.as_ptr().add(96 * i), &m, &mut s), channels(r1.as_ptr().add(96 * i), &m, &mut s))
                };
                // Horizontal pairs (u8 × 1 → i16) of both rows: 2×2 sums per channel, ≤ 1020.
                let sum =
                    |k: usize| _mm256_add_epi16(_mm256_maddubs_epi16(a[k], ones), _mm256_maddubs_epi16(b[k], ones));
                let (r, g, bl) = (sum(0), sum(1), sum(2));
                let lo = _mm256_add_epi32(
                    _mm256_madd_epi16(_mm256_unpacklo_epi16(r, g), wrg),
                    _mm256_madd_epi16(_mm256_unpacklo_epi16(bl, zero), wb),
                );
                let hi = _mm256_add_epi32(
                    _mm256_madd_epi16(_mm256_unpackhi_epi16(r, g), wrg),
                    _mm256_madd_epi16(_mm256_unpackhi_epi16(bl, zero), wb),
                );
                // The table indices, in any order (only their sum is needed).
                let mut idx = [0u16; 16];
                // SAFETY: `idx` is 32 bytes.
                unsafe {
                    _mm256_storeu_si256(
                        idx.as_mut_ptr().cast(),
                        _mm256_packus_epi32(_mm256_srli_epi32(lo, 12), _mm256_srli_epi32(hi, 12)),
                    )
                };
                for c in idx.chunks_exact(4) {
                    for (p, &v) in part.iter_mut().zip(c) {
                        *p += u64::from(lin[usize::from(v & 255)]);
                    }
                }
                // Lanes hold outputs [0..4 | 8..12] (lo) and [4..8 | 12..16] (hi).
                let first = _mm256_permute2x128_si256(lo, hi, 0x20);
                let second = _mm256_permute2x128_si256(lo, hi, 0x31);
                for (k, v) in [first, second].into_iter().enumerate() {
                    let o = &mut out[16 * i + 8 * k..][..8];
                    // SAFETY: `o` holds 8 u32.
                    unsafe { _mm256_storeu_si256(o.as_mut_ptr().cast(), v) };
                }
            }
            let done = 16 * steps;
            s.linear += part.iter().sum::<u64>();
            box_rows(&r0[6 * done..], &r1[6 * done..], &mut out[done..], lin, &mut s);
        }
        let dh = grid.len() / dw;
        for y in 1..dh.saturating_sub(1) {
            let (up, row, dn) =
                (&grid[(y - 1) * dw..y * dw], &grid[y * dw..(y + 1) * dw], &grid[(y + 1) * dw..(y + 2) * dw]);
            let load = |v: &[u32], x: usize| {
                let v = &v[x..x + 8];
                // SAFETY: `v` holds 8 u32.
                unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
            };
            let (mut sum, mut sq, mut noise) = (zero, zero, zero);
            let mut x = 1;
            // |Laplacian| < 2^22 and |I ∗ N| < 2^23, so 256 of either per 32-bit lane cannot
            // overflow; rows are split into runs of at most 256 steps, widened after each.
            while x + 9 <= dw {
                let (mut part, mut abs) = (zero, zero);
                let mut k = 0;
                while k < 256 && x + 9 <= dw {
                    // The four neighbours (shared by both masks), the centre, the four corners.
                    let a = _mm256_add_epi32(
                        _mm256_add_epi32(load(up, x), load(dn, x)),
                        _mm256_add_epi32(load(row, x - 1), load(row, x + 1)),
                    );
                    let c = load(row, x);
                    let corners = _mm256_add_epi32(
                        _mm256_add_epi32(load(up, x - 1), load(up, x + 1)),
                        _mm256_add_epi32(load(dn, x - 1), load(dn, x + 1)),
                    );
                    let c4 = _mm256_slli_epi32(c, 2);
                    let l = _mm256_sub_epi32(a, c4);
                    let n = _mm256_sub_epi32(_mm256_add_epi32(corners, c4), _mm256_slli_epi32(a, 1));
                    part = _mm256_add_epi32(part, l);
                    abs = _mm256_add_epi32(abs, _mm256_abs_epi32(n));
                    let odd = _mm256_srli_epi64(l, 32);
                    sq = _mm256_add_epi64(sq, _mm256_add_epi64(_mm256_mul_epi32(l, l), _mm256_mul_epi32(odd, odd)));
                    x += 8;
                    k += 1;
                }
                sum = _mm256_add_epi64(
                    sum,
                    _mm256_add_epi64(
                        _mm256_cvtepi32_epi64(_mm256_castsi256_si128(part)),
                        _mm256_cvtepi32_epi64(_mm256_extracti128_si256(part, 1)),
                    ),
                );
                noise = _mm256_add_epi64(
                    noise,
                    _mm256_add_epi64(
                        _mm256_cvtepu32_epi64(_mm256_castsi256_si128(abs)),
                        _mm256_cvtepu32_epi64(_mm256_extracti128_si256(abs, 1)),
                    ),
                );
            }
            s.lap_sum += lanes(sum).iter().map(|&v| v as i64).sum::<i64>();
            s.lap_sq += lanes(sq).iter().map(|&v| u128::from(v)).sum::<u128>();
            s.noise_abs += lanes(noise).iter().sum::<u64>();
            s.lap_n += (x - 1) as u64;
            laplacian(up, row, dn, x, dw, &mut s);
            s.noise_abs += immerkaer(up, row, dn, x, dw);
        }
        s
    }
}

/// `ln(1 + var) / ln(1 + SHARPNESS_FULL_SCALE)`, clamped to [0, 1].
pub fn normalised_sharpness(var: f64) -> f64 {
    ((1.0 + var.max(0.0)).ln() / (1.0 + SHARPNESS_FULL_SCALE).ln()).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise_frame(w: usize, h: usize, seed: u32) -> Frame {
        let mut x = seed;
        let rgb = (0..w * h * 3)
            .map(|i| {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                // Some flat, dark and saturated stretches beside the noise.
                match (i / 97) % 5 {
                    0 => 255,
                    1 => 2,
                    _ => (x >> 16) as u8,
                }
            })
            .collect();
        Frame { width: w, height: h, rgb }
    }

    /// The QV by its definition, in f64, one pixel at a time.
    fn reference(f: &Frame) -> (f64, f64, f64, f64) {
        let (dw, dh) = (f.width / 2, f.height / 2);
        let px = |x: usize, y: usize| &f.rgb[(y * f.width + x) * 3..][..3];
        let luma = |p: &[u8]| (306.0 * f64::from(p[0]) + 601.0 * f64::from(p[1]) + 117.0 * f64::from(p[2])) / 1024.0;
        let gray = |x: usize, y: usize| {
            (luma(px(2 * x, 2 * y))
                + luma(px(2 * x + 1, 2 * y))
                + luma(px(2 * x, 2 * y + 1))
                + luma(px(2 * x + 1, 2 * y + 1)))
                / 4.0
        };
        let mut lap = Vec::new();
        for y in 1..dh - 1 {
            for x in 1..dw - 1 {
                lap.push(gray(x, y - 1) + gray(x, y + 1) + gray(x - 1, y) + gray(x + 1, y) - 4.0 * gray(x, y));
            }
        }
        let m = lap.iter().sum::<f64>() / lap.len() as f64;
        let var = lap.iter().map(|l| (l - m) * (l - m)).sum::<f64>() / lap.len() as f64;
        let (mut sat, mut dark) = (0, 0);
        for y in 0..2 * dh {
            for x in 0..2 * dw {
                let p = px(x, y);
                let peak = p[0].max(p[1]).max(p[2]);
                sat += usize::from(peak >= 250);
                dark += usize::from(peak <= 5);
            }
        }
        let n = (4 * dw * dh) as f64;
        let lut = srgb_to_linear_table();
        let lin = (0..dh)
            .flat_map(|y| (0..dw).map(move |x| (x, y)))
            .map(|(x, y)| f64::from(lut[(gray(x, y) * 4096.0) as usize >> 12]))
            .sum::<f64>()
            / (dw * dh) as f64;
        (var, sat as f64 / n, dark as f64 / n, lin)
    }

    /// Immerkær's σ by its definition, on the same gray grid.
    fn reference_noise_sd(f: &Frame) -> f64 {
        let (dw, dh) = (f.width / 2, f.height / 2);
        let px = |x: usize, y: usize| &f.rgb[(y * f.width + x) * 3..][..3];
        let luma = |p: &[u8]| (306.0 * f64::from(p[0]) + 601.0 * f64::from(p[1]) + 117.0 * f64::from(p[2])) / 1024.0;
        let gray = |x: usize, y: usize| {
            [(0, 0), (1, 0), (0, 1), (1, 1)].iter().map(|(i, j)| luma(px(2 * x + i, 2 * y + j))).sum::<f64>() / 4.0
        };
        const N: [[f64; 3]; 3] = [[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]];
        let mut sum = 0.0;
        for y in 1..dh - 1 {
            for x in 1..dw - 1 {
                let mut n = 0.0;
                for (j, row) in N.iter().enumerate() {
                    for (i, k) in row.iter().enumerate() {
                        n += k * gray(x + i - 1, y + j - 1);
                    }
                }
                sum += n.abs();
            }
        }
        std::f64::consts::FRAC_PI_2.sqrt() * sum / (6.0 * ((dw - 2) * (dh - 2)) as f64)
    }

    #[test]
    fn the_noise_estimate_is_immerkaers_on_both_paths() {
        // 600 px wide: grid rows of 300 cells, more than one run of 256; a checkerboard of white and
        // black 2×2 blocks is the largest |I ∗ N| there is.
        let board = {
            let (w, h) = (600, 40);
            let rgb = (0..w * h)
                .flat_map(|i| {
                    let v = if ((i % w) / 2 + (i / w) / 2) % 2 == 0 { 255 } else { 0 };
                    [v; 3]
                })
                .collect();
            Frame { width: w, height: h, rgb }
        };
        for f in [noise_frame(224, 224, 9), noise_frame(601, 37, 10), board] {
            let mut g = QvScratch::default();
            let want = reference_noise_sd(&f);
            assert!(want > 0.0);
            for simd in [true, false] {
                let got = noise_sd(&sums(&f, &mut g, simd && simd_available()), &f);
                assert!((got - want).abs() <= 1e-9 * want, "{}×{} simd {simd}: {got} vs {want}", f.width, f.height);
            }
        }
    }

    #[test]
    fn the_qv_is_its_definition_and_both_paths_agree_exactly() {
        let cap = Capture { exposure_s: 1.0 / 60.0, iso: 200.0 };
        for (w, h, seed) in [(224, 224, 1), (320, 240, 2), (37, 19, 3), (33, 6, 4), (6, 6, 5), (40, 8, 6)] {
            let f = noise_frame(w, h, seed);
            let (mut a, mut b) = (QvScratch::default(), QvScratch::default());
            let fast = quality(&f, cap, &SensorModel::PHONE, &mut a);
            let portable = quality_portable(&f, cap, &SensorModel::PHONE, &mut b);
            for m in Metric::ALL {
                assert_eq!(fast.get(*m).map(f64::to_bits), portable.get(*m).map(f64::to_bits), "{w}×{h} {m:?}");
            }
            let (var, sat, dark, lin) = reference(&f);
            let got = |m| fast.get(m).unwrap_or(f64::NAN);
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
            assert!(close(got(Metric::LaplacianVar), var), "{w}×{h}: var {} vs {var}", got(Metric::LaplacianVar));
            assert!(close(got(Metric::SaturationRatio), sat) && sat > 0.0, "{w}×{h}: saturation");
            assert!(close(got(Metric::DarkRatio), dark) && dark > 0.0, "{w}×{h}: dark");
            assert!(close(got(Metric::MeanLuminance), lin), "{w}×{h}: mean luminance");
        }
    }

    #[test]
    fn a_frame_too_small_or_short_has_a_qv_of_zeros() {
        let cap = Capture { exposure_s: 1.0 / 60.0, iso: 200.0 };
        for f in [Frame { width: 1, height: 5, rgb: vec![9; 15] }, Frame { width: 8, height: 8, rgb: vec![9; 10] }] {
            let qv = quality(&f, cap, &SensorModel::PHONE, &mut QvScratch::default());
            assert_eq!(qv.get(Metric::LaplacianVar), Some(0.0));
            assert_eq!(qv.get(Metric::SaturationRatio), Some(0.0));
        }
    }
}
