//! Step 3a (SPEC §1): global histogram equalisation of V = max(R, G, B) with hue and
//! saturation kept, i.e. every channel scaled by `V'/V`.
//!
//! Both the equalisation LUT and the per-channel scaling are computed with exact integer
//! rounding (half up), so the result does not depend on float evaluation order.

use image::RgbImage;

/// Histogram of `V = max(R, G, B)` over interleaved RGB samples.
pub fn value_histogram(px: &[u8]) -> [u64; 256] {
    let mut h = [0u64; 256];
    for p in px.chunks_exact(3) {
        h[p[0].max(p[1]).max(p[2]) as usize] += 1;
    }
    h
}

/// The classic equalisation LUT: `i0` = first non-empty bin, `lut[i0] = 0`,
/// `lut[i] = round(255·(cdf[i] − hist[i0]) / (N − hist[i0]))`. A histogram with a single
/// non-empty bin (a constant V) gives the identity, so such an image maps to itself.
/// Bins below `i0` hold no pixels; they map to 0.
pub fn equalisation_lut(hist: &[u64; 256]) -> [u8; 256] {
    let n: u64 = hist.iter().sum();
    let Some(i0) = hist.iter().position(|&c| c > 0) else {
        return std::array::from_fn(|i| i as u8);
    };
    let den = n - hist[i0];
    if den == 0 {
        return std::array::from_fn(|i| i as u8);
    }
    let mut lut = [0u8; 256];
    let mut cdf = 0u64;
    for i in 0..256 {
        cdf += hist[i];
        if i >= i0 {
            let num = cdf - hist[i0];
            // round(255·num/den), half up, in integers: floor((510·num + den) / (2·den)).
            lut[i] = ((510 * u128::from(num) + u128::from(den)) / (2 * u128::from(den))) as u8;
        }
    }
    lut
}

/// One channel scaled by `v_new / v`: `round(c·v_new/v)` half up; 0 when `v` = 0.
/// (`c ≤ v` for a channel of a pixel whose max is `v`, so the result is ≤ `v_new`.)
#[inline]
pub fn scale_channel(c: u8, v: u8, v_new: u8) -> u8 {
    if v == 0 {
        return 0;
    }
    let (c, v, n) = (u32::from(c), u32::from(v), u32::from(v_new));
    ((2 * c * n + v) / (2 * v)).min(255) as u8
}

/// Per-pixel table of step 3a for one image: `table[(v << 8) | c]` = channel `c` of a pixel
/// with max `v`, after equalisation.
pub fn scale_table(lut: &[u8; 256]) -> Vec<u8> {
    let mut t = vec![0u8; 256 * 256];
    for (v, row) in t.chunks_exact_mut(256).enumerate().skip(1) {
        // scale_channel(c, v, n) = floor((2cn + v) / 2v), kept as quotient and remainder while
        // c counts up: no division per entry.
        let (step, den) = (2 * u32::from(lut[v]), 2 * v as u32);
        let (mut q, mut rem) = (0u32, v as u32);
        for slot in row.iter_mut().take(v + 1) {
            while rem >= den {
                rem -= den;
                q += 1;
            }
            *slot = q.min(255) as u8;
            rem += step;
        }
    }
    t
}

/// Apply the step-3a table to one row of interleaved RGB.
#[inline]
pub(crate) fn ghe_row(src: &[u8], table: &[u8], out: &mut [u8]) {
    for (s, o) in src.chunks_exact(3).zip(out.chunks_exact_mut(3)) {
        let v = (s[0].max(s[1]).max(s[2]) as usize) << 8;
        o[0] = table[v | s[0] as usize];
        o[1] = table[v | s[1] as usize];
        o[2] = table[v | s[2] as usize];
    }
}

/// Step 3a alone, on `img` taken as the step-2 image.
pub fn ghe(img: &RgbImage) -> RgbImage {
    let table = scale_table(&equalisation_lut(&value_histogram(img.as_raw())));
    let mut out = vec![0u8; img.as_raw().len()];
    ghe_row(img.as_raw(), &table, &mut out);
    RgbImage::from_raw(img.width(), img.height(), out).expect("same dimensions")
}
