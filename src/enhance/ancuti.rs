//! Methods `ancuti` and `ancuti2018`, after Ancuti, Ancuti, De Vleeschouwer & Bekaert,
//! "Color Balance and Fusion for Underwater Image Enhancement" (IEEE TIP 2018).
//!
//! **`ancuti`** is that paper's colour-balance half with constants chosen on voted-reference
//! data: the red channel compensated as its eq. 4 does (not the blue: [`BALANCE_COMPENSATE_BLUE`]),
//! then SPEC §1's Gray-World-guided white balance with saturation [`BALANCE_ALPHA`]. Its fusion
//! half is left out, because on both shared voted-reference sets (55 pairs) every amount of it
//! cost PSNR; the selection and the tables are in docs/enhancement.md, "Choosing `ancuti`".
//!
//! **`ancuti2018`** is the full multi-scale fusion, described below, of which the paper's
//! `fusion` (SPEC §1 step 4) is a single-scale simplification.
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
//! reflect-101 borders), then the pyramid is collapsed and rounded half up to 8 bits. With
//! two inputs this is computed as `I_2 + collapse(G{W̄_1}·L{I_1 − I_2})`, one pyramid per
//! channel (see `fuse`).
//!
//! Why each free choice is what it is, and what was measured, is in `docs/enhancement.md`.
//! Work is on planar `f32` buffers; all loops run over contiguous rows so LLVM vectorises them.

use super::unsharp::{gaussian_kernel, reflect101};
use crate::eval::quality::srgb_decode;
use image::RgbImage;
use multiversion::multiversion;

/// `ancuti` compensates the red channel only, as Ancuti et al. 2018's eq. 4 does (the
/// pipeline's default also compensates blue). Chosen with [`BALANCE_ALPHA`] on uieb-dev and
/// confirmed on LSUI, and the other way round: both directions pick the same pair.
pub const BALANCE_COMPENSATE_BLUE: bool = false;
/// Saturation fraction of `ancuti`'s white balance (the pipeline's default is 0.005): clipping
/// fewer pixels stretches less, and both sets' references have a lower spread than the default
/// white balance gives. Chosen from {0.001, …, 0.005} as above.
pub const BALANCE_ALPHA: f32 = 0.003;

/// Exponent of the gamma-corrected input of `ancuti2018`.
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

/// Columns per block of [`blur`]'s passes: 64 floats are four AVX-512 registers, so a block's
/// sum over all taps stays in registers instead of going through memory once per tap.
const BLUR_BLOCK: usize = 64;

/// Separable blur with the symmetric kernel whose centre-first half is `half`, reflect-101
/// borders: per output row, the vertical pass into a padded row buffer, then the horizontal
/// pass, appended to the output (no intermediate plane, and no zero-filled output to
/// overwrite). Both passes run in blocks of [`BLUR_BLOCK`] columns, all taps per block.
#[inline(always)]
fn blur(src: &Plane, half: &[f32]) -> Plane {
    let r = half.len() - 1;
    let (w, h) = (src.w, src.h);
    let mut out = Vec::with_capacity(w * h);
    let mut pad = vec![0.0f32; w + 2 * r];
    let mut row = vec![0.0f32; w];
    // Start of the source row at vertical offset `k − r`.
    let mut at = vec![0usize; 2 * r + 1];
    for y in 0..h {
        for (k, a) in at.iter_mut().enumerate() {
            *a = reflect101(y as isize + k as isize - r as isize, h) * w;
        }
        taps(&src.v, &at, half, &mut pad[r..r + w]);
        for i in 0..r {
            pad[i] = pad[r + reflect101(i as isize - r as isize, w)];
            pad[r + w + i] = pad[r + reflect101((w + i) as isize, w)];
        }
        // The horizontal taps are the same sum over shifted windows of `pad`.
        for (k, a) in at.iter_mut().enumerate() {
            *a = k;
        }
        taps(&pad, &at, half, &mut row);
        out.extend_from_slice(&row);
    }
    Plane { w, h, v: out }
}

/// `out[x] = half[0]·v[at[r] + x] + Σ_k half[k]·(v[at[r − k] + x] + v[at[r + k] + x])`.
#[inline(always)]
fn taps(v: &[f32], at: &[usize], half: &[f32], out: &mut [f32]) {
    let r = half.len() - 1;
    let w = out.len();
    let mut x0 = 0;
    while x0 + BLUR_BLOCK <= w {
        let mut acc = [0.0f32; BLUR_BLOCK];
        let c = &v[at[r] + x0..at[r] + x0 + BLUR_BLOCK];
        for i in 0..BLUR_BLOCK {
            acc[i] = half[0] * c[i];
        }
        for (k, &wk) in half.iter().enumerate().skip(1) {
            let a = &v[at[r - k] + x0..at[r - k] + x0 + BLUR_BLOCK];
            let b = &v[at[r + k] + x0..at[r + k] + x0 + BLUR_BLOCK];
            for i in 0..BLUR_BLOCK {
                acc[i] += wk * (a[i] + b[i]);
            }
        }
        out[x0..x0 + BLUR_BLOCK].copy_from_slice(&acc);
        x0 += BLUR_BLOCK;
    }
    for (x, o) in out.iter_mut().enumerate().skip(x0) {
        let mut acc = half[0] * v[at[r] + x];
        for (k, &wk) in half.iter().enumerate().skip(1) {
            acc += wk * (v[at[r - k] + x] + v[at[r + k] + x]);
        }
        *o = acc;
    }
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

// CIELab by arithmetic only: `powf`/`cbrt` from libm are calls LLVM cannot vectorise, lookup
// tables turn into gathers (16 ns a pixel for the conversion), and a division costs as much as
// a dozen multiplications. The two powers are Newton iterations for an inverse root from a
// bit-level first guess (the trick of the fast inverse square root): multiplications only,
// and they vectorise. Their error bounds are checked by tests.

/// `y^2.4 = (y·y^(−1/5))³` for `y ∈ [0.05, 1]`: the bit-level first guess of `y^(−1/5)`
/// (relative error < 4 %), three Newton steps `r ← r·(6 − y·r⁵)/5` (no division), then the
/// cube; relative error < 1e−6.
#[inline(always)]
fn pow_2_4(y: f32) -> f32 {
    let mut r = f32::from_bits(0x4c2b_ac71_u32.wrapping_sub(y.to_bits() / 5));
    for _ in 0..3 {
        let r2 = r * r;
        r *= 6.0 / 5.0 - (1.0 / 5.0) * y * (r2 * r2 * r);
    }
    let p = y * r;
    p * p * p
}

/// sRGB decoding of `c`, clamped to [0, 1] first (NaN to 0).
#[inline(always)]
#[expect(clippy::manual_clamp, reason = "clamp keeps NaN; max/min map it to 0")]
fn srgb_linear(c: f32) -> f32 {
    let c = c.max(0.0).min(1.0);
    // The power is computed for every lane (no branch), on an argument kept in its range.
    let p = pow_2_4(((c + 0.055) * (1.0 / 1.055)).max(0.05));
    if c > 0.04045 { p } else { c * (1.0 / 12.92) }
}

/// `∛x` for `x ∈ [0.008, 2]`: the bit-level first guess of `x^(−1/3)` (relative error
/// < 4 %), three Newton steps `r ← r·(4 − x·r³)/3` (no division; < 5e−7), then `x·r²`.
#[inline(always)]
fn cbrt_fast(x: f32) -> f32 {
    let mut r = f32::from_bits(0x54a2_fa8c_u32.wrapping_sub(x.to_bits() / 3));
    for _ in 0..3 {
        r *= 4.0 / 3.0 - (1.0 / 3.0) * x * (r * r * r);
    }
    x * (r * r)
}

/// The CIELab `f(t)`: `∛t` above 0.008856, the linear toe below.
#[inline(always)]
fn lab_f(t: f32) -> f32 {
    let root = cbrt_fast(t.clamp(0.008, 2.0));
    if t > 0.008856 {
        root
    } else {
        7.787 * t + 16.0 / 116.0
    }
}

/// Pixels per block of [`lab`] (its scratch arrays live on the stack).
const LAB_BLOCK: usize = 256;

/// CIELab (D65, 2°; L in 0..100) of sRGB planes with channels in [0, 1] (clamped; NaN to 0),
/// into `out`; with `decoded`, `rgb` holds linear values already (no sRGB decoding).
///
/// Worked in blocks, one step per plane: with the three channels of a pixel in one loop
/// body, LLVM packs the three into one vector per pixel and vectorises nothing across pixels
/// (22 ns a pixel); plane by plane, every pass runs at the full vector width.
#[inline(always)]
fn lab(rgb: [&[f32]; 3], decoded: bool, out: [&mut [f32]; 3]) {
    let n = rgb[0].len();
    assert!(rgb.iter().all(|c| c.len() == n) && out.iter().all(|c| c.len() == n));
    let [o0, o1, o2] = out;
    let mut lin = [[0.0f32; LAB_BLOCK]; 3];
    let mut f = [[0.0f32; LAB_BLOCK]; 3];
    for start in (0..n).step_by(LAB_BLOCK) {
        let end = (start + LAB_BLOCK).min(n);
        let len = end - start;
        for (lin, src) in lin.iter_mut().zip(rgb) {
            if decoded {
                lin[..len].copy_from_slice(&src[start..end]);
            } else {
                for (d, &s) in lin[..len].iter_mut().zip(&src[start..end]) {
                    *d = srgb_linear(s);
                }
            }
        }
        let [r, g, b] = &lin;
        let [fx, fy, fz] = &mut f;
        for k in 0..len {
            fx[k] = (0.412453 * r[k] + 0.357580 * g[k] + 0.180423 * b[k]) * (1.0 / 0.95047);
        }
        for k in 0..len {
            fy[k] = 0.212671 * r[k] + 0.715160 * g[k] + 0.072169 * b[k];
        }
        for k in 0..len {
            fz[k] = (0.019334 * r[k] + 0.119193 * g[k] + 0.950227 * b[k]) * (1.0 / 1.08883);
        }
        for f in f.iter_mut() {
            for v in f[..len].iter_mut() {
                *v = lab_f(*v);
            }
        }
        let [fx, fy, fz] = &f;
        let (o0, o1, o2) = (
            &mut o0[start..end],
            &mut o1[start..end],
            &mut o2[start..end],
        );
        for k in 0..len {
            o0[k] = 116.0 * fy[k] - 16.0;
            o1[k] = 500.0 * (fx[k] - fy[k]);
            o2[k] = 200.0 * (fy[k] - fz[k]);
        }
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

/// `W_L + W_S + W_Sat` of one input; `linear`, when given, is the input sRGB-decoded (the
/// saliency's Lab conversion then starts from it).
#[inline(always)]
fn weight(input: &[Plane; 3], linear: Option<&[Plane; 3]>) -> Plane {
    let (w, h) = (input[0].w, input[0].h);
    let n = w * h;
    let (r, g, b) = (&input[0].v[..n], &input[1].v[..n], &input[2].v[..n]);
    // Loops into buffers, not `collect`: `collect` runs in a standard-library function that
    // is compiled without the target features (see `fuse`).
    let mut luma = vec![0.0f32; n];
    let mut sat = vec![0.0f32; n];
    for ((((l, s), &r), &g), &b) in luma.iter_mut().zip(&mut sat).zip(r).zip(g).zip(b) {
        *l = 0.299 * r + 0.587 * g + 0.114 * b;
        // Saturation: deviation of the channels from the luma.
        *s = (((r - *l).powi(2) + (g - *l).powi(2) + (b - *l).powi(2)) / 3.0).sqrt();
    }
    let luma = Plane { w, h, v: luma };
    let mut out = Plane { w, h, v: sat };
    let mut lab = [Plane::new(w, h), Plane::new(w, h), Plane::new(w, h)];
    {
        let [l0, l1, l2] = &mut lab;
        let out = [&mut l0.v[..], &mut l1.v[..], &mut l2.v[..]];
        match linear {
            Some([lr, lg, lb]) => self::lab([&lr.v, &lg.v, &lb.v], true, out),
            None => self::lab([r, g, b], false, out),
        }
    }
    let sum = [sum(&lab[0].v), sum(&lab[1].v), sum(&lab[2].v)];
    let mean = sum.map(|s| (s / n as f64) as f32);
    let [b0, b1, b2] = [
        blur(&lab[0], &BINOMIAL),
        blur(&lab[1], &BINOMIAL),
        blur(&lab[2], &BINOMIAL),
    ];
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
        let (left, centre, right) = (&pad[..w], &pad[1..w + 1], &pad[2..w + 2]);
        let o = &mut out.v[y * w..(y + 1) * w];
        // Zipped slices rather than `pad[x..x + 3]`: no bounds test per pixel, so it vectorises.
        for (((((o, &u), &d), &l), &c), &r) in o
            .iter_mut()
            .zip(up)
            .zip(down)
            .zip(left)
            .zip(centre)
            .zip(right)
        {
            *o += (u + d + l + r - 4.0 * c).abs();
        }
    }
    out
}

/// The second input: `N{2I − G_σ * I}` per channel, `N` the min/max stretch to [0, 1]
/// (a constant channel is kept as it is).
#[inline(always)]
fn sharpened(base: [Plane; 3], sigma: f32) -> [Plane; 3] {
    let k = gaussian_kernel(sigma);
    let half = &k[k.len() / 2..];
    // Three calls rather than `array::map`: a closure run by `map` is compiled without the
    // caller's target features (see `fuse`).
    let [r, g, b] = base;
    [sharpen(r, half), sharpen(g, half), sharpen(b, half)]
}

/// `N{2p − G * p}` of one plane (`half` the Gaussian's centre-first half).
#[inline(always)]
fn sharpen(p: Plane, half: &[f32]) -> Plane {
    let mut u = if half.len() > 1 {
        blur(&p, half)
    } else {
        p.clone()
    };
    for (u, &p) in u.v.iter_mut().zip(&p.v) {
        *u = 2.0 * p - *u;
    }
    let (lo, hi) = min_max(&u.v);
    if hi > lo {
        let s = 1.0 / (hi - lo);
        u.v.iter_mut().for_each(|v| *v = (*v - lo) * s);
    } else {
        u.v.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
    }
    u
}

/// Smallest and largest value, in sixteen independent lanes (vectorises).
#[inline(always)]
fn min_max(v: &[f32]) -> (f32, f32) {
    let mut lo = [f32::INFINITY; 16];
    let mut hi = [f32::NEG_INFINITY; 16];
    let mut chunks = v.chunks_exact(16);
    for c in &mut chunks {
        // Comparisons, not `f32::min`/`max`: their NaN rule costs extra instructions per lane
        // (the values here are finite).
        for k in 0..16 {
            lo[k] = if c[k] < lo[k] { c[k] } else { lo[k] };
            hi[k] = if c[k] > hi[k] { c[k] } else { hi[k] };
        }
    }
    let fold = |a: f32, &x: &f32| a.min(x);
    let lo = chunks
        .remainder()
        .iter()
        .fold(lo.iter().fold(f32::INFINITY, fold), fold);
    let hi = chunks
        .remainder()
        .iter()
        .chain(&hi)
        .fold(f32::NEG_INFINITY, |a, &x| a.max(x));
    (lo, hi)
}

/// `x` clamped to [0, 255] (NaN to 0) as `u8`, for an `x` with no fraction. Read from the bits
/// of `x + 2^23` rather than cast with `as u8`: that cast saturates, which LLVM does one lane
/// at a time (it was a tenth of the method's time).
#[inline(always)]
#[expect(clippy::manual_clamp, reason = "clamp keeps NaN; max/min map it to 0")]
fn to_u8(x: f32) -> u8 {
    const SHIFTER: f32 = 8_388_608.0;
    ((x.max(0.0).min(255.0) + SHIFTER).to_bits() & 0xff) as u8
}

/// Channel planes of interleaved RGB samples `px` through a 256-entry table.
#[inline(always)]
fn planes_of(px: &[u8], w: usize, h: usize, lut: &[f32; 256]) -> [Plane; 3] {
    let mut p = [Plane::new(w, h), Plane::new(w, h), Plane::new(w, h)];
    let [r, g, b] = &mut p;
    for (((s, r), g), b) in px.chunks_exact(3).zip(&mut r.v).zip(&mut g.v).zip(&mut b.v) {
        (*r, *g, *b) = (
            lut[usize::from(s[0])],
            lut[usize::from(s[1])],
            lut[usize::from(s[2])],
        );
    }
    p
}

/// Fuse the two inputs derived from the white-balanced 8-bit image `wb` (non-empty).
///
/// Compiled for AVX-512 and AVX2 besides the baseline and chosen at run time
/// (`multiversion`), with every step inlined into it: the loops are plain Rust that LLVM
/// vectorises wider where the features are there. Nothing in it runs through a
/// standard-library function that takes a closure or builds a collection (`array::map`,
/// `collect`): those are compiled apart, without the features, and were a third of the time.
/// No version reorders an addition or fuses a multiply-add (Rust never contracts
/// floating-point operations), so all give the same bytes.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn fuse(wb: &RgbImage, sigma: f32) -> RgbImage {
    let (w, h) = (wb.width() as usize, wb.height() as usize);
    let px = wb.as_raw();
    let gamma_of = |i: usize| (i as f64 / 255.0).powf(f64::from(GAMMA));
    let gamma: [f32; 256] = std::array::from_fn(|i| gamma_of(i) as f32);
    let unit: [f32; 256] = std::array::from_fn(|i| super::compensate::unit(i as u8));
    let gamma_linear: [f32; 256] = std::array::from_fn(|i| srgb_decode(gamma_of(i)) as f32);
    let input1 = planes_of(px, w, h, &gamma);
    let input2 = sharpened(planes_of(px, w, h, &unit), sigma);

    // Input 1 takes 256 values per channel, so its sRGB decoding is a table too.
    let linear1 = planes_of(px, w, h, &gamma_linear);
    let w1 = weight(&input1, Some(&linear1));
    drop(linear1);
    let w2 = weight(&input2, None);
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
    let mut channels: [Vec<u8>; 3] = Default::default();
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
        // Rounded per channel (contiguous, so it vectorises), interleaved below.
        let mut ch = vec![0u8; r.v.len()];
        for ((o, &v), &b) in ch.iter_mut().zip(&r.v).zip(&b.v) {
            *o = to_u8(((v + b) * 255.0 + 0.5).floor());
        }
        channels[c] = ch;
    }
    let mut out = vec![0u8; px.len()];
    let [r, g, b] = &channels;
    for (((o, &r), &g), &b) in out.chunks_exact_mut(3).zip(r).zip(g).zip(b) {
        o.copy_from_slice(&[r, g, b]);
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

    fn max_abs_diff(a: &Plane, b: &Plane) -> f32 {
        a.v.iter()
            .zip(&b.v)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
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
            let err = max_abs_diff(&r, &p);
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
            let err = max_abs_diff(&d, &want);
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
        let i2 = sharpened(planes(&|v| f32::from(v) / 255.0), 1.5);
        // Input 1's weight from its sRGB values by arithmetic (`fuse` reads a table).
        let (w1, w2) = (weight(&i1, None), weight(&i2, None));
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

    /// The blocked separable blur is the 2-D convolution with reflect-101 borders, on widths
    /// below, at and above the block size (full blocks and the tail).
    #[test]
    fn blur_is_the_reflected_convolution() {
        let gauss = gaussian_kernel(2.0);
        let half = &gauss[gauss.len() / 2..];
        for (w, h) in [(5usize, 4usize), (BLUR_BLOCK, 9), (2 * BLUR_BLOCK + 13, 20)] {
            let p = plane(w, h, |x, y| ((x * 7 + y * 13) % 17) as f32 / 17.0);
            for k in [&BINOMIAL[..], half] {
                let r = k.len() as isize - 1;
                let got = blur(&p, k);
                let mut err = 0.0f32;
                for y in 0..h {
                    for x in 0..w {
                        let mut want = 0.0f64;
                        for dy in -r..=r {
                            for dx in -r..=r {
                                let (sx, sy) = (
                                    reflect101(x as isize + dx, w),
                                    reflect101(y as isize + dy, h),
                                );
                                let wk = f64::from(k[dx.unsigned_abs()] * k[dy.unsigned_abs()]);
                                want += wk * f64::from(p.v[sy * w + sx]);
                            }
                        }
                        err = err.max((got.v[y * w + x] - want as f32).abs());
                    }
                }
                assert!(err < 1e-5, "{w}×{h}, {} taps: {err}", 2 * r + 1);
            }
        }
    }

    #[test]
    fn fast_powers_stay_within_their_bounds() {
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..=200_000 {
            let x = 0.008 + (2.0 - 0.008) * f64::from(i) / 200_000.0;
            let got = f64::from(cbrt_fast(x as f32));
            worst.0 = worst.0.max((got / (x as f32 as f64).cbrt() - 1.0).abs());
            let y = 0.05 + 0.95 * f64::from(i) / 200_000.0;
            let got = f64::from(pow_2_4(y as f32));
            worst.1 = worst.1.max((got / (y as f32 as f64).powf(2.4) - 1.0).abs());
        }
        assert!(worst.0 < 5e-7 && worst.1 < 1e-6, "{worst:?}");
    }

    #[test]
    fn srgb_decoding_matches_the_standard_curve_and_maps_nan_to_zero() {
        for i in 0..=255u8 {
            let c = f64::from(i) / 255.0;
            let want = srgb_decode(c);
            let got = f64::from(srgb_linear(c as f32));
            assert!((got - want).abs() < 2e-6, "{i}: {got} vs {want}");
        }
        assert_eq!(srgb_linear(f32::NAN), 0.0);
        assert_eq!(srgb_linear(-0.5), 0.0);
        assert!((srgb_linear(1.5) - 1.0).abs() < 1e-6);
    }

    /// The planar conversion against the exact one, on every pixel of lengths around the
    /// block size (so the partial last block is covered), from sRGB and from linear values.
    #[test]
    fn lab_planes_agree_with_the_exact_conversion() {
        let lut = crate::eval::quality::srgb_table();
        for n in [
            1usize,
            7,
            LAB_BLOCK - 1,
            LAB_BLOCK,
            LAB_BLOCK + 1,
            3 * LAB_BLOCK + 5,
        ] {
            let px: Vec<[u8; 3]> = (0..n)
                .map(|i| {
                    [
                        (i * 37 % 256) as u8,
                        (i * 101 % 256) as u8,
                        (255 - i * 7 % 256) as u8,
                    ]
                })
                .collect();
            let rgb: [Vec<f32>; 3] =
                std::array::from_fn(|c| px.iter().map(|p| f32::from(p[c]) / 255.0).collect());
            let linear: [Vec<f32>; 3] =
                std::array::from_fn(|c| px.iter().map(|p| lut[usize::from(p[c])] as f32).collect());
            for (src, decoded) in [(&rgb, false), (&linear, true)] {
                let mut out = [vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]];
                {
                    let [a, b, c] = &mut out;
                    lab([&src[0], &src[1], &src[2]], decoded, [a, b, c]);
                }
                for (k, p) in px.iter().enumerate() {
                    let exact = crate::eval::quality::lab_of(*p, &lut);
                    for c in 0..3 {
                        let got = f64::from(out[c][k]);
                        assert!(
                            (got - exact[c]).abs() < 2e-3,
                            "{n} {decoded} {p:?}: {c}: {got} vs {}",
                            exact[c]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn to_u8_clamps_and_maps_nan_to_zero() {
        for (x, want) in [
            (-3.0f32, 0u8),
            (0.0, 0),
            (12.0, 12),
            (254.0, 254),
            (255.0, 255),
            (300.0, 255),
            (f32::INFINITY, 255),
            (f32::NEG_INFINITY, 0),
            (f32::NAN, 0),
        ] {
            assert_eq!(to_u8(x), want, "{x}");
        }
    }

    #[test]
    fn min_max_finds_the_extremes_in_any_lane_and_the_tail() {
        for n in [1usize, 15, 16, 17, 100] {
            for at in [0, n / 2, n - 1] {
                let mut v: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
                v[at] = 5.0;
                let lo_at = (at + 1) % n;
                if lo_at != at {
                    v[lo_at] = -5.0;
                }
                let (lo, hi) = min_max(&v);
                assert_eq!(hi, 5.0, "{n} {at}");
                let want_lo = v.iter().copied().fold(f32::INFINITY, f32::min);
                assert_eq!(lo, want_lo, "{n} {at}");
            }
        }
    }
}
