//! Step 3b (SPEC §1): unsharp masking `2·I − G_σ * I`, clamped to [0, 255] and rounded.
//!
//! The Gaussian has radius `ceil(4σ)`, weights normalised to sum 1, and reflect-101 borders
//! (OpenCV's `BORDER_REFLECT_101`: `dcb|abcd|cba`). It is separable: each output row is a
//! vertical pass over the 8-bit rows it needs (straight from the image, so no float copy of
//! the frame exists) followed by a horizontal pass over one padded float row. Both passes are
//! plain loops over `f32` slices that LLVM vectorises; the kernel's symmetry halves the
//! multiplications. Every output row is computed the same way whoever computes it, so
//! splitting rows over threads gives bit-identical results.

use image::RgbImage;

/// Kernel radius `ceil(4σ)` (0 for σ = 0).
pub fn radius(sigma: f32) -> usize {
    (4.0 * f64::from(sigma)).ceil() as usize
}

/// The normalised Gaussian weights `w[-r..=r]` (length `2r + 1`, `r = ceil(4σ)`), computed in
/// f64 and rounded to f32. σ = 0 gives `[1.0]` (identity).
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = radius(sigma);
    if r == 0 {
        return vec![1.0];
    }
    let s = f64::from(sigma);
    let raw: Vec<f64> = (0..=2 * r)
        .map(|i| {
            let x = i as f64 - r as f64;
            (-(x * x) / (2.0 * s * s)).exp()
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|w| (w / sum) as f32).collect()
}

/// Reflect-101 index into `0..n`: `-1 → 1`, `n → n − 2`, repeated while out of range, as
/// OpenCV's `borderInterpolate`; `n = 1` maps everything to 0.
pub fn reflect101(mut i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as isize;
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * n - 2 - i };
    }
    i as usize
}

/// The half kernel `w[0..=r]` (centre first) of one σ.
#[derive(Debug, Clone)]
pub(crate) struct Blur {
    half: Vec<f32>,
}

impl Blur {
    pub(crate) fn new(sigma: f32) -> Self {
        let k = gaussian_kernel(sigma);
        let r = k.len() / 2;
        Blur {
            half: k[r..].to_vec(),
        }
    }

    fn radius(&self) -> usize {
        self.half.len() - 1
    }
}

/// Per-thread buffers for [`unsharp_row`]; allocated once per band of rows.
pub(crate) struct RowScratch {
    rows: Vec<usize>,
    pad: Vec<f32>,
    blurred: Vec<f32>,
}

impl RowScratch {
    pub(crate) fn new(width: usize, blur: &Blur) -> Self {
        let r = blur.radius();
        RowScratch {
            rows: vec![0; 2 * r + 1],
            pad: vec![0.0; 3 * (width + 2 * r)],
            blurred: vec![0.0; 3 * width],
        }
    }
}

/// Elements per block of the vector loops: small enough to stay in L1 across the taps.
const CHUNK: usize = 512;

/// `out[i] = w0·centre[i] + Σ_k w_k·(up_k[i] + down_k[i])` over 8-bit rows.
#[inline(always)]
fn vertical(src: &[u8], rows: &[usize], half: &[f32], out: &mut [f32]) {
    let len = out.len();
    let r = half.len() - 1;
    let mut start = 0;
    while start < len {
        let n = CHUNK.min(len - start);
        let o = &mut out[start..start + n];
        let c = &src[rows[r] + start..rows[r] + start + n];
        let w0 = half[0];
        for (o, &c) in o.iter_mut().zip(c) {
            *o = w0 * f32::from(c);
        }
        for (k, &wk) in half.iter().enumerate().skip(1) {
            let u = &src[rows[r - k] + start..rows[r - k] + start + n];
            let d = &src[rows[r + k] + start..rows[r + k] + start + n];
            for ((o, &u), &d) in o.iter_mut().zip(u).zip(d) {
                // The sum of two bytes is exact in u16 and in f32.
                *o += wk * f32::from(u16::from(u) + u16::from(d));
            }
        }
        start += n;
    }
}

/// `out[i] = w0·pad[c + i] + Σ_k w_k·(pad[c + i − 3k] + pad[c + i + 3k])`, `c = 3r`
/// (interleaved RGB: a neighbour pixel is 3 floats away).
#[inline(always)]
fn horizontal(pad: &[f32], half: &[f32], out: &mut [f32]) {
    let len = out.len();
    let r = half.len() - 1;
    let c0 = 3 * r;
    let mut start = 0;
    while start < len {
        let n = CHUNK.min(len - start);
        let o = &mut out[start..start + n];
        let w0 = half[0];
        for (o, &c) in o.iter_mut().zip(&pad[c0 + start..c0 + start + n]) {
            *o = w0 * c;
        }
        for (k, &wk) in half.iter().enumerate().skip(1) {
            let l = &pad[c0 + start - 3 * k..c0 + start - 3 * k + n];
            let rr = &pad[c0 + start + 3 * k..c0 + start + 3 * k + n];
            for ((o, &a), &b) in o.iter_mut().zip(l).zip(rr) {
                *o += wk * (a + b);
            }
        }
        start += n;
    }
}

#[inline(always)]
fn unsharp_row_body(
    src: &[u8],
    width: usize,
    height: usize,
    y: usize,
    blur: &Blur,
    s: &mut RowScratch,
    out: &mut [u8],
) {
    let r = blur.radius();
    let row_len = 3 * width;
    for (k, slot) in s.rows.iter_mut().enumerate() {
        *slot = reflect101(y as isize + k as isize - r as isize, height) * row_len;
    }
    vertical(src, &s.rows, &blur.half, &mut s.pad[3 * r..3 * r + row_len]);
    for p in 0..r {
        let left = reflect101(p as isize - r as isize, width);
        let right = reflect101((width + p) as isize, width);
        s.pad.copy_within(3 * (r + left)..3 * (r + left) + 3, 3 * p);
        s.pad
            .copy_within(3 * (r + right)..3 * (r + right) + 3, 3 * (r + width + p));
    }
    horizontal(&s.pad, &blur.half, &mut s.blurred);
    let centre = &src[y * row_len..(y + 1) * row_len];
    for ((o, &i), &b) in out.iter_mut().zip(centre).zip(&s.blurred) {
        // round_u8 written so that it vectorises; `max` (not `clamp`) maps NaN to 0, which
        // keeps the unchecked conversion below sound for any input.
        #[allow(clippy::manual_clamp)]
        let x = (2.0 * f32::from(i) - b).max(0.0).min(255.0) + 0.5;
        // SAFETY: x is finite and in [0.5, 255.5], so it fits an i32.
        *o = unsafe { x.to_int_unchecked::<i32>() } as u8;
    }
}

// AVX2 (and AVX-512 where present) widen the vectors of the loops above 2× (4×) over the
// SSE2 baseline. They are enabled per function and chosen at run time, so one portable binary
// (e.g. a Docker image) runs everywhere and uses them where present. No FMA: products and sums
// are rounded separately on every path, so every CPU gives the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn unsharp_row_avx512(
    src: &[u8],
    width: usize,
    height: usize,
    y: usize,
    blur: &Blur,
    s: &mut RowScratch,
    out: &mut [u8],
) {
    unsharp_row_body(src, width, height, y, blur, s, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn unsharp_row_avx2(
    src: &[u8],
    width: usize,
    height: usize,
    y: usize,
    blur: &Blur,
    s: &mut RowScratch,
    out: &mut [u8],
) {
    unsharp_row_body(src, width, height, y, blur, s, out)
}

/// Unsharp-mask output row `y` of the `width × height` interleaved RGB image `src`.
pub(crate) fn unsharp_row(
    src: &[u8],
    width: usize,
    height: usize,
    y: usize,
    blur: &Blur,
    s: &mut RowScratch,
    out: &mut [u8],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
    {
        // SAFETY: the CPU supports AVX-512F/BW, checked just above.
        unsafe { unsharp_row_avx512(src, width, height, y, blur, s, out) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { unsharp_row_avx2(src, width, height, y, blur, s, out) };
        return;
    }
    unsharp_row_body(src, width, height, y, blur, s, out)
}

/// Step 3b alone, on `img` taken as the step-2 image. σ must be finite and ≥ 0.
pub fn unsharp(img: &RgbImage, sigma: f32) -> RgbImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut out = vec![0u8; img.as_raw().len()];
    if w > 0 && h > 0 {
        let blur = Blur::new(sigma);
        let mut s = RowScratch::new(w, &blur);
        for (y, row) in out.chunks_exact_mut(3 * w).enumerate() {
            unsharp_row(img.as_raw(), w, h, y, &blur, &mut s, row);
        }
    }
    RgbImage::from_raw(img.width(), img.height(), out).expect("same dimensions")
}
