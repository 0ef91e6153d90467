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

fn blur(src: &Plane, half: &[f32]) -> Plane {
    blur_cols(&blur_rows(src, half), half)
}

/// Half of the 5-tap binomial kernel `[1, 4, 6, 4, 1]/16`, centre first.
const BINOMIAL: [f32; 3] = [6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

/// `row` with `r` reflect-101 samples added at each end, into `pad` (reused per row), so the
/// inner loops index without border tests.
fn pad_row(row: &[f32], r: usize, pad: &mut Vec<f32>) {
    let n = row.len();
    pad.clear();
    pad.extend((0..r).map(|i| row[reflect101(i as isize - r as isize, n)]));
    pad.extend_from_slice(row);
    pad.extend((0..r).map(|i| row[reflect101((n + i) as isize, n)]));
}

/// Blur with the binomial kernel and keep the even samples: `⌈w/2⌉ × ⌈h/2⌉`.
fn pyr_down(src: &Plane) -> Plane {
    let (w, h) = (src.w, src.h);
    let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
    // Horizontal pass at even columns only.
    let mut tmp = Plane::new(w2, h);
    let mut pad = Vec::with_capacity(w + 4);
    for y in 0..h {
        pad_row(src.row(y), 2, &mut pad);
        let o = &mut tmp.v[y * w2..(y + 1) * w2];
        for (x2, o) in o.iter_mut().enumerate() {
            let p = &pad[2 * x2..2 * x2 + 5];
            *o = BINOMIAL[0] * p[2] + BINOMIAL[1] * (p[1] + p[3]) + BINOMIAL[2] * (p[0] + p[4]);
        }
    }
    // Vertical pass at even rows only.
    let mut out = Plane::new(w2, h2);
    for y2 in 0..h2 {
        let y = 2 * y2 as isize;
        let r = |d: isize| tmp.row(reflect101(y + d, h));
        let (c, u1, d1, u2, d2) = (r(0), r(-1), r(1), r(-2), r(2));
        let o = &mut out.v[y2 * w2..(y2 + 1) * w2];
        for (i, o) in o.iter_mut().enumerate() {
            *o = BINOMIAL[0] * c[i] + BINOMIAL[1] * (u1[i] + d1[i]) + BINOMIAL[2] * (u2[i] + d2[i]);
        }
    }
    out
}

/// Expand `src` to `w×h` (`⌈w/2⌉ = src.w`, same for h): zero insertion then the binomial
/// kernel ×4, i.e. even samples `(x[i−1] + 6x[i] + x[i+1])/8`, odd ones `(x[i] + x[i+1])/2`,
/// reflect-101 at the coarse borders. Any linear expansion reconstructs exactly (the
/// Laplacian levels are taken against the same one); this is the standard one.
fn pyr_up(src: &Plane, w: usize, h: usize) -> Plane {
    let (sw, sh) = (src.w, src.h);
    let mut tmp = Plane::new(w, sh);
    let mut pad = Vec::with_capacity(sw + 2);
    for y in 0..sh {
        pad_row(src.row(y), 1, &mut pad);
        let o = &mut tmp.v[y * w..(y + 1) * w];
        // Output pair (2i, 2i + 1) from coarse samples i − 1, i, i + 1 (pad[i..i + 3]).
        for (i, pair) in o.chunks_mut(2).enumerate() {
            let p = &pad[i..i + 3];
            pair[0] = (p[0] + 6.0 * p[1] + p[2]) * 0.125;
            if let Some(odd) = pair.get_mut(1) {
                *odd = (p[1] + p[2]) * 0.5;
            }
        }
    }
    let mut out = Plane::new(w, h);
    for y in 0..h {
        let i = (y / 2) as isize;
        let r = |d: isize| tmp.row(reflect101(i + d, sh));
        let o = &mut out.v[y * w..(y + 1) * w];
        if y % 2 == 0 {
            let (a, b, c) = (r(-1), r(0), r(1));
            for (j, o) in o.iter_mut().enumerate() {
                *o = (a[j] + 6.0 * b[j] + c[j]) * 0.125;
            }
        } else {
            let (a, b) = (r(0), r(1));
            for (j, o) in o.iter_mut().enumerate() {
                *o = (a[j] + b[j]) * 0.5;
            }
        }
    }
    out
}

fn gaussian_pyramid(p: Plane, n: usize) -> Vec<Plane> {
    let mut out = vec![p];
    for _ in 1..n {
        let next = pyr_down(out.last().expect("non-empty"));
        out.push(next);
    }
    out
}

/// Laplacian pyramid: `L_k = G_k − up(G_{k+1})`, the last level the coarsest Gaussian.
fn laplacian_pyramid(p: Plane, n: usize) -> Vec<Plane> {
    let mut g = gaussian_pyramid(p, n);
    for k in 0..n - 1 {
        let up = pyr_up(&g[k + 1], g[k].w, g[k].h);
        for (a, b) in g[k].v.iter_mut().zip(&up.v) {
            *a -= b;
        }
    }
    g
}

// ---- weights ----------------------------------------------------------------------------

/// Samples of the lookup tables of the weight maps over [0, 1].
const LUT_STEPS: usize = 4096;

/// Tables for CIELab: sRGB decoding and the Lab `f(t)`, both sampled over [0, 1] and read with
/// linear interpolation (a weight map needs ~1e−5, not libm's `powf`/`cbrt` per sample).
struct LabTables {
    linear: Vec<f32>,
    f: Vec<f32>,
}

impl LabTables {
    fn new() -> Self {
        let grid = |g: &dyn Fn(f64) -> f64| -> Vec<f32> {
            (0..=LUT_STEPS + 1)
                .map(|i| g((i as f64 / LUT_STEPS as f64).min(1.0)) as f32)
                .collect()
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
    fn read(table: &[f32], v: f32) -> f32 {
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

/// `W_L + W_S + W_Sat` of one input.
fn weight(input: &[Plane; 3], tables: &LabTables) -> Plane {
    let (w, h) = (input[0].w, input[0].h);
    let n = w * h;
    let mut luma = Plane::new(w, h);
    let mut lab = [Plane::new(w, h), Plane::new(w, h), Plane::new(w, h)];
    let mut sum = [0.0f64; 3];
    let mut out = Plane::new(w, h);
    for i in 0..n {
        let (r, g, b) = (input[0].v[i], input[1].v[i], input[2].v[i]);
        let l = 0.299 * r + 0.587 * g + 0.114 * b;
        luma.v[i] = l;
        // Saturation: deviation of the channels from the luma.
        let sat = (((r - l).powi(2) + (g - l).powi(2) + (b - l).powi(2)) / 3.0).sqrt();
        out.v[i] = sat;
        let c = tables.lab(r, g, b);
        for k in 0..3 {
            lab[k].v[i] = c[k];
            sum[k] += f64::from(c[k]);
        }
    }
    let mean = sum.map(|s| (s / n as f64) as f32);
    let blurred = lab.map(|p| blur(&p, &BINOMIAL));
    for i in 0..n {
        let d0 = mean[0] - blurred[0].v[i];
        let d1 = mean[1] - blurred[1].v[i];
        let d2 = mean[2] - blurred[2].v[i];
        out.v[i] += (d0 * d0 + d1 * d1 + d2 * d2).sqrt();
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

    let mut out = vec![0u8; px.len()];
    for (c, (a, b)) in input1.into_iter().zip(input2).enumerate() {
        let la = laplacian_pyramid(a, n);
        let lb = laplacian_pyramid(b, n);
        // Fused level: L{I2} + G{W̄1}·(L{I1} − L{I2}).
        let mut fused: Vec<Plane> = lb;
        for ((f, a), g) in fused.iter_mut().zip(&la).zip(&gw) {
            for ((f, &a), &g) in f.v.iter_mut().zip(&a.v).zip(&g.v) {
                *f += g * (a - *f);
            }
        }
        let mut r = fused.pop().expect("at least one level");
        while let Some(mut l) = fused.pop() {
            let up = pyr_up(&r, l.w, l.h);
            for (a, &b) in l.v.iter_mut().zip(&up.v) {
                *a += b;
            }
            r = l;
        }
        for (o, &v) in out.iter_mut().skip(c).step_by(3).zip(&r.v) {
            *o = (v * 255.0 + 0.5).floor().clamp(0.0, 255.0) as u8;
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
            let mut l = laplacian_pyramid(p.clone(), n);
            let mut r = l.pop().unwrap();
            while let Some(mut k) = l.pop() {
                let up = pyr_up(&r, k.w, k.h);
                k.v.iter_mut().zip(&up.v).for_each(|(a, b)| *a += b);
                r = k;
            }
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
        let u = pyr_up(&d, 13, 9);
        assert!(u.v.iter().all(|v| (v - 0.25).abs() < 1e-6));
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
