//! L3's input: a square view of an 8-bit RGB frame resampled to `INPUT`² with a triangle filter
//! (PIL's antialiased bilinear) and normalised to (pixel − 127) / 128 in CHW.
//!
//! Vertical pass first, over the interleaved bytes of the rows a view reads (contiguous, so it
//! vectorises), then a horizontal pass that computes 8 outputs at a time as a dense band: the
//! source values a block of 8 outputs reads, each times an 8-lane weight vector that is zero where an
//! output does not use it. The taps and bands depend only on the geometry, so a [`Plan`] holds them
//! and is reused across frames.

use crate::photo::Frame;

/// The model's input side: 224 × 224.
pub const INPUT: usize = 224;
/// The short side the model's own preprocessing resizes to before its centre crop.
const RESIZE: f32 = 256.0;

/// A region of a frame to classify: `side`×`side` source pixels at (x, y), optionally mirrored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub x: f32,
    pub y: f32,
    pub side: f32,
    pub flip: bool,
}

impl View {
    /// The model's own preprocessing: short side → 256, centre crop 224.
    pub fn centre(width: usize, height: usize) -> View {
        let short = width.min(height) as f32;
        let side = short * INPUT as f32 / RESIZE;
        View { x: (width as f32 - side) / 2.0, y: (height as f32 - side) / 2.0, side, flip: false }
    }
}

const LANES: usize = 8;
const _: () = assert!(INPUT.is_multiple_of(LANES), "the horizontal pass writes whole blocks of 8 outputs");

/// Resampling taps of a triangle filter: for each of `n_out` outputs starting at source coordinate
/// `start` with `scale` source pixels per output, `k` consecutive source indices from `first[o]` with
/// weights `w[o·k..][..k]` (normalised; taps past the edges fold onto the border pixel). The support
/// widens with the scale when downscaling.
#[derive(Debug, Clone)]
struct Taps {
    k: usize,
    first: Vec<usize>,
    w: Vec<f32>,
}

impl Taps {
    fn new(start: f32, scale: f32, n_out: usize, n_src: usize) -> Taps {
        Taps::untrimmed(start, scale, n_out, n_src).trimmed()
    }

    fn untrimmed(start: f32, scale: f32, n_out: usize, n_src: usize) -> Taps {
        let support = scale.max(1.0);
        let k = (2.0 * support).ceil() as usize + 1;
        let mut first = Vec::with_capacity(n_out);
        let mut w = vec![0.0f32; n_out * k];
        for o in 0..n_out {
            let c = start + (o as f32 + 0.5) * scale;
            let lo = (c - support).floor() as i64;
            // Clamp the window into the source; weights of clamped taps land on the border.
            let base = lo.clamp(0, n_src.saturating_sub(k) as i64) as usize;
            first.push(base);
            let ws = &mut w[o * k..(o + 1) * k];
            let mut total = 0.0;
            for i in lo..lo + k as i64 + 1 {
                let d = ((i as f32 + 0.5 - c) / support).abs();
                let wt = (1.0 - d).max(0.0);
                if wt <= 0.0 {
                    continue;
                }
                let idx = (i.clamp(0, n_src as i64 - 1) as usize).clamp(base, base + k - 1);
                ws[idx - base] += wt;
                total += wt;
            }
            ws.iter_mut().for_each(|x| *x /= total.max(f32::MIN_POSITIVE));
        }
        Taps { k, first, w }
    }

    /// Drops the leading and trailing taps that are zero for every output. Afterwards every window
    /// lies inside the source, also for a source narrower than the untrimmed `k` (whose taps past
    /// its end are zero).
    fn trimmed(self) -> Taps {
        let rows = || self.w.chunks_exact(self.k);
        let lead = rows().map(|ws| ws.iter().take_while(|w| **w == 0.0).count()).min().unwrap_or(0);
        let trail = rows().map(|ws| ws.iter().rev().take_while(|w| **w == 0.0).count()).min().unwrap_or(0);
        if lead + trail >= self.k {
            return self;
        }
        let k = self.k - lead - trail;
        let w = rows().flat_map(|ws| &ws[lead..lead + k]).copied().collect();
        Taps { k, first: self.first.iter().map(|f| f + lead).collect(), w }
    }

    fn span(&self) -> (usize, usize) {
        let lo = self.first.iter().copied().min().unwrap_or(0);
        (lo, self.first.iter().copied().max().unwrap_or(0) + self.k)
    }
}

/// The horizontal taps as bands: output block `b` (8 outputs, mirrored when the view is) reads
/// `len[b]` consecutive source pixels from `start[b]` (relative to the plan's first column), pixel `l`
/// weighted by `w[off[b] + l]`.
#[derive(Debug, Clone)]
struct Bands {
    start: Vec<usize>,
    len: Vec<usize>,
    off: Vec<usize>,
    w: Vec<[f32; LANES]>,
}

impl Bands {
    fn new(t: &Taps, flip: bool, x0: usize) -> Bands {
        let n = t.first.len();
        let src = |o: usize| if flip { n - 1 - o } else { o };
        let mut b = Bands { start: vec![], len: vec![], off: vec![], w: vec![] };
        for blk in 0..n / LANES {
            let outs: [usize; LANES] = std::array::from_fn(|i| src(blk * LANES + i));
            let lo = outs.iter().map(|&o| t.first[o]).min().unwrap_or(0);
            let hi = outs.iter().map(|&o| t.first[o] + t.k).max().unwrap_or(0);
            b.start.push(lo - x0);
            b.len.push(hi - lo);
            b.off.push(b.w.len());
            for l in lo..hi {
                b.w.push(outs.map(|o| match l.checked_sub(t.first[o]) {
                    Some(j) if j < t.k => t.w[o * t.k + j],
                    _ => 0.0,
                }));
            }
        }
        b
    }
}

/// What resampling one view of frames of one size needs, computed once.
#[derive(Debug, Clone)]
pub struct Plan {
    width: usize,
    height: usize,
    view: View,
    /// Vertical taps, their weights already divided by 128 (the normalisation's scale).
    ty: Taps,
    /// The columns the view reads, `x0..x0 + span`.
    x0: usize,
    span: usize,
    bands: Bands,
}

impl Plan {
    pub fn new(width: usize, height: usize, view: View) -> Plan {
        let scale = view.side / INPUT as f32;
        let tx = Taps::new(view.x, scale, INPUT, width);
        let mut ty = Taps::new(view.y, scale, INPUT, height);
        ty.w.iter_mut().for_each(|w| *w /= 128.0);
        let (x0, x1) = tx.span();
        let bands = Bands::new(&tx, view.flip, x0);
        Plan { width, height, view, ty, x0, span: x1 - x0, bands }
    }

    /// Whether this plan is the one for `view` of a `width`×`height` frame.
    pub fn fits(&self, width: usize, height: usize, view: View) -> bool {
        (self.width, self.height, self.view) == (width, height, view)
    }

    /// Writes the view of `frame` (of the plan's size) as CHW into `out` (3·INPUT² values);
    /// `row` is scratch for one vertically filtered row.
    pub fn run(&self, frame: &Frame, out: &mut [f32], row: &mut Vec<f32>) {
        assert!(
            self.fits(frame.width, frame.height, self.view) && frame.rgb.len() >= frame.width * frame.height * 3,
            "a resampling plan for {}×{} used on a {}×{} frame of {} bytes",
            self.width,
            self.height,
            frame.width,
            frame.height,
            frame.rgb.len()
        );
        assert_eq!(out.len(), 3 * INPUT * INPUT, "the L3 input is 3×{INPUT}×{INPUT} values");
        #[cfg(target_arch = "x86_64")]
        if simd::available() {
            // SAFETY: AVX2 and FMA were detected.
            return unsafe { simd::run(self, frame, out, row) };
        }
        self.run_with::<false>(frame, out, row);
    }

    #[inline(always)]
    fn run_with<const SIMD: bool>(&self, frame: &Frame, out: &mut [f32], row: &mut Vec<f32>) {
        let n = self.span * 3;
        let stride = frame.width * 3;
        row.clear();
        row.resize(n, 0.0);
        let plane = INPUT * INPUT;
        for oy in 0..INPUT {
            let (first, ws) = (self.ty.first[oy], &self.ty.w[oy * self.ty.k..(oy + 1) * self.ty.k]);
            let src = |j: usize| &frame.rgb[(first + j) * stride + self.x0 * 3..][..n];
            // The row's nonzero taps: the first two in one pass (the usual case when upscaling),
            // any others added after.
            let mut taps = ws.iter().enumerate().filter(|(_, w)| **w != 0.0);
            match (taps.next(), taps.next()) {
                (Some((i, &a)), Some((j, &b))) => {
                    for ((o, x), y) in row.iter_mut().zip(src(i)).zip(src(j)) {
                        *o = madd::<SIMD>(a, f32::from(*x), b * f32::from(*y));
                    }
                }
                (Some((i, &a)), None) => row.iter_mut().zip(src(i)).for_each(|(o, x)| *o = a * f32::from(*x)),
                _ => row.fill(0.0),
            }
            for (j, &wt) in taps {
                row.iter_mut().zip(src(j)).for_each(|(a, s)| *a = madd::<SIMD>(wt, f32::from(*s), *a));
            }
            let b = &self.bands;
            let (r_out, rest) = out.split_at_mut(plane);
            let (g_out, b_out) = rest.split_at_mut(plane);
            let o = oy * INPUT;
            let (r_row, g_row, b_row) = (&mut r_out[o..o + INPUT], &mut g_out[o..o + INPUT], &mut b_out[o..o + INPUT]);
            for (blk, ((r8, g8), b8)) in r_row
                .chunks_exact_mut(LANES)
                .zip(g_row.chunks_exact_mut(LANES))
                .zip(b_row.chunks_exact_mut(LANES))
                .enumerate()
            {
                let (len, off) = (b.len[blk], b.off[blk]);
                // The pixels start..start + len, interleaved.
                let px = &row[3 * b.start[blk]..][..3 * len];
                let w = &b.w[off..off + len];
                #[cfg(target_arch = "x86_64")]
                if SIMD {
                    // SAFETY: `SIMD` is true only inside `simd::run`, when AVX2 and FMA were
                    // detected; `px` holds the 3 channels of the `len` pixels the weights cover.
                    unsafe { simd::band(px, w, [r8, g8, b8]) };
                    continue;
                }
                band(px, w, [r8, g8, b8]);
            }
        }
    }
}

/// `a · b + c`: one fused multiply-add where the pass is compiled for FMA, a multiply and an add
/// elsewhere (`f32::mul_add` without the instruction is a library call).
#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// One block of 8 outputs of each channel: Σ_l px[3l + c] · w[l], less 127/128.
fn band(px: &[f32], w: &[[f32; LANES]], out: [&mut [f32]; 3]) {
    let mut acc = [[-127.0f32 / 128.0; LANES]; 3];
    for (p, wl) in px.chunks_exact(3).zip(w) {
        for (a, v) in acc.iter_mut().zip(p) {
            for (x, wi) in a.iter_mut().zip(wl) {
                *x = madd::<false>(*v, *wi, *x);
            }
        }
    }
    for (o, a) in out.into_iter().zip(&acc) {
        o.copy_from_slice(a);
    }
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    use super::{LANES, Plan};
    use crate::photo::Frame;

    pub(super) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }

    /// [`Plan::run_with`] compiled for AVX2 + FMA (the vertical pass vectorises 8-wide).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn run(plan: &Plan, frame: &Frame, out: &mut [f32], row: &mut Vec<f32>) {
        plan.run_with::<true>(frame, out, row)
    }

    /// [`super::band`] with one weight load, three broadcasts and three FMAs per source pixel (the
    /// channels' accumulators are independent chains).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn band(px: &[f32], w: &[[f32; LANES]], out: [&mut [f32]; 3]) {
        assert!(px.len() >= 3 * w.len() && out.iter().all(|o| o.len() == LANES));
        let init = _mm256_set1_ps(-127.0 / 128.0);
        let (mut r, mut g, mut b) = (init, init, init);
        let p = px.as_ptr();
        // SAFETY: pixel `l`'s three values are at 3l..3l + 3 < px.len(), and each weight vector
        // holds 8 floats (asserted above); each output holds 8 values.
        unsafe {
            for (l, wl) in w.iter().enumerate() {
                let wv = _mm256_loadu_ps(wl.as_ptr());
                r = _mm256_fmadd_ps(_mm256_broadcast_ss(&*p.add(3 * l)), wv, r);
                g = _mm256_fmadd_ps(_mm256_broadcast_ss(&*p.add(3 * l + 1)), wv, g);
                b = _mm256_fmadd_ps(_mm256_broadcast_ss(&*p.add(3 * l + 2)), wv, b);
            }
            let [ro, go, bo] = out;
            _mm256_storeu_ps(ro.as_mut_ptr(), r);
            _mm256_storeu_ps(go.as_mut_ptr(), g);
            _mm256_storeu_ps(bo.as_mut_ptr(), b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The direct definition: each output pixel and channel as the 2-D triangle filter, the product
    /// of the untrimmed taps, summed in f64.
    fn reference(frame: &Frame, v: View) -> Vec<f32> {
        let scale = v.side / INPUT as f32;
        let raw = |start, n_src| Taps::untrimmed(start, scale, INPUT, n_src);
        let (tx, ty) = (raw(v.x, frame.width), raw(v.y, frame.height));
        let mut out = vec![0.0f32; 3 * INPUT * INPUT];
        for oy in 0..INPUT {
            for ox in 0..INPUT {
                let sx = if v.flip { INPUT - 1 - ox } else { ox };
                for c in 0..3 {
                    let mut s = 0.0f64;
                    for j in 0..ty.k {
                        for i in 0..tx.k {
                            let (wy, wx) = (ty.w[oy * ty.k + j], tx.w[sx * tx.k + i]);
                            if wy == 0.0 || wx == 0.0 {
                                continue;
                            }
                            let (y, x) = (ty.first[oy] + j, tx.first[sx] + i);
                            let p = f64::from(frame.rgb[(y * frame.width + x) * 3 + c]);
                            s += f64::from(wy) * f64::from(wx) * p;
                        }
                    }
                    out[c * INPUT * INPUT + oy * INPUT + ox] = ((s - 127.0) / 128.0) as f32;
                }
            }
        }
        out
    }

    fn frame(width: usize, height: usize, seed: u64) -> Frame {
        let mut x = seed | 1;
        let rgb = (0..width * height * 3)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 56) as u8
            })
            .collect();
        Frame { width, height, rgb }
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn the_model_views_match_the_direct_filter() {
        // The loop's centre view (upscaling 210 → 224) and the L4's TTA views of a photo (downscaling).
        for (w, h) in [(320, 240), (535, 426)] {
            let f = frame(w, h, (w * h) as u64);
            // The centre view, and a 7/8 crop from its far corner, each also mirrored (as L4's TTA).
            let c = View::centre(w, h);
            let small = View { x: c.x + c.side / 8.0, y: c.y + c.side / 8.0, side: c.side * 0.875, flip: false };
            for v in [c, small, View { flip: true, ..c }, View { flip: true, ..small }] {
                let mut out = vec![0.0; 3 * INPUT * INPUT];
                Plan::new(w, h, v).run(&f, &mut out, &mut Vec::new());
                let d = max_diff(&out, &reference(&f, v));
                assert!(d < 2e-5, "{w}×{h} {v:?}: {d}");
            }
        }
    }

    #[test]
    fn the_portable_pass_matches_the_vectorised_one() {
        let f = frame(320, 240, 7);
        let plan = Plan::new(320, 240, View::centre(320, 240));
        let (mut a, mut b) = (vec![0.0; 3 * INPUT * INPUT], vec![0.0; 3 * INPUT * INPUT]);
        plan.run(&f, &mut a, &mut Vec::new());
        plan.run_with::<false>(&f, &mut b, &mut Vec::new());
        assert!(max_diff(&a, &b) < 1e-6);
    }

    #[test]
    fn a_frame_smaller_than_the_filter_still_resamples() {
        for (w, h) in [(1, 1), (2, 3), (5, 2)] {
            let f = frame(w, h, 3);
            let v = View { x: 0.0, y: 0.0, side: w.min(h) as f32, flip: false };
            let mut out = vec![0.0; 3 * INPUT * INPUT];
            Plan::new(w, h, v).run(&f, &mut out, &mut Vec::new());
            assert!(max_diff(&out, &reference(&f, v)) < 2e-5, "{w}×{h}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn any_view_inside_the_frame_matches_the_direct_filter(
            w in 8usize..200, h in 8usize..200, fx in 0.0f32..1.0, fy in 0.0f32..1.0, fs in 0.05f32..1.0,
            flip: bool, seed: u64,
        ) {
            let side = fs * w.min(h) as f32;
            let v = View { x: fx * (w as f32 - side), y: fy * (h as f32 - side), side, flip };
            let f = frame(w, h, seed);
            let mut out = vec![0.0; 3 * INPUT * INPUT];
            Plan::new(w, h, v).run(&f, &mut out, &mut Vec::new());
            let d = max_diff(&out, &reference(&f, v));
            prop_assert!(d < 2e-5, "{:?}: {}", v, d);
        }
    }
}
