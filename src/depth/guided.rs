//! The guided filter of He, Sun and Tang (ECCV 2010), in its O(1) box-filter form.
//!
//! For guide `I`, input `p`, radius `r` and regulariser `eps`:
//! `a = cov(I, p) / (var(I) + eps)`, `b = mean(p) − a·mean(I)` over each `(2r+1)²` window,
//! then `q = mean(a)·I + mean(b)`.
//!
//! Borders: every box mean is taken over the window *clipped* to the image and divided by the
//! number of pixels actually inside it — the reference implementation's
//! `boxfilter(X, r) ./ boxfilter(ones, r)`. Nothing is padded or reflected, so a constant
//! input stays exactly constant up to rounding, right to the edge.
//!
//! Cost: each box mean is a vertical running column sum plus a horizontal running sum, so the
//! work per pixel does not depend on `r`. Sums are kept in f64 so that the running add/subtract
//! does not drift over a frame (a 640×480 frame is ~300 k additions per column sum).

use multiversion::multiversion;

use super::resize::{Taps, horizontal as interpolate_row};
use super::{DepthError, DepthMap};

/// Parameters of the guided filter (SPEC §2: radius 4, eps 0.01 by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuidedParams {
    /// Window radius `r`: windows are `(2r+1) × (2r+1)`.
    pub radius: u32,
    /// Regulariser `eps` (> 0, in the squared units of the guide, here [0, 1] luma).
    pub eps: f32,
}

impl Default for GuidedParams {
    fn default() -> Self {
        GuidedParams {
            radius: 4,
            eps: 0.01,
        }
    }
}

/// Largest accepted radius: beyond it every window of a 4K frame is the whole frame anyway.
pub const MAX_RADIUS: u32 = 1024;

impl GuidedParams {
    /// `radius` in 0..=1024 (0 leaves the input unchanged), `eps` finite and > 0.
    pub fn validate(&self) -> Result<(), DepthError> {
        if self.radius > MAX_RADIUS {
            return Err(DepthError::InvalidParameter(format!(
                "gf_radius must be at most {MAX_RADIUS}, got {}",
                self.radius
            )));
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(DepthError::InvalidParameter(format!(
                "gf_eps must be a finite number > 0, got {}",
                self.eps
            )));
        }
        Ok(())
    }
}

/// Valid parameters, a guide of the map's size, a map with pixels.
fn check_inputs(guide: &DepthMap, src: &DepthMap, params: GuidedParams) -> Result<(), DepthError> {
    params.validate()?;
    if (guide.width, guide.height) != (src.width, src.height) {
        return Err(DepthError::SizeMismatch(format!(
            "guide is {}×{} but the map is {}×{}",
            guide.width, guide.height, src.width, src.height
        )));
    }
    if src.data.is_empty() {
        return Err(DepthError::Empty(
            "cannot filter a map with no pixels".into(),
        ));
    }
    Ok(())
}

/// Apply the guided filter to `src` with `guide` (both the same size).
pub fn guided_filter(
    guide: &DepthMap,
    src: &DepthMap,
    params: GuidedParams,
) -> Result<DepthMap, DepthError> {
    check_inputs(guide, src, params)?;
    let data = guided_filter_plane(
        &guide.data,
        &src.data,
        src.width as usize,
        src.height as usize,
        params.radius as usize,
        params.eps as f64,
    );
    Ok(DepthMap::new(src.width, src.height, data))
}

/// The filter on raw row-major planes; `guide.len() == src.len() == w·h`, `w, h > 0`.
pub fn guided_filter_plane(
    guide: &[f32],
    src: &[f32],
    w: usize,
    h: usize,
    r: usize,
    eps: f64,
) -> Vec<f32> {
    assert!(w > 0 && h > 0, "guided_filter_plane: zero size");
    assert_eq!(guide.len(), w * h, "guided_filter_plane: guide size");
    assert_eq!(src.len(), w * h, "guided_filter_plane: src size");
    guided_impl(guide, src, w, h, r, eps)
}

/// Compiled for AVX2 besides the baseline and chosen at run time (`multiversion`; 4 f64 lanes
/// instead of SSE2's 2): the default x86-64 target has no AVX, and the sums are f64 for
/// accuracy, so this is where the speed is. Only plain adds and multiplies are used (no FMA
/// contraction), so both versions give bit-identical results. (AVX-512 was measured slower.)
#[multiversion(targets("x86_64+avx2"))]
fn guided_impl(guide: &[f32], src: &[f32], w: usize, h: usize, r: usize, eps: f64) -> Vec<f32> {
    let (a, b) = window_coefficients(guide, src, w, h, r, eps);

    // Pass 2: q = mean(a)·I + mean(b).
    let mut q: Vec<f32> = Vec::with_capacity(w * h);
    coefficient_means(&a, &b, w, h, r, |y, means| {
        let gi = &guide[y * w..(y + 1) * w];
        q.extend(
            means
                .iter()
                .zip(gi)
                .map(|(m, &i)| (m[0] * i as f64 + m[1]) as f32),
        );
    });
    q
}

/// Box means of the coefficient planes `a`, `b`, handed to `emit` row by row.
#[inline(always)]
fn coefficient_means(
    a: &[f32],
    b: &[f32],
    w: usize,
    h: usize,
    r: usize,
    emit: impl FnMut(usize, &[[f64; 2]]),
) {
    box_means::<2>(
        w,
        h,
        r,
        |y, row| {
            let ar = &a[y * w..(y + 1) * w];
            let br = &b[y * w..(y + 1) * w];
            for ((o, &av), &bv) in row.iter_mut().zip(ar).zip(br) {
                *o = [av as f64, bv as f64];
            }
        },
        emit,
    );
}

/// `mean(a)` and `mean(b)` of every pixel (pass 2 without the final `·I +`), for the
/// subsampled filter, which applies them to the full-resolution guide. Compiled like
/// [`guided_impl`].
#[multiversion(targets("x86_64+avx2"))]
fn mean_coefficients(
    guide: &[f32],
    src: &[f32],
    w: usize,
    h: usize,
    r: usize,
    eps: f64,
) -> (Vec<f32>, Vec<f32>) {
    let (a, b) = window_coefficients(guide, src, w, h, r, eps);
    let mut ma: Vec<f32> = Vec::with_capacity(w * h);
    let mut mb: Vec<f32> = Vec::with_capacity(w * h);
    coefficient_means(&a, &b, w, h, r, |_, means| {
        ma.extend(means.iter().map(|m| m[0] as f32));
        mb.extend(means.iter().map(|m| m[1] as f32));
    });
    (ma, mb)
}

/// Pass 1: means of I, p, I·p, I·I → the linear coefficients a, b of every window.
#[inline(always)]
fn window_coefficients(
    guide: &[f32],
    src: &[f32],
    w: usize,
    h: usize,
    r: usize,
    eps: f64,
) -> (Vec<f32>, Vec<f32>) {
    // Rows are emitted in order, so the outputs grow by `extend` (no zeroing pass).
    let mut a: Vec<f32> = Vec::with_capacity(w * h);
    let mut b: Vec<f32> = Vec::with_capacity(w * h);
    box_means::<4>(
        w,
        h,
        r,
        |y, row| {
            let gi = &guide[y * w..(y + 1) * w];
            let pi = &src[y * w..(y + 1) * w];
            for ((o, &i), &p) in row.iter_mut().zip(gi).zip(pi) {
                let (i, p) = (i as f64, p as f64);
                *o = [i, p, i * p, i * i];
            }
        },
        |y, means| {
            // The cancelling differences in f64; the division in f32 (its relative error is
            // far below the filter's own tolerance, and it vectorises).
            a.extend(means.iter().map(|&[mi, mp, mip, mii]| {
                let cov = (mip - mi * mp) as f32;
                let var = (mii - mi * mi + eps) as f32;
                cov / var
            }));
            let ar = &a[y * w..(y + 1) * w];
            b.extend(
                means
                    .iter()
                    .zip(ar)
                    .map(|(&[mi, mp, _, _], &av)| (mp - av as f64 * mi) as f32),
            );
        },
    );
    (a, b)
}

/// The fast guided filter (He and Sun, arXiv:1505.00996). The window coefficients are
/// computed on the guide and input downsampled by `subsample` (the mean of each
/// `subsample²` block, clipped at the right and bottom edges) with radius
/// `round(r / subsample)` (at least 1); their box means are upsampled bilinearly to full
/// size, and `q = mean(a)·I + mean(b)` uses the full-resolution guide, so edges stay where the
/// guide has them. About `subsample²` times less box-filter work; for an input that is smooth
/// at the scale of `subsample` the result is close to [`guided_filter`]'s (tested).
/// `subsample` 1 is [`guided_filter`] itself.
pub fn fast_guided_filter(
    guide: &DepthMap,
    src: &DepthMap,
    params: GuidedParams,
    subsample: u32,
) -> Result<DepthMap, DepthError> {
    if subsample <= 1 || params.radius == 0 {
        return guided_filter(guide, src, params);
    }
    check_inputs(guide, src, params)?;
    let (w, h, s) = (src.width as usize, src.height as usize, subsample as usize);
    let (lw, lh) = (w.div_ceil(s), h.div_ceil(s));
    let r = ((params.radius as usize + s / 2) / s).max(1);
    let gl = block_mean(&guide.data, w, h, s);
    let pl = block_mean(&src.data, w, h, s);
    let (ma, mb) = mean_coefficients(&gl, &pl, lw, lh, r, params.eps as f64);
    // Bilinear up: every low-resolution row is widened once, then each output row blends
    // two widened rows and applies them to the guide in the same pass.
    let (tx, ty) = (Taps::new(lw, w), Taps::new(lh, h));
    let widen = |plane: &[f32]| -> Vec<f32> {
        let mut out = vec![0.0f32; lh * w];
        for (o, row) in out.chunks_exact_mut(w).zip(plane.chunks_exact(lw)) {
            if w == 2 * lw {
                widen2(row, o);
            } else {
                interpolate_row(row, &tx, o);
            }
        }
        out
    };
    let (wa, wb) = (widen(&ma), widen(&mb));
    let mut data = Vec::with_capacity(w * h);
    for (y, gi) in guide.data.chunks_exact(w).enumerate() {
        let (y0, y1, wy) = (ty.lo[y], ty.hi[y], ty.w[y]);
        let (a0, a1) = (&wa[y0 * w..(y0 + 1) * w], &wa[y1 * w..(y1 + 1) * w]);
        let (b0, b1) = (&wb[y0 * w..(y0 + 1) * w], &wb[y1 * w..(y1 + 1) * w]);
        data.extend(gi.iter().zip(a0.iter().zip(a1)).zip(b0.iter().zip(b1)).map(
            |((&i, (&a0, &a1)), (&b0, &b1))| (a0 + (a1 - a0) * wy) * i + (b0 + (b1 - b0) * wy),
        ));
    }
    Ok(DepthMap::new(src.width, src.height, data))
}

/// Mean of each `s × s` block of a `w × h` plane (blocks clipped at the right and bottom
/// edges, divided by their true size): `w.div_ceil(s) × h.div_ceil(s)`.
fn block_mean(src: &[f32], w: usize, h: usize, s: usize) -> Vec<f32> {
    let (lw, lh) = (w.div_ceil(s), h.div_ceil(s));
    let mut out = Vec::with_capacity(lw * lh);
    let mut acc = vec![0.0f32; w];
    for ly in 0..lh {
        let rows = ly * s..((ly + 1) * s).min(h);
        let ny = rows.len();
        acc.fill(0.0);
        for y in rows {
            for (a, &v) in acc.iter_mut().zip(&src[y * w..(y + 1) * w]) {
                *a += v;
            }
        }
        let inv = 1.0 / (s * ny) as f32;
        if s == 2 {
            // Pairs, so the loop vectorises (the general one sums chunks one by one).
            let pairs = acc.chunks_exact(2);
            let last = pairs.remainder().first().map(|&v| v / ny as f32);
            out.extend(pairs.map(|c| (c[0] + c[1]) * inv));
            out.extend(last);
        } else {
            out.extend(
                acc.chunks(s)
                    .map(|c| c.iter().sum::<f32>() / (c.len() * ny) as f32),
            );
        }
    }
    out
}

/// Bilinear ×2 along a row (half-pixel centres, edge replication), `out.len() == 2·row.len()`:
/// between source pixels `k` and `k+1` the two outputs are `¾·row[k] + ¼·row[k+1]` and
/// `¼·row[k] + ¾·row[k+1]`; the first and last outputs repeat the edge pixels. The taps of
/// [`Taps`] for a factor of exactly 2, without loading an index per pixel.
fn widen2(row: &[f32], out: &mut [f32]) {
    let n = row.len();
    assert_eq!(out.len(), 2 * n, "widen2: output length");
    out[0] = row[0];
    out[2 * n - 1] = row[n - 1];
    for (o, p) in out[1..2 * n - 1].chunks_exact_mut(2).zip(row.windows(2)) {
        o[0] = 0.75 * p[0] + 0.25 * p[1];
        o[1] = 0.25 * p[0] + 0.75 * p[1];
    }
}

/// Box means (clipped window, true count) of `w × h` planes of radius `r`, one plane.
pub fn box_mean(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    assert!(w > 0 && h > 0, "box_mean: zero size");
    assert_eq!(src.len(), w * h, "box_mean: buffer size");
    let mut out = vec![0.0f32; w * h];
    box_means::<1>(
        w,
        h,
        r,
        |y, row| {
            for (o, &v) in row.iter_mut().zip(&src[y * w..(y + 1) * w]) {
                *o = [v as f64];
            }
        },
        |y, means| {
            for (o, m) in out[y * w..(y + 1) * w].iter_mut().zip(means) {
                *o = m[0] as f32;
            }
        },
    );
    out
}

/// Number of indices of `0..n` within `r` of `i`.
#[inline]
fn window_count(i: usize, r: usize, n: usize) -> usize {
    (i + r).min(n - 1) - i.saturating_sub(r) + 1
}

/// Sliding box means of `C` interleaved channels, produced row by row.
///
/// `fill(y, row)` writes the `C` channel values of source row `y`; `emit(y, means)` receives
/// the box means of output row `y`. A row is filled once when it enters the vertical window
/// and once more when it leaves it (recomputing is cheaper than keeping `2r+1` rows).
///
/// The column sums live in a buffer with `r + 1` zero columns on each side, so the horizontal
/// running sum needs no border cases: columns outside the image contribute zero, and the
/// clipped window's true pixel count is applied as a separate factor.
#[inline(always)]
fn box_means<const C: usize>(
    w: usize,
    h: usize,
    r: usize,
    mut fill: impl FnMut(usize, &mut [[f64; C]]),
    mut emit: impl FnMut(usize, &[[f64; C]]),
) {
    let pad = r + 1;
    let mut padded = vec![[0.0f64; C]; w + 2 * pad];
    let mut enter = vec![[0.0f64; C]; w];
    let mut leave = vec![[0.0f64; C]; w];
    let mut means = vec![[0.0f64; C]; w];
    let inv_cx: Vec<f64> = (0..w).map(|x| 1.0 / window_count(x, r, w) as f64).collect();

    for y in 0..=r.min(h - 1) {
        fill(y, &mut enter);
        for (s, v) in padded[pad..pad + w].iter_mut().zip(&enter) {
            for c in 0..C {
                s[c] += v[c];
            }
        }
    }
    for y in 0..h {
        let inv_cy = 1.0 / window_count(y, r, h) as f64;
        horizontal(&padded, r, &inv_cx, inv_cy, &mut means);
        emit(y, &means);
        if y + 1 == h {
            break;
        }
        // Window of row y+1 is [y+1−r, y+1+r]: row y+1+r enters, row y−r leaves.
        let cols = &mut padded[pad..pad + w];
        match (y + 1 + r < h, y >= r) {
            (true, true) => {
                fill(y + 1 + r, &mut enter);
                fill(y - r, &mut leave);
                for ((s, a), b) in cols.iter_mut().zip(&enter).zip(&leave) {
                    for c in 0..C {
                        s[c] += a[c] - b[c];
                    }
                }
            }
            (true, false) => {
                fill(y + 1 + r, &mut enter);
                for (s, a) in cols.iter_mut().zip(&enter) {
                    for c in 0..C {
                        s[c] += a[c];
                    }
                }
            }
            (false, true) => {
                fill(y - r, &mut leave);
                for (s, b) in cols.iter_mut().zip(&leave) {
                    for c in 0..C {
                        s[c] -= b[c];
                    }
                }
            }
            (false, false) => {}
        }
    }
}

/// Independent running sums per row: the row is cut into this many segments walked in
/// lockstep, so the additions of one segment hide the latency of the others.
const LANES: usize = 4;

/// Horizontal running sum of one row of zero-padded column sums, scaled to means.
///
/// The window of column `x` is `padded[x+1 ..= x+2r+1]`; moving to `x+1`, `padded[x+2r+2]`
/// enters and `padded[x+1]` leaves (combined before the add: one dependent addition per
/// pixel and segment).
#[inline(always)]
fn horizontal<const C: usize>(
    padded: &[[f64; C]],
    r: usize,
    inv_cx: &[f64],
    inv_cy: f64,
    out: &mut [[f64; C]],
) {
    let w = out.len();
    let span = 2 * r + 1;
    let seg = w.div_ceil(LANES);
    // Segment k covers x in k·seg .. min((k+1)·seg, w); all but possibly the last are full.
    let mut acc = [[0.0f64; C]; LANES];
    for (k, a) in acc.iter_mut().enumerate() {
        let x0 = k * seg;
        if x0 < w {
            for s in &padded[x0 + 1..x0 + 1 + span] {
                for c in 0..C {
                    a[c] += s[c];
                }
            }
        }
    }
    let step = |acc: &mut [f64; C], x: usize, out: &mut [[f64; C]]| {
        let k = inv_cx[x] * inv_cy;
        let (a, b) = (&padded[x + span + 1], &padded[x + 1]);
        for c in 0..C {
            out[x][c] = acc[c] * k;
            acc[c] += a[c] - b[c];
        }
    };
    if (LANES - 1) * seg >= w {
        // Rows too short for every segment to be non-empty: one running sum.
        let mut a = acc[0];
        for x in 0..w {
            step(&mut a, x, out);
        }
        return;
    }
    // The last segment has 1..=seg columns; all segments are valid below its length.
    let full = w - (LANES - 1) * seg;
    // Every segment is valid for i < full (the last one may be shorter than seg).
    for i in 0..full {
        for (k, a) in acc.iter_mut().enumerate() {
            step(a, k * seg + i, out);
        }
    }
    for i in full..seg {
        for (k, a) in acc.iter_mut().enumerate() {
            let x = k * seg + i;
            if x < w {
                step(a, x, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_counts_clip_at_borders() {
        assert_eq!(window_count(0, 2, 10), 3);
        assert_eq!(window_count(1, 2, 10), 4);
        assert_eq!(window_count(5, 2, 10), 5);
        assert_eq!(window_count(9, 2, 10), 3);
        assert_eq!(window_count(0, 20, 3), 3);
    }

    #[test]
    fn block_means_divide_clipped_blocks_by_their_size() {
        // 3×3, s = 2: blocks 2×2, 1×2, 2×1, 1×1.
        let src = [1.0, 3.0, 10.0, 5.0, 7.0, 20.0, 2.0, 4.0, 100.0];
        assert_eq!(block_mean(&src, 3, 3, 2), vec![4.0, 15.0, 3.0, 100.0]);
    }

    fn map(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> DepthMap {
        DepthMap::new(
            w,
            h,
            (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| f(x, y))
                .collect(),
        )
    }

    #[test]
    fn fast_filter_with_subsample_one_is_the_filter() {
        let g = map(31, 17, |x, y| ((x * 7 + y * 3) % 11) as f32 / 11.0);
        let p = map(31, 17, |x, y| (x as f32 * 0.3).sin() + y as f32 * 0.05);
        let params = GuidedParams::default();
        let full = guided_filter(&g, &p, params).unwrap();
        assert_eq!(fast_guided_filter(&g, &p, params, 1).unwrap(), full);
    }

    #[test]
    fn fast_filter_keeps_constants_on_odd_sizes() {
        for ((w, h), s) in [((37, 23), 2), ((38, 24), 2), ((37, 23), 3), ((37, 23), 4)] {
            let g = map(w, h, |x, y| ((x * 5 + y * 11) % 13) as f32 / 13.0);
            let p = map(w, h, |_, _| 2.5);
            let q = fast_guided_filter(&g, &p, GuidedParams::default(), s).unwrap();
            assert_eq!((q.width, q.height), (w, h));
            for v in &q.data {
                assert!((v - 2.5).abs() < 1e-5, "{w}×{h}, s = {s}: {v}");
            }
        }
    }

    /// A depth step at a guide edge, on smooth ramps: the subsampled filter keeps the step at
    /// the guide's edge (it applies the coefficients to the full-resolution guide) and stays
    /// close to the full filter everywhere.
    #[test]
    fn fast_filter_follows_guide_edges_like_the_full_filter() {
        let (w, h) = (64, 48);
        let g = map(
            w,
            h,
            |x, y| if x < 33 { 0.2 } else { 0.8 } + 0.001 * y as f32,
        );
        let p = map(
            w,
            h,
            |x, y| if x < 33 { 1.0 } else { 2.0 } + 0.01 * x as f32 + 0.005 * y as f32,
        );
        let params = GuidedParams {
            radius: 4,
            eps: 0.01,
        };
        let full = guided_filter(&g, &p, params).unwrap();
        let fast = fast_guided_filter(&g, &p, params, 2).unwrap();
        let at = |m: &DepthMap, x: u32, y: u32| m.data[(y * w + x) as usize];
        for y in [0, 20, 47] {
            let jump = at(&fast, 33, y) - at(&fast, 32, y);
            assert!(jump > 0.8, "row {y}: step of {jump} at the edge");
        }
        let mean_diff: f32 = full
            .data
            .iter()
            .zip(&fast.data)
            .map(|(a, b)| (a - b).abs())
            .sum::<f32>()
            / full.data.len() as f32;
        assert!(mean_diff < 0.01, "mean |fast − full| = {mean_diff}");
    }

    #[test]
    fn widening_by_two_is_the_bilinear_resize() {
        for (n, out_len) in [(1, 2), (2, 4), (5, 10), (8, 16), (320, 640)] {
            let row: Vec<f32> = (0..n).map(|i| (i * i) as f32 * 0.5 - i as f32).collect();
            let mut fast = vec![f32::NAN; out_len];
            widen2(&row, &mut fast);
            let mut want = vec![0.0; out_len];
            interpolate_row(&row, &Taps::new(n, out_len), &mut want);
            for (i, (a, b)) in fast.iter().zip(&want).enumerate() {
                assert!(
                    (a - b).abs() < 1e-5,
                    "n {n} → {out_len}, at {i}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn box_mean_of_a_ramp_row() {
        // 1×5 row 0..4, r = 1: [0.5, 1, 2, 3, 3.5].
        let out = box_mean(&[0.0, 1.0, 2.0, 3.0, 4.0], 5, 1, 1);
        assert_eq!(out, vec![0.5, 1.0, 2.0, 3.0, 3.5]);
    }
}
