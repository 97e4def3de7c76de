//! Photos as linear radiance: decode (PNG/JPEG), undo the sRGB transfer curve, sample bilinearly.

use std::path::Path;
use std::sync::LazyLock;

/// sRGB code value → linear, for all 256 codes.
static SRGB_TO_LINEAR: LazyLock<[f32; 256]> = LazyLock::new(|| {
    let mut t = [0.0f32; 256];
    for (i, v) in t.iter_mut().enumerate() {
        let c = i as f32 / 255.0;
        *v = if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) };
    }
    t
});

/// Linear [0, 1] → sRGB code, through a 4096-entry table.
static LINEAR_TO_SRGB: LazyLock<Vec<u8>> = LazyLock::new(|| {
    (0..4096)
        .map(|i| {
            let l = i as f32 / 4095.0;
            let c = if l <= 0.003_130_8 { 12.92 * l } else { 1.055 * l.powf(1.0 / 2.4) - 0.055 };
            (c * 255.0 + 0.5).clamp(0.0, 255.0) as u8
        })
        .collect()
});

/// The whole sRGB → linear table (hoist it out of hot loops).
pub fn srgb_to_linear_table() -> &'static [f32; 256] {
    &SRGB_TO_LINEAR
}

#[inline]
pub fn srgb_to_linear(c: u8) -> f32 {
    SRGB_TO_LINEAR[usize::from(c)]
}

#[inline]
pub fn linear_to_srgb(l: f32) -> u8 {
    LINEAR_TO_SRGB[((l.clamp(0.0, 1.0) * 4095.0) + 0.5) as usize]
}

/// An RGB image of linear values (reflectance in [0, 1] for scene photos), row-major, interleaved.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

#[derive(Debug, thiserror::Error)]
pub enum PhotoError {
    #[error("cannot read image {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("image {path} is empty")]
    Empty { path: String },
}

impl LinearImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0.0; width * height * 3] }
    }

    /// Decodes a PNG or JPEG and converts it to linear light.
    pub fn load(path: &Path) -> Result<Self, PhotoError> {
        let p = path.display().to_string();
        let img = image::open(path).map_err(|e| PhotoError::Read { path: p.clone(), reason: e.to_string() })?.to_rgb8();
        if img.width() == 0 || img.height() == 0 {
            return Err(PhotoError::Empty { path: p });
        }
        Ok(Self::from_srgb8(img.width() as usize, img.height() as usize, img.as_raw()))
    }

    pub fn from_srgb8(width: usize, height: usize, rgb: &[u8]) -> Self {
        Self { width, height, data: rgb.iter().map(|c| srgb_to_linear(*c)).collect() }
    }

    /// Area-averaged downscale so that the height is at most `max_height` (keeps aspect).
    pub fn downscaled(&self, max_height: usize) -> Self {
        if self.height <= max_height {
            return self.clone();
        }
        let s = self.height as f64 / max_height as f64;
        let (w, h) = (((self.width as f64 / s).round() as usize).max(1), max_height);
        let mut out = Self::new(w, h);
        for y in 0..h {
            let (y0, y1) = (
                (y as f64 * s) as usize,
                (((y + 1) as f64 * s) as usize).min(self.height).max((y as f64 * s) as usize + 1),
            );
            for x in 0..w {
                let (x0, x1) = (
                    (x as f64 * s) as usize,
                    (((x + 1) as f64 * s) as usize).min(self.width).max((x as f64 * s) as usize + 1),
                );
                let mut acc = [0.0f32; 3];
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        let i = (yy * self.width + xx) * 3;
                        acc[0] += self.data[i];
                        acc[1] += self.data[i + 1];
                        acc[2] += self.data[i + 2];
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as f32;
                let o = (y * w + x) * 3;
                out.data[o..o + 3].copy_from_slice(&[acc[0] / n, acc[1] / n, acc[2] / n]);
            }
        }
        out
    }

    /// Bilinear sample at continuous pixel coordinates (pixel centres at +0.5), clamped at edges.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> [f32; 3] {
        let fx = (x - 0.5).clamp(0.0, (self.width - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (fx as usize, fy as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
        let px = |xx: usize, yy: usize| {
            let i = (yy * self.width + xx) * 3;
            [self.data[i], self.data[i + 1], self.data[i + 2]]
        };
        let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
        let mut out = [0.0; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * ax;
            let bot = c[k] + (d[k] - c[k]) * ax;
            out[k] = top + (bot - top) * ay;
        }
        out
    }

    pub fn mean(&self) -> f32 {
        if self.data.is_empty() {
            return 0.0;
        }
        self.data.iter().sum::<f32>() / self.data.len() as f32
    }
}

/// An 8-bit sRGB frame as the camera delivers it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Frame {
    /// Decodes a PNG or JPEG as 8-bit sRGB.
    pub fn load(path: &Path) -> Result<Self, PhotoError> {
        let p = path.display().to_string();
        let img = image::open(path).map_err(|e| PhotoError::Read { path: p.clone(), reason: e.to_string() })?.to_rgb8();
        if img.width() == 0 || img.height() == 0 {
            return Err(PhotoError::Empty { path: p });
        }
        Ok(Self { width: img.width() as usize, height: img.height() as usize, rgb: img.into_raw() })
    }

    /// Writes the frame as PNG (for inspection).
    pub fn save_png(&self, path: &Path) -> Result<(), PhotoError> {
        image::save_buffer(path, &self.rgb, self.width as u32, self.height as u32, image::ExtendedColorType::Rgb8)
            .map_err(|e| PhotoError::Read { path: path.display().to_string(), reason: e.to_string() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_round_trip_is_close() {
        for c in [0u8, 1, 10, 50, 118, 200, 255] {
            let back = linear_to_srgb(srgb_to_linear(c));
            assert!((i32::from(back) - i32::from(c)).abs() <= 1, "{c} -> {back}");
        }
        assert!((srgb_to_linear(118) - 0.18).abs() < 0.01, "mid grey is ~18% linear");
    }

    #[test]
    fn downscale_keeps_the_mean() {
        let mut img = LinearImage::new(40, 20);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = (i % 7) as f32 / 7.0;
        }
        let small = img.downscaled(10);
        assert_eq!((small.width, small.height), (20, 10));
        assert!((small.mean() - img.mean()).abs() < 0.01);
    }
}
