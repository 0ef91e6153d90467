//! Method `ancuti`: the full multi-scale fusion of Ancuti, Ancuti, De Vleeschouwer & Bekaert,
//! "Color Balance and Fusion for Underwater Image Enhancement" (IEEE TIP 2018), of which the
//! paper's `fusion` (SPEC §1 step 4) is a single-scale simplification.
//!
//! From the white-balanced image `I` (SPEC §1 steps 1–2: red and, with `compensate_blue`,
//! blue compensation, then the Gray-World-guided colour balance), two inputs are derived:
//! 1. `I^γ`, γ = [`GAMMA`] (global contrast: white-balanced underwater frames look washed out);
//! 2. the normalised unsharp mask `N{2I − G_σ * I}`, `N` the per-channel linear stretch of
//!    its minimum and maximum to [0, 1] (`σ` the request's `sigma`), so edges are boosted with
//!    no clipping.
//!
//! Each input `k` gets the weight `W_k = W_L + W_S + W_Sat`: the absolute 4-neighbour
//! Laplacian of its luma, Achanta's frequency-tuned saliency (CIELab distance of the 5×5
//! binomially blurred pixel to the image's mean Lab colour, in Lab units), and the saturation
//! `sqrt(mean_c (C − luma)²)`. Normalised weights `(W_k + δ)/(Σ W + 2δ)`, δ = [`DELTA`], blend
//! the inputs level by level: `R_l = Σ_k G_l{W̄_k} · L_l{I_k}` over a Gaussian pyramid of the
//! weights and Laplacian pyramids of the inputs ([`levels`] levels, 5-tap binomial filter,
//! reflect-101 borders), then the pyramid is collapsed and rounded half up to 8 bits.
//!
//! Why each free choice is what it is, and what was measured, is in `docs/enhancement.md`.
//! Work is on planar `f32` buffers; all loops run over contiguous rows so LLVM vectorises them.

use super::unsharp::{gaussian_kernel, reflect101};
use image::RgbImage;
use multiversion::multiversion;

/// Exponent of the gamma-corrected input.
pub const GAMMA: f32 = 1.2;
/// Regularisation δ of the normalised weights (the paper's 0.1).
pub const DELTA: f32 = 0.1;
/// Most pyramid levels (reached at frames of 2048 px and more on the short side).
pub const MAX_LEVELS: usize = 8;

/// Pyramid levels for a `w×h` frame: `⌊log2(min(w, h))⌋ − 3`, clamped to `1..=8`, so the
/// coarsest level keeps 8–16 px on the short side (5 levels at 640×480).
pub fn levels(w: usize, h: usize) -> usize {
    let m = w.min(h).max(1);
    let log2 = (usize::BITS - 1 - m.leading_zeros()) as usize;
    log2.saturating_sub(3).clamp(1, MAX_LEVELS)
}

/// One channel, row-major.
#[derive(Debug, Clone, PartialEq)]
struct Plane {
    w: usize,
    h: usize,
    v: Vec<f32>,
}

impl Plane {
    fn new(w: usize, h: usize) -> Self {
        Plane {
            w,
            h,
            v: vec![0.0; w * h],
        }
    }

    fn row(&self, y: usize) -> &[f32] {
        &self.v[y * self.w..(y + 1) * self.w]
    }
}

/// `dst = Σ_k half[k]·(src[i−k] + src[i+k])` along rows (horizontal) with reflect-101 borders.
#[inline(always)]
fn blur_rows(src: &Plane, half: &[f32]) -> Plane {
    let r = half.len() - 1;
    let (w, h) = (src.w, src.h);
    let mut out = Plane::new(w, h);
    let mut pad = vec![0.0f32; w + 2 * r];
    for y in 0..h {
        let row = src.row(y);
        for (i, p) in pad.iter_mut().enumerate() {
            *p = row[reflect101(i as isize - r as isize, w)];
        }
        let o = &mut out.v[y * w..(y + 1) * w];
        for (o, &c) in o.iter_mut().zip(&pad[r..r + w]) {
            *o = half[0] * c;
        }
        for (k, &wk) in half.iter().enumerate().skip(1) {
            let (a, b) = (&pad[r - k..r - k + w], &pad[r + k..r + k + w]);
            for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                *o += wk * (a + b);
            }
        }
    }
    out
}

/// The same along columns, one output row at a time from whole input rows.
#[inline(always)]
fn blur_cols(src: &Plane, half: &[f32]) -> Plane {
    let (w, h) = (src.w, src.h);
    let mut out = Plane::new(w, h);
    for y in 0..h {
        let o = &mut out.v[y * w..(y + 1) * w];
        for (o, &c) in o.iter_mut().zip(src.row(y)) {
            *o = half[0] * c;
        }
        for (k, &wk) in half.iter().enumerate().skip(1) {
            let a = src.row(reflect101(y as isize - k as isize, h));
            let b = src.row(reflect101(y as isize + k as isize, h));
            for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                *o += wk * (a + b);
            }
        }
    }
    out
}

#[inline(always)]
fn blur(src: &Plane, half: &[f32]) -> Plane {
    blur_cols(&blur_rows(src, half), half)
}

/// Half of the 5-tap binomial kernel `[1, 4, 6, 4, 1]/16`, centre first.
const BINOMIAL: [f32; 3] = [6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

/// `row` with `r` reflect-101 samples added at each end, into `pad` (reused per row), so the
/// inner loops index without border tests.
#[inline(always)]
fn pad_row(row: &[f32], r: usize, pad: &mut Vec<f32>) {
    let n = row.len();
    pad.clear();
    pad.extend((0..r).map(|i| row[reflect101(i as isize - r as isize, n)]));
    pad.extend_from_slice(row);
    pad.extend((0..r).map(|i| row[reflect101((n + i) as isize, n)]));
}

/// Blur with the binomial kernel and keep the even samples: `⌈w/2⌉ × ⌈h/2⌉`.
///
/// The vertical pass runs first, at even rows only, over whole contiguous rows (it
/// vectorises); the horizontal pass, which reads every other sample, then runs on half the
/// rows.
#[inline(always)]
fn pyr_down(src: &Plane) -> Plane {
    let (w, h) = (src.w, src.h);
    let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
    let mut tmp = vec![0.0f32; w];
    let mut pad = Vec::with_capacity(w + 4);
    let mut out = Plane::new(w2, h2);
    for y2 in 0..h2 {
        let y = 2 * y2 as isize;
        let r = |d: isize| src.row(reflect101(y + d, h));
        let (c, u1, d1, u2, d2) = (r(0), r(-1), r(1), r(-2), r(2));
        for (i, t) in tmp.iter_mut().enumerate() {
            *t = BINOMIAL[0] * c[i] + BINOMIAL[1] * (u1[i] + d1[i]) + BINOMIAL[2] * (u2[i] + d2[i]);
        }
        pad_row(&tmp, 2, &mut pad);
        let o = &mut out.v[y2 * w2..(y2 + 1) * w2];
        for (o, p) in o.iter_mut().zip(pad.windows(5).step_by(2)) {
            *o = BINOMIAL[0] * p[2] + BINOMIAL[1] * (p[1] + p[3]) + BINOMIAL[2] * (p[0] + p[4]);
        }
    }
    out
}

/// `dst += sign · expand(src)`, where `expand` takes `src` to `dst`'s size (`⌈w/2⌉ = src.w`,
/// same for h): zero insertion then the binomial kernel ×4, i.e. even samples
/// `(x[i−1] + 6x[i] + x[i+1])/8`, odd ones `(x[i] + x[i+1])/2`, reflect-101 at the coarse
/// borders. Any linear expansion reconstructs exactly (the Laplacian levels are taken against
/// the same one); this is the standard one. Adding in place saves a full-size buffer and a
/// pass per level.
#[inline(always)]
fn pyr_up_add(src: &Plane, dst: &mut Plane, sign: f32) {
    let (sw, sh) = (src.w, src.h);
    let (w, h) = (dst.w, dst.h);
    // Horizontal expansion of every coarse row: even and odd outputs computed as two
    // contiguous arrays (vectorised), then interleaved.
    let mut tmp = Plane::new(w, sh);
    let mut pad = Vec::with_capacity(sw + 2);
    let (mut even, mut odd) = (vec![0.0f32; sw], vec![0.0f32; sw]);
    for y in 0..sh {
        pad_row(src.row(y), 1, &mut pad);
        let (a, b, c) = (&pad[..sw], &pad[1..sw + 1], &pad[2..sw + 2]);
        for (((e, &a), &b), &c) in even.iter_mut().zip(a).zip(b).zip(c) {
            *e = (a + 6.0 * b + c) * 0.125;
        }
        for ((o, &b), &c) in odd.iter_mut().zip(b).zip(c) {
            *o = (b + c) * 0.5;
        }
        let o = &mut tmp.v[y * w..(y + 1) * w];
        let mut pairs = o.chunks_exact_mut(2);
        for ((pair, &e), &d) in (&mut pairs).zip(&even).zip(&odd) {
            pair[0] = e;
            pair[1] = d;
        }
        if let [last] = pairs.into_remainder() {
            *last = even[sw - 1];
        }
    }
    for y in 0..h {
        let i = (y / 2) as isize;
        let r = |d: isize| tmp.row(reflect101(i + d, sh));
        let o = &mut dst.v[y * w..(y + 1) * w];
        if y % 2 == 0 {
            let (a, b, c) = (r(-1), r(0), r(1));
            let (s, s6) = (sign * 0.125, sign * 0.75);
            for (((o, &a), &b), &c) in o.iter_mut().zip(a).zip(b).zip(c) {
                *o += s * (a + c) + s6 * b;
            }
        } else {
            let (a, b) = (r(0), r(1));
            let s = sign * 0.5;
            for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                *o += s * (a + b);
            }
        }
    }
}

#[inline(always)]
fn gaussian_pyramid(p: Plane, n: usize) -> Vec<Plane> {
    let mut out = vec![p];
    for _ in 1..n {
        let next = pyr_down(out.last().expect("non-empty"));
        out.push(next);
    }
    out
}

/// Laplacian pyramid: `L_k = G_k − up(G_{k+1})`, the last level the coarsest Gaussian.
#[inline(always)]
fn laplacian_pyramid(p: Plane, n: usize) -> Vec<Plane> {
    let mut g = gaussian_pyramid(p, n);
    for k in 0..n - 1 {
        let (fine, coarse) = g.split_at_mut(k + 1);
        pyr_up_add(&coarse[0], &mut fine[k], -1.0);
    }
    g
}

/// Collapse a Laplacian pyramid: `R = L_0 + up(L_1 + up(…))`.
#[inline(always)]
fn collapse(mut levels: Vec<Plane>) -> Plane {
    let mut r = levels.pop().expect("at least one level");
    while let Some(mut l) = levels.pop() {
        pyr_up_add(&r, &mut l, 1.0);
        r = l;
    }
    r
}

// ---- weights ----------------------------------------------------------------------------

/// Samples of the lookup tables of the weight maps over [0, 1].
const LUT_STEPS: usize = 4096;

/// Tables for CIELab: sRGB decoding and the Lab `f(t)`, both sampled over [0, 1] and read with
/// linear interpolation (a weight map needs ~1e−5, not libm's `powf`/`cbrt` per sample).
/// Fixed-size tables, so reads clamped to `LUT_STEPS` need no bounds checks.
struct LabTables {
    linear: Box<Table>,
    f: Box<Table>,
}

/// `LUT_STEPS + 1` samples and a copy of the last, read as `table[i]`, `table[i + 1]`.
type Table = [f32; LUT_STEPS + 2];

impl LabTables {
    fn new() -> Self {
        let grid = |g: &dyn Fn(f64) -> f64| -> Box<Table> {
            let mut t = Box::new([0.0f32; LUT_STEPS + 2]);
            for (i, v) in t.iter_mut().enumerate() {
                *v = g((i as f64 / LUT_STEPS as f64).min(1.0)) as f32;
            }
            t
        };
        LabTables {
            linear: grid(&|c| {
                if c > 0.04045 {
                    ((c + 0.055) / 1.055).powf(2.4)
                } else {
                    c / 12.92
                }
            }),
            f: grid(&|t| {
                if t > 0.008856 {
                    t.cbrt()
                } else {
                    7.787 * t + 16.0 / 116.0
                }
            }),
        }
    }

    #[inline(always)]
    fn read(table: &Table, v: f32) -> f32 {
        let x = v.clamp(0.0, 1.0) * LUT_STEPS as f32;
        let i = (x as usize).min(LUT_STEPS);
        let t = x - i as f32;
        table[i] + t * (table[i + 1] - table[i])
    }

    /// CIELab of a linear-range RGB sample in [0, 1] (D65, 2°; L in 0..100).
    #[inline(always)]
    fn lab(&self, r: f32, g: f32, b: f32) -> [f32; 3] {
        let (r, g, b) = (
            Self::read(&self.linear, r),
            Self::read(&self.linear, g),
            Self::read(&self.linear, b),
        );
        let x = (0.412453 * r + 0.357580 * g + 0.180423 * b) / 0.95047;
        let y = 0.212671 * r + 0.715160 * g + 0.072169 * b;
        let z = (0.019334 * r + 0.119193 * g + 0.950227 * b) / 1.08883;
        let (fx, fy, fz) = (
            Self::read(&self.f, x),
            Self::read(&self.f, y),
            Self::read(&self.f, z),
        );
        [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
    }
}

/// Sum in eight independent lanes (vectorises; a single running sum cannot be reordered).
#[inline(always)]
fn sum(v: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += f64::from(x);
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|&x| f64::from(x)).sum();
    acc.iter().sum::<f64>() + tail
}

/// `W_L + W_S + W_Sat` of one input.
#[inline(always)]
fn weight(input: &[Plane; 3], tables: &LabTables) -> Plane {
    let (w, h) = (input[0].w, input[0].h);
    let n = w * h;
    let mut luma = Plane::new(w, h);
    let mut lab = [Plane::new(w, h), Plane::new(w, h), Plane::new(w, h)];
    let mut out = Plane::new(w, h);
    {
        let (r, g, b) = (&input[0].v[..n], &input[1].v[..n], &input[2].v[..n]);
        let [l0, l1, l2] = &mut lab;
        let (l0, l1, l2) = (&mut l0.v[..n], &mut l1.v[..n], &mut l2.v[..n]);
        let (luma, sat) = (&mut luma.v[..n], &mut out.v[..n]);
        for i in 0..n {
            let (r, g, b) = (r[i], g[i], b[i]);
            let l = 0.299 * r + 0.587 * g + 0.114 * b;
            luma[i] = l;
            // Saturation: deviation of the channels from the luma.
            sat[i] = (((r - l).powi(2) + (g - l).powi(2) + (b - l).powi(2)) / 3.0).sqrt();
            let c = tables.lab(r, g, b);
            (l0[i], l1[i], l2[i]) = (c[0], c[1], c[2]);
        }
    }
    let sum = [sum(&lab[0].v), sum(&lab[1].v), sum(&lab[2].v)];
    let mean = sum.map(|s| (s / n as f64) as f32);
    let [b0, b1, b2] = lab.map(|p| blur(&p, &BINOMIAL));
    for (((o, &a), &b), &c) in out.v.iter_mut().zip(&b0.v).zip(&b1.v).zip(&b2.v) {
        let (d0, d1, d2) = (mean[0] - a, mean[1] - b, mean[2] - c);
        *o += (d0 * d0 + d1 * d1 + d2 * d2).sqrt();
    }
    // Laplacian contrast of the luma, reflect-101 borders.
    let mut pad = Vec::with_capacity(w + 2);
    for y in 0..h {
        let up = luma.row(reflect101(y as isize - 1, h));
        let down = luma.row(reflect101(y as isize + 1, h));
        pad_row(luma.row(y), 1, &mut pad);
        let o = &mut out.v[y * w..(y + 1) * w];
        for (x, o) in o.iter_mut().enumerate() {
            let p = &pad[x..x + 3];
            *o += (up[x] + down[x] + p[0] + p[2] - 4.0 * p[1]).abs();
        }
    }
    out
}

/// The second input: `N{2I − G_σ * I}` per channel, `N` the min/max stretch to [0, 1]
/// (a constant channel is kept as it is).
#[inline(always)]
fn sharpened(base: &[Plane; 3], sigma: f32) -> [Plane; 3] {
    let k = gaussian_kernel(sigma);
    let half = &k[k.len() / 2..];
    base.clone().map(|p| {
        let g = if half.len() > 1 {
            blur(&p, half)
        } else {
            p.clone()
        };
        let mut u = p;
        for (u, &g) in u.v.iter_mut().zip(&g.v) {
            *u = 2.0 * *u - g;
        }
        let (lo, hi) =
            u.v.iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                    (a.min(v), b.max(v))
                });
        if hi > lo {
            let s = 1.0 / (hi - lo);
            u.v.iter_mut().for_each(|v| *v = (*v - lo) * s);
        } else {
            u.v.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
        }
        u
    })
}

/// Fuse the two inputs derived from the white-balanced 8-bit image `wb` (non-empty).
///
/// Compiled for AVX-512 and AVX2 besides the baseline and chosen at run time
/// (`multiversion`), with every step inlined into it: the loops are plain Rust that LLVM
/// vectorises wider where the features are there. No version reorders an addition or fuses a
/// multiply-add (Rust never contracts floating-point operations), so all give the same bytes.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn fuse(wb: &RgbImage, sigma: f32) -> RgbImage {
    let (w, h) = (wb.width() as usize, wb.height() as usize);
    let px = wb.as_raw();
    let planes_of = |f: &dyn Fn(u8) -> f32| -> [Plane; 3] {
        std::array::from_fn(|c| Plane {
            w,
            h,
            v: px.iter().skip(c).step_by(3).map(|&v| f(v)).collect(),
        })
    };
    let gamma: Vec<f32> = (0..256)
        .map(|i| (i as f64 / 255.0).powf(f64::from(GAMMA)) as f32)
        .collect();
    let input1 = planes_of(&|v| gamma[v as usize]);
    let input2 = sharpened(&planes_of(&|v| f32::from(v) / 255.0), sigma);

    let tables = LabTables::new();
    let w1 = weight(&input1, &tables);
    let w2 = weight(&input2, &tables);
    // Normalised weight of input 1; input 2's is its complement, at every pyramid level too
    // (the binomial filter is linear and keeps constants).
    let mut wn = w1;
    for (a, &b) in wn.v.iter_mut().zip(&w2.v) {
        *a = (*a + DELTA) / (*a + b + 2.0 * DELTA);
    }
    let n = levels(w, h);
    let gw = gaussian_pyramid(wn, n);

    // The fused pyramid `L{I2} + G{W̄1}·(L{I1} − L{I2})` collapses to
    // `I2 + collapse(G{W̄1}·L{I1 − I2})`: the pyramid is linear and collapsing `L{I2}` gives
    // `I2` back, so one Laplacian pyramid per channel (of the difference) does the work of two.
    let mut out = vec![0u8; px.len()];
    for (c, (a, b)) in input1.into_iter().zip(input2).enumerate() {
        let mut d = a;
        for (d, &b) in d.v.iter_mut().zip(&b.v) {
            *d -= b;
        }
        let mut ld = laplacian_pyramid(d, n);
        for (l, g) in ld.iter_mut().zip(&gw) {
            for (l, &g) in l.v.iter_mut().zip(&g.v) {
                *l *= g;
            }
        }
        let r = collapse(ld);
        for ((o, &v), &b) in out.iter_mut().skip(c).step_by(3).zip(&r.v).zip(&b.v) {
            *o = ((v + b) * 255.0 + 0.5).floor().clamp(0.0, 255.0) as u8;
        }
    }
    RgbImage::from_raw(wb.width(), wb.height(), out).expect("same size")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Plane {
        let mut p = Plane::new(w, h);
        for y in 0..h {
            for x in 0..w {
                p.v[y * w + x] = f(x, y);
            }
        }
        p
    }

    #[test]
    fn levels_follow_the_short_side() {
        assert_eq!(levels(640, 480), 5);
        assert_eq!(levels(720, 405), 5);
        assert_eq!(levels(3840, 2160), 8);
        assert_eq!(levels(1, 1), 1);
        assert_eq!(levels(31, 900), 1);
        assert_eq!(levels(32, 32), 2);
    }

    #[test]
    fn laplacian_pyramid_reconstructs_exactly_enough() {
        for (w, h) in [(37, 23), (64, 48), (5, 1), (1, 7)] {
            let p = plane(w, h, |x, y| ((x * 7 + y * 13) % 17) as f32 / 17.0);
            let n = levels(w, h).max(3);
            let r = collapse(laplacian_pyramid(p.clone(), n));
            let err =
                r.v.iter()
                    .zip(&p.v)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max);
            assert!(err < 1e-5, "{w}×{h}: {err}");
        }
    }

    #[test]
    fn pyramid_filters_keep_constants() {
        let p = plane(13, 9, |_, _| 0.25);
        let d = pyr_down(&p);
        assert_eq!((d.w, d.h), (7, 5));
        assert!(d.v.iter().all(|v| (v - 0.25).abs() < 1e-6));
        let mut u = Plane::new(13, 9);
        pyr_up_add(&d, &mut u, 1.0);
        assert!(u.v.iter().all(|v| (v - 0.25).abs() < 1e-6));
    }

    /// The binomial filter `[1, 4, 6, 4, 1]/16` at `(x, y)`, reflect-101, sample by sample.
    fn binomial_at(p: &Plane, x: usize, y: usize) -> f32 {
        let k = [1.0, 4.0, 6.0, 4.0, 1.0].map(|v: f32| v / 16.0);
        let mut s = 0.0;
        for (j, ky) in k.iter().enumerate() {
            for (i, kx) in k.iter().enumerate() {
                let yy = reflect101(y as isize + j as isize - 2, p.h);
                let xx = reflect101(x as isize + i as isize - 2, p.w);
                s += ky * kx * p.v[yy * p.w + xx];
            }
        }
        s
    }

    /// The expansion written as its definition: zero insertion, then the binomial kernel ×4
    /// with reflect-101 on the coarse grid.
    fn expand_naive(p: &Plane, w: usize, h: usize) -> Plane {
        let one = |sn: usize, i: usize| -> Vec<(usize, f32)> {
            let c = (i / 2) as isize;
            if i.is_multiple_of(2) {
                vec![
                    (reflect101(c - 1, sn), 0.125),
                    (c as usize, 0.75),
                    (reflect101(c + 1, sn), 0.125),
                ]
            } else {
                vec![(c as usize, 0.5), (reflect101(c + 1, sn), 0.5)]
            }
        };
        plane(w, h, |x, y| {
            let mut s = 0.0;
            for (yy, wy) in one(p.h, y) {
                for (xx, wx) in one(p.w, x) {
                    s += wy * wx * p.v[yy * p.w + xx];
                }
            }
            s
        })
    }

    #[test]
    fn pyramid_steps_match_their_definitions() {
        for (w, h) in [(37, 23), (64, 48), (5, 1), (1, 7), (2, 2), (9, 16)] {
            let p = plane(w, h, |x, y| ((x * 7 + y * 13) % 17) as f32 / 17.0 - 0.3);
            let d = pyr_down(&p);
            let want = plane(w.div_ceil(2), h.div_ceil(2), |x, y| {
                binomial_at(&p, 2 * x, 2 * y)
            });
            let err =
                d.v.iter()
                    .zip(&want.v)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max);
            assert!(err < 1e-5, "down {w}×{h}: {err}");

            let mut up = plane(w, h, |x, _| x as f32);
            let base = up.clone();
            pyr_up_add(&d, &mut up, -1.0);
            let e = expand_naive(&d, w, h);
            let err =
                up.v.iter()
                    .zip(&base.v)
                    .zip(&e.v)
                    .map(|((u, b), e)| (u - (b - e)).abs())
                    .fold(0.0, f32::max);
            assert!(err < 1e-5, "up {w}×{h}: {err}");
        }
    }

    /// One pyramid of the difference gives the same picture as the paper's two pyramids.
    #[test]
    fn difference_pyramid_fuses_like_two_pyramids() {
        let img = crate::enhance::synthetic::example_frame(200, 130);
        let got = fuse(&img, 1.5);
        // The paper's form, with the same inputs and weights.
        let (w, h) = (200usize, 130usize);
        let px = img.as_raw();
        let planes = |f: &dyn Fn(u8) -> f32| -> [Plane; 3] {
            std::array::from_fn(|c| Plane {
                w,
                h,
                v: px.iter().skip(c).step_by(3).map(|&v| f(v)).collect(),
            })
        };
        let i1 = planes(&|v| (f64::from(v) / 255.0).powf(f64::from(GAMMA)) as f32);
        let i2 = sharpened(&planes(&|v| f32::from(v) / 255.0), 1.5);
        let t = LabTables::new();
        let (w1, w2) = (weight(&i1, &t), weight(&i2, &t));
        let mut wn = w1;
        for (a, &b) in wn.v.iter_mut().zip(&w2.v) {
            *a = (*a + DELTA) / (*a + b + 2.0 * DELTA);
        }
        let n = levels(w, h);
        assert_eq!(n, 4);
        let gw = gaussian_pyramid(wn, n);
        let mut max_diff = 0i32;
        for c in 0..3 {
            let (la, lb) = (
                laplacian_pyramid(i1[c].clone(), n),
                laplacian_pyramid(i2[c].clone(), n),
            );
            let fused: Vec<Plane> = la
                .iter()
                .zip(&lb)
                .zip(&gw)
                .map(|((a, b), g)| Plane {
                    w: a.w,
                    h: a.h,
                    v: a.v
                        .iter()
                        .zip(&b.v)
                        .zip(&g.v)
                        .map(|((a, b), g)| g * a + (1.0 - g) * b)
                        .collect(),
                })
                .collect();
            let r = collapse(fused);
            for (o, &v) in got.as_raw().iter().skip(c).step_by(3).zip(&r.v) {
                let want = (v * 255.0 + 0.5).floor().clamp(0.0, 255.0) as i32;
                max_diff = max_diff.max((i32::from(*o) - want).abs());
            }
        }
        assert!(max_diff <= 1, "{max_diff}");
    }

    #[test]
    fn lab_tables_agree_with_the_exact_conversion() {
        let t = LabTables::new();
        let lut = crate::eval::quality::srgb_table();
        for p in [
            [0u8, 0, 0],
            [255, 255, 255],
            [12, 200, 99],
            [250, 3, 128],
            [1, 1, 2],
        ] {
            let exact = crate::eval::quality::lab_of(p, &lut);
            let got = t.lab(
                f32::from(p[0]) / 255.0,
                f32::from(p[1]) / 255.0,
                f32::from(p[2]) / 255.0,
            );
            for k in 0..3 {
                assert!(
                    (f64::from(got[k]) - exact[k]).abs() < 0.02,
                    "{p:?}: {got:?} vs {exact:?}"
                );
            }
        }
    }
}
