//! Enhancement quality (SPEC §3 "Enhancement quality"): the full-reference PSNR and SSIM of an
//! enhanced image against a reference of the same size, and the no-reference UIQM and UCIQE.
//!
//! Pure functions over 8-bit RGB images, computed in f64. Definitions, constants and where they
//! differ from the papers are in `docs/enhancement.md`; in short:
//! - PSNR: peak 255, mean squared error over all three channels; identical images give +∞.
//! - SSIM: Wang et al. 2004 on the luma `0.299R + 0.587G + 0.114B`, Gaussian window σ = 1.5
//!   truncated at radius 5 (11×11), K1 = 0.01, K2 = 0.03, L = 255, population (co)variances, mean
//!   over the pixels whose window lies inside the image — scikit-image's
//!   `structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
//!   data_range=255)`.
//! - UIQM and UCIQE follow xueleichen/PSNR-SSIM-UCIQE-UIQM-Python (`nevaluate.py`, commit
//!   a5913356), the implementation most underwater papers cite, with two documented
//!   exceptions: UICM uses signed colour differences (that script subtracts `uint8` arrays,
//!   which wrap around), and degenerate cases (tiny images, all-black blocks) get a defined
//!   value instead of NaN or an exception.

use image::RgbImage;
use serde::Serialize;

/// Why an image (pair) cannot be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QualityError {
    #[error("the {0} has no pixels")]
    Empty(&'static str),
    #[error("the reference is {ref_w}×{ref_h} but the image is {img_w}×{img_h}")]
    SizeMismatch {
        img_w: u32,
        img_h: u32,
        ref_w: u32,
        ref_h: u32,
    },
    #[error("SSIM needs an image of at least 11×11 pixels (its window), got {0}×{1}")]
    TooSmall(u32, u32),
}

impl QualityError {
    pub fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::Unprocessable
    }
}

impl From<QualityError> for crate::error::Error {
    fn from(e: QualityError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

/// The scores of one image. `psnr` and `ssim` only with a reference; a `psnr` of +∞
/// (identical images) serialises as JSON `null`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct QualityScores {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub psnr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ssim: Option<f64>,
    pub uiqm: f64,
    pub uciqe: f64,
}

/// All scores of `img`: PSNR and SSIM against `reference` when one is given, UIQM and UCIQE.
pub fn score(img: &RgbImage, reference: Option<&RgbImage>) -> Result<QualityScores, QualityError> {
    let (psnr, ssim) = match reference {
        Some(r) => (Some(psnr(img, r)?), Some(ssim(img, r)?)),
        None => (None, None),
    };
    Ok(QualityScores {
        psnr,
        ssim,
        uiqm: uiqm(img)?,
        uciqe: uciqe(img)?,
    })
}

/// The mean over images of each score (PSNR/SSIM only when every item has them). `None` for
/// no item. A mean that includes an identical pair is +∞ PSNR, as the per-image value is.
pub fn mean(items: &[QualityScores]) -> Option<QualityScores> {
    if items.is_empty() {
        return None;
    }
    let n = items.len() as f64;
    let opt = |f: fn(&QualityScores) -> Option<f64>| -> Option<f64> {
        items.iter().map(f).sum::<Option<f64>>().map(|s: f64| s / n)
    };
    Some(QualityScores {
        psnr: opt(|q| q.psnr),
        ssim: opt(|q| q.ssim),
        uiqm: items.iter().map(|q| q.uiqm).sum::<f64>() / n,
        uciqe: items.iter().map(|q| q.uciqe).sum::<f64>() / n,
    })
}

fn check_pair(img: &RgbImage, reference: &RgbImage) -> Result<(), QualityError> {
    if img.dimensions() != reference.dimensions() {
        return Err(QualityError::SizeMismatch {
            img_w: img.width(),
            img_h: img.height(),
            ref_w: reference.width(),
            ref_h: reference.height(),
        });
    }
    if img.as_raw().is_empty() {
        return Err(QualityError::Empty("image"));
    }
    Ok(())
}

/// PSNR in dB, peak 255, over all samples of the three channels; +∞ for identical images.
pub fn psnr(img: &RgbImage, reference: &RgbImage) -> Result<f64, QualityError> {
    check_pair(img, reference)?;
    // Squared differences of bytes are exact integers: sum them in u64.
    let sse: u64 = img
        .as_raw()
        .iter()
        .zip(reference.as_raw())
        .map(|(&a, &b)| {
            let d = u64::from(a.abs_diff(b));
            d * d
        })
        .sum();
    if sse == 0 {
        return Ok(f64::INFINITY);
    }
    let mse = sse as f64 / img.as_raw().len() as f64;
    Ok(10.0 * (255.0f64 * 255.0 / mse).log10())
}

/// SSIM window: Gaussian σ, truncated at `int(3.5σ + 0.5)` = 5 as SciPy's `gaussian_filter`
/// with scikit-image's `truncate=3.5`.
pub const SSIM_SIGMA: f64 = 1.5;
/// Radius of the SSIM window (11×11).
pub const SSIM_RADIUS: usize = 5;

fn ssim_kernel() -> [f64; 2 * SSIM_RADIUS + 1] {
    let mut k = [0.0; 2 * SSIM_RADIUS + 1];
    for (i, w) in k.iter_mut().enumerate() {
        let x = i as f64 - SSIM_RADIUS as f64;
        *w = (-0.5 * x * x / (SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = k.iter().sum();
    k.iter_mut().for_each(|w| *w /= s);
    k
}

fn luma(img: &RgbImage) -> Vec<f64> {
    img.as_raw()
        .chunks_exact(3)
        .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
        .collect()
}

/// Mean SSIM of the luma of `img` against `reference` (both at least 11×11).
///
/// Only pixels whose whole window lies inside the image enter the mean, so no border rule is
/// needed: every weighted mean is over real pixels.
pub fn ssim(img: &RgbImage, reference: &RgbImage) -> Result<f64, QualityError> {
    check_pair(img, reference)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let win = 2 * SSIM_RADIUS + 1;
    if w < win || h < win {
        return Err(QualityError::TooSmall(img.width(), img.height()));
    }
    let x = luma(img);
    let y = luma(reference);
    let k = ssim_kernel();
    // Vertical pass of the five moments into rows 0..h-10, then horizontal per row.
    let oh = h - 2 * SSIM_RADIUS;
    let ow = w - 2 * SSIM_RADIUS;
    let c1 = (0.01f64 * 255.0).powi(2);
    let c2 = (0.03f64 * 255.0).powi(2);
    let mut col = vec![[0.0f64; 5]; w];
    let mut sum = 0.0f64;
    for oy in 0..oh {
        col.iter_mut().for_each(|m| *m = [0.0; 5]);
        for (t, &wt) in k.iter().enumerate() {
            let row = (oy + t) * w;
            for (cx, m) in col.iter_mut().enumerate() {
                let a = x[row + cx];
                let b = y[row + cx];
                m[0] += wt * a;
                m[1] += wt * b;
                m[2] += wt * a * a;
                m[3] += wt * b * b;
                m[4] += wt * a * b;
            }
        }
        for ox in 0..ow {
            let mut m = [0.0f64; 5];
            for (t, &wt) in k.iter().enumerate() {
                let c = &col[ox + t];
                for j in 0..5 {
                    m[j] += wt * c[j];
                }
            }
            let [ux, uy, uxx, uyy, uxy] = m;
            let vx = uxx - ux * ux;
            let vy = uyy - uy * uy;
            let vxy = uxy - ux * uy;
            let num = (2.0 * ux * uy + c1) * (2.0 * vxy + c2);
            let den = (ux * ux + uy * uy + c1) * (vx + vy + c2);
            sum += num / den;
        }
    }
    Ok(sum / (oh * ow) as f64)
}

// ---- UIQM -------------------------------------------------------------------------------

/// UIQM weights (Panetta et al. 2016).
pub const UIQM_C: [f64; 3] = [0.0282, 0.2953, 3.5753];
/// UICM weights of the trimmed mean and the spread.
pub const UICM_C: [f64; 2] = [-0.0268, 0.1586];
/// Fraction trimmed at each end of the sorted colour differences.
pub const UICM_ALPHA: f64 = 0.1;
/// Block side of EME and logAMEE.
pub const UIQM_BLOCK: usize = 8;
/// PLIP constants γ = k = 1026 (for 8-bit images; the reference applies them to [0, 1] gray).
pub const PLIP: f64 = 1026.0;

/// UIQM = 0.0282·UICM + 0.2953·UISM + 3.5753·UIConM.
pub fn uiqm(img: &RgbImage) -> Result<f64, QualityError> {
    if img.as_raw().is_empty() {
        return Err(QualityError::Empty("image"));
    }
    let [a, b, c] = uiqm_parts(img);
    Ok(UIQM_C[0] * a + UIQM_C[1] * b + UIQM_C[2] * c)
}

/// `[UICM, UISM, UIConM]` of a non-empty image.
pub fn uiqm_parts(img: &RgbImage) -> [f64; 3] {
    [uicm(img), uism(img), uiconm(img)]
}

/// Trimmed mean and variance (around that mean, over the kept values) from a histogram of
/// integer values `offset + i`, keeping sorted positions `t..n−t`, `t = floor(α·n)`; all values
/// when that would keep none.
fn trimmed_stats(hist: &[u64], offset: i64, n: u64) -> (f64, f64) {
    let mut t = (UICM_ALPHA * n as f64).floor() as u64;
    if n <= 2 * t {
        t = 0;
    }
    let (lo, hi) = (t, n - t);
    // Each bin covers sorted positions [start, start + count); keep its overlap with [lo, hi).
    let kept = |start: u64, count: u64| -> u64 {
        let a = start.max(lo);
        let b = (start + count).min(hi);
        b.saturating_sub(a)
    };
    let (mut s, mut start) = (0.0f64, 0u64);
    for (i, &c) in hist.iter().enumerate() {
        s += kept(start, c) as f64 * (offset + i as i64) as f64;
        start += c;
    }
    let k = (hi - lo) as f64;
    let mean = s / k;
    let (mut v, mut start) = (0.0f64, 0u64);
    for (i, &c) in hist.iter().enumerate() {
        let d = (offset + i as i64) as f64 - mean;
        v += kept(start, c) as f64 * d * d;
        start += c;
    }
    (mean, v / k)
}

/// UICM from the signed differences `RG = R − G` and `YB = (R + G)/2 − B` (0..255 units).
fn uicm(img: &RgbImage) -> f64 {
    // RG ∈ [−255, 255]; 2·YB = R + G − 2B ∈ [−510, 510]: exact integer histograms.
    let mut rg = vec![0u64; 511];
    let mut yb2 = vec![0u64; 1021];
    for p in img.as_raw().chunks_exact(3) {
        let (r, g, b) = (i64::from(p[0]), i64::from(p[1]), i64::from(p[2]));
        rg[(r - g + 255) as usize] += 1;
        yb2[(r + g - 2 * b + 510) as usize] += 1;
    }
    let n = (img.as_raw().len() / 3) as u64;
    let (mrg, vrg) = trimmed_stats(&rg, -255, n);
    let (m2, v2) = trimmed_stats(&yb2, -510, n);
    let (myb, vyb) = (m2 / 2.0, v2 / 4.0);
    UICM_C[0] * (mrg * mrg + myb * myb).sqrt() + UICM_C[1] * (vrg + vyb).sqrt()
}

/// Blocks of `UIQM_BLOCK` along a side of `n`: `ceil(n / 8)`, the last one shorter.
fn blocks(n: usize) -> usize {
    n.div_ceil(UIQM_BLOCK)
}

/// Per-block (min, max) of a `w×h` plane.
fn block_extrema<T: Copy + PartialOrd>(plane: &[T], w: usize, h: usize) -> Vec<(T, T)> {
    let (bx, by) = (blocks(w), blocks(h));
    let mut out: Vec<Option<(T, T)>> = vec![None; bx * by];
    for y in 0..h {
        let row = &plane[y * w..(y + 1) * w];
        let base = (y / UIQM_BLOCK) * bx;
        for (x, &v) in row.iter().enumerate() {
            let e = &mut out[base + x / UIQM_BLOCK];
            *e = Some(match *e {
                None => (v, v),
                Some((lo, hi)) => (if v < lo { v } else { lo }, if v > hi { v } else { hi }),
            });
        }
    }
    out.into_iter()
        .map(|e| e.expect("every block has a pixel"))
        .collect()
}

/// SciPy's `reflect` border (`cba|abc|cba`): index −1 → 0, n → n − 1.
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let mut i = i;
    loop {
        if i < 0 {
            i = -i - 1;
        } else if i >= n {
            i = 2 * n - 1 - i;
        } else {
            return i as usize;
        }
    }
}

/// scikit-image's `filters.sobel` of one channel scaled to [0, 1]: per axis, `[1, 0, −1]`
/// across and `[1, 2, 1]/4` along, `reflect` borders; magnitude `sqrt((gx² + gy²)/2)`.
fn sobel(ch: &[f64], w: usize, h: usize) -> Vec<f64> {
    let at = |x: isize, y: isize| ch[reflect(y, h) * w + reflect(x, w)];
    let mut out = vec![0.0; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let gy = 0.25 * (at(x - 1, y - 1) - at(x - 1, y + 1))
                + 0.5 * (at(x, y - 1) - at(x, y + 1))
                + 0.25 * (at(x + 1, y - 1) - at(x + 1, y + 1));
            let gx = 0.25 * (at(x - 1, y - 1) - at(x + 1, y - 1))
                + 0.5 * (at(x - 1, y) - at(x + 1, y))
                + 0.25 * (at(x - 1, y + 1) - at(x + 1, y + 1));
            out[y as usize * w + x as usize] = ((gx * gx + gy * gy) / 2.0).sqrt();
        }
    }
    out
}

/// UISM: per channel, the 8-bit edge map `round(C · sobel(C/255))` (half to even, as numpy),
/// its EME over 8×8 blocks, then `0.299·R + 0.587·G + 0.114·B`.
fn uism(img: &RgbImage) -> f64 {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let lambda = [0.299, 0.587, 0.114];
    let mut total = 0.0;
    for (c, l) in lambda.iter().enumerate() {
        let raw: Vec<f64> = img
            .as_raw()
            .iter()
            .skip(c)
            .step_by(3)
            .map(|&v| f64::from(v))
            .collect();
        let scaled: Vec<f64> = raw.iter().map(|v| v / 255.0).collect();
        let mag = sobel(&scaled, w, h);
        let edges: Vec<u8> = raw
            .iter()
            .zip(&mag)
            .map(|(&v, &m)| (v * m).round_ties_even().clamp(0.0, 255.0) as u8)
            .collect();
        total += l * eme(&edges, w, h);
    }
    total
}

/// EME: `Σ_blocks 2/(k1·k2) · ln(max/min)`, a 0 extreme counted as 1.
fn eme(plane: &[u8], w: usize, h: usize) -> f64 {
    let ext = block_extrema(plane, w, h);
    let wgt = 2.0 / ext.len() as f64;
    ext.iter()
        .map(|&(lo, hi)| {
            let lo = f64::from(lo.max(1));
            let hi = f64::from(hi.max(1));
            wgt * (hi / lo).ln()
        })
        .sum()
}

/// UIConM: logAMEE of the gray image `0.2125R + 0.7154G + 0.0721B` in [0, 1] over 8×8 blocks
/// in PLIP arithmetic: per block `m = (max ⊖ min)/(max ⊕ min)`, `Σ m·ln m`, then `⊗ 1/(k1·k2)`.
fn uiconm(img: &RgbImage) -> f64 {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let gray: Vec<f64> = img
        .as_raw()
        .chunks_exact(3)
        .map(|p| {
            let f = |v: u8| f64::from(v) / 255.0;
            f(p[0]) * 0.2125 + f(p[1]) * 0.7154 + f(p[2]) * 0.0721
        })
        .collect();
    let ext = block_extrema(&gray, w, h);
    let wgt = 1.0 / ext.len() as f64;
    let mut s = 0.0;
    for &(lo, hi) in &ext {
        let top = PLIP * (hi - lo) / (PLIP - lo);
        let bottom = hi + lo - hi * lo / PLIP;
        // An all-black block: 0/0 in the reference (an exception); it carries no contrast.
        let m = if bottom == 0.0 { 0.0 } else { top / bottom };
        if m != 0.0 {
            s += m * m.ln();
        }
    }
    PLIP - PLIP * (1.0 - s / PLIP).powf(wgt)
}

// ---- UCIQE ------------------------------------------------------------------------------

/// UCIQE weights (Yang & Sowmya 2015).
pub const UCIQE_C: [f64; 3] = [0.4680, 0.2745, 0.2576];
/// Share of pixels at each end of the luminance for `con_l`.
pub const UCIQE_TAIL: f64 = 0.01;

/// D65 white (2° observer) of scikit-image's `rgb2lab`.
const D65: [f64; 3] = [0.95047, 1.0, 1.08883];
/// sRGB → XYZ matrix of scikit-image.
const XYZ_FROM_RGB: [[f64; 3]; 3] = [
    [0.412453, 0.357580, 0.180423],
    [0.212671, 0.715160, 0.072169],
    [0.019334, 0.119193, 0.950227],
];

/// sRGB decoding of a value in [0, 1] to linear light (IEC 61966-2-1).
pub fn srgb_decode(c: f64) -> f64 {
    if c > 0.04045 {
        ((c + 0.055) / 1.055).powf(2.4)
    } else {
        c / 12.92
    }
}

/// [`srgb_decode`] of one 8-bit value.
fn srgb_linear(v: u8) -> f64 {
    srgb_decode(f64::from(v) / 255.0)
}

fn lab_f(t: f64) -> f64 {
    if t > 0.008856 {
        t.cbrt()
    } else {
        7.787 * t + 16.0 / 116.0
    }
}

/// CIELab (L in 0..100) of an 8-bit sRGB pixel, as scikit-image's `rgb2lab` (D65, 2°).
pub fn lab_of(p: [u8; 3], lut: &[f64; 256]) -> [f64; 3] {
    let l = [lut[p[0] as usize], lut[p[1] as usize], lut[p[2] as usize]];
    let mut f = [0.0; 3];
    for (i, row) in XYZ_FROM_RGB.iter().enumerate() {
        let v = row[0] * l[0] + row[1] * l[1] + row[2] * l[2];
        f[i] = lab_f(v / D65[i]);
    }
    [
        116.0 * f[1] - 16.0,
        500.0 * (f[0] - f[1]),
        200.0 * (f[1] - f[2]),
    ]
}

/// The sRGB decoding table of [`lab_of`].
pub fn srgb_table() -> [f64; 256] {
    std::array::from_fn(|i| srgb_linear(i as u8))
}

/// UCIQE = 0.4680·σ_c + 0.2745·con_l + 0.2576·μ_s in CIELab (L 0..100, a/b unscaled):
/// σ_c the population standard deviation of chroma `sqrt(a² + b²)`, con_l the mean of the
/// top 1 % of L minus the mean of the bottom 1 % (`round(0.01·N)` pixels, at least 1), μ_s the
/// mean of `chroma / L` (0 where either is 0).
pub fn uciqe(img: &RgbImage) -> Result<f64, QualityError> {
    if img.as_raw().is_empty() {
        return Err(QualityError::Empty("image"));
    }
    let lut = srgb_table();
    let n = img.as_raw().len() / 3;
    let mut lum = Vec::with_capacity(n);
    let mut chroma = Vec::with_capacity(n);
    let mut sat_sum = 0.0;
    for p in img.as_raw().chunks_exact(3) {
        let [l, a, b] = lab_of([p[0], p[1], p[2]], &lut);
        let c = (a * a + b * b).sqrt();
        if c != 0.0 && l != 0.0 {
            sat_sum += c / l;
        }
        lum.push(l);
        chroma.push(c);
    }
    let nf = n as f64;
    let mc = chroma.iter().sum::<f64>() / nf;
    let sc = (chroma.iter().map(|c| (c - mc) * (c - mc)).sum::<f64>() / nf).sqrt();
    let top = ((UCIQE_TAIL * nf).round_ties_even() as usize).clamp(1, n);
    let conl = mean_of_extreme(&mut lum, top, true) - mean_of_extreme(&mut lum, top, false);
    let us = sat_sum / nf;
    Ok(UCIQE_C[0] * sc + UCIQE_C[1] * conl + UCIQE_C[2] * us)
}

/// Mean of the `k` largest (or smallest) values; reorders `v`.
fn mean_of_extreme(v: &mut [f64], k: usize, largest: bool) -> f64 {
    let n = v.len();
    let part: &[f64] = if largest {
        if k < n {
            v.select_nth_unstable_by(n - k, f64::total_cmp);
        }
        &v[n - k..]
    } else {
        if k < n {
            v.select_nth_unstable_by(k - 1, f64::total_cmp);
        }
        &v[..k]
    };
    part.iter().sum::<f64>() / k as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_matches_scipy() {
        let got: Vec<usize> = (-3..7).map(|i| reflect(i, 4)).collect();
        assert_eq!(got, vec![2, 1, 0, 0, 1, 2, 3, 3, 2, 1]);
        assert_eq!(reflect(-1, 1), 0);
        assert_eq!(reflect(1, 1), 0);
    }

    #[test]
    fn trimmed_stats_drop_the_tails() {
        // Values 0..10 once each: t = 1 drops 0 and 9.
        let hist = vec![1u64; 10];
        let (m, v) = trimmed_stats(&hist, 0, 10);
        assert_eq!(m, 4.5);
        let want = (1..9).map(|x| (x as f64 - 4.5).powi(2)).sum::<f64>() / 8.0;
        assert!((v - want).abs() < 1e-12);
        // Fewer than 10 values: nothing trimmed.
        let (m, _) = trimmed_stats(&[0, 2, 0, 1], -1, 3);
        assert!((m - (0.0 * 2.0 + 2.0) / 3.0).abs() < 1e-12);
    }
}
