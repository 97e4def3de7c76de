//! Frame formats on the bridge: full-range BT.601 (JFIF) YUV 4:2:0 to and from interleaved RGB.

/// Bytes of an I420 frame of `w` × `h`.
pub fn i420_len(w: usize, h: usize) -> usize {
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    w * h + 2 * cw * ch
}

fn clamp(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

/// Interleaved RGB (`w·h·3` bytes) → I420; chroma is the mean of each 2×2 block.
pub fn rgb_to_i420(rgb: &[u8], w: usize, h: usize) -> Vec<u8> {
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut out = vec![0u8; i420_len(w, h)];
    let (y, uv) = out.split_at_mut(w * h);
    let (u, v) = uv.split_at_mut(cw * ch);
    let mut su = vec![0f32; cw * ch];
    let mut sv = vec![0f32; cw * ch];
    let mut n = vec![0f32; cw * ch];
    for row in 0..h {
        for col in 0..w {
            let p = &rgb[(row * w + col) * 3..(row * w + col) * 3 + 3];
            let (r, g, b) = (f32::from(p[0]), f32::from(p[1]), f32::from(p[2]));
            y[row * w + col] = clamp(0.299 * r + 0.587 * g + 0.114 * b);
            let c = (row / 2) * cw + col / 2;
            su[c] += -0.168_736 * r - 0.331_264 * g + 0.5 * b;
            sv[c] += 0.5 * r - 0.418_688 * g - 0.081_312 * b;
            n[c] += 1.0;
        }
    }
    for c in 0..cw * ch {
        u[c] = clamp(128.0 + su[c] / n[c]);
        v[c] = clamp(128.0 + sv[c] / n[c]);
    }
    out
}

/// I420 → interleaved RGB. `data` must be [`i420_len`] bytes (the caller checks).
pub fn i420_to_rgb(data: &[u8], w: usize, h: usize) -> Vec<u8> {
    let cw = w.div_ceil(2);
    let (y, uv) = data.split_at(w * h);
    let (u, v) = uv.split_at(cw * h.div_ceil(2));
    let mut rgb = vec![0u8; w * h * 3];
    for row in 0..h {
        for col in 0..w {
            let c = (row / 2) * cw + col / 2;
            let yy = f32::from(y[row * w + col]);
            let (cb, cr) = (f32::from(u[c]) - 128.0, f32::from(v[c]) - 128.0);
            let o = (row * w + col) * 3;
            rgb[o] = clamp(yy + 1.402 * cr);
            rgb[o + 1] = clamp(yy - 0.344_136 * cb - 0.714_136 * cr);
            rgb[o + 2] = clamp(yy + 1.772 * cb);
        }
    }
    rgb
}

/// The Y plane as grey RGB.
pub fn y8_to_rgb(y: &[u8]) -> Vec<u8> {
    y.iter().flat_map(|&v| [v, v, v]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_trip_keeps_flat_colours() {
        // 2×2 blocks of one colour survive 4:2:0 up to rounding.
        let (w, h) = (6, 4);
        let colours = [[200u8, 30, 40], [10, 220, 90], [128, 128, 128]];
        let mut rgb = vec![0u8; w * h * 3];
        for row in 0..h {
            for col in 0..w {
                rgb[(row * w + col) * 3..][..3].copy_from_slice(&colours[col / 2]);
            }
        }
        let back = i420_to_rgb(&rgb_to_i420(&rgb, w, h), w, h);
        for (a, b) in rgb.iter().zip(&back) {
            assert!((i16::from(*a) - i16::from(*b)).abs() <= 2, "{a} vs {b}");
        }
    }

    #[test]
    fn odd_sizes_have_rounded_up_chroma() {
        assert_eq!(i420_len(5, 3), 15 + 2 * 3 * 2);
        let rgb = vec![100u8; 5 * 3 * 3];
        assert_eq!(i420_to_rgb(&rgb_to_i420(&rgb, 5, 3), 5, 3).len(), rgb.len());
    }
}
