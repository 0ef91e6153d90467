//! The UDepth authors' refinement (their `utils.gf` / `output_result`): a guided filter whose
//! guide is a salient-object mask, `r = GF(mask, 255·d/max(d), radius, eps)·max(d)/255`, with
//! the semantics of `cv2.ximgproc.guidedFilter`, the call the authors make:
//! - the 8-bit guide is used as its values 0–255 (not scaled to [0, 1]), so `eps` is on that
//!   scale (the authors' 0.2 is tiny against a mask's variance: edges are kept hard);
//! - every box mean is OpenCV's normalised `boxFilter` with `BORDER_REFLECT` (`fedcba|abcdef`,
//!   the edge sample repeated), not the shrinking windows of [`super::guided`].
//!
//! Checked against `cv2.ximgproc.guidedFilter` (opencv-contrib-python-headless 5.1) on random
//! 31×23 maps and masks, radius 4, eps 0.2: a numpy reimplementation with these two rules
//! agreed to 0.0027 on the 0–255 scale (float32 rounding); with `BORDER_REFLECT_101`,
//! replicated borders or a guide scaled to [0, 1] it was off by 15–39. This function against
//! `cv2.ximgproc.guidedFilter(mask, 255·d/max(d), 4, 0.2)·max(d)/255` on the prior's maps of
//! the 11 shared USOD10K samples with their masks (640×480, `tools/mask_refine_check.py`): at
//! most 6.4e-5 of the map's range apart (6.5e-5 after `fusion`). The per-pixel arithmetic is f32 in
//! cv2's order (sums in f64, as OpenCV's `boxFilter`), because the reference itself is f32:
//! exact arithmetic is up to 1.8e-4 of the range away from it. The surfaces are `refine=mask`
//! on `/depth` and `/evaluate`, and `--refine mask` on the CLI ([`crate::pipeline::Refine`]).

use super::{DepthError, DepthMap};

/// The authors' defaults.
pub const DEFAULT_RADIUS: u32 = 4;
pub const DEFAULT_EPS: f32 = 0.2;

/// Reflect index `i` (any integer) into `0..n` the way `BORDER_REFLECT` does, also for
/// windows wider than the axis (the reflection repeats with period `2n`).
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let period = 2 * n;
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - 1 - m }) as usize
}

/// Normalised `(2r+1)²` box mean with `BORDER_REFLECT`, separable, O(1) per sample. Sums are
/// kept in f64 and each mean rounded to f32, as OpenCV's `boxFilter` does for float images
/// (its sum type for `CV_32F` is `CV_64F`).
fn box_mean_reflect(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let win = ((2 * r + 1) * (2 * r + 1)) as f64;
    // Reflected source index of every padded position, once per axis.
    let xs: Vec<usize> = (0..w + 2 * r)
        .map(|k| reflect(k as isize - r as isize, w))
        .collect();
    let ys: Vec<usize> = (0..h + 2 * r)
        .map(|k| reflect(k as isize - r as isize, h))
        .collect();
    // Horizontal running sums, row by row.
    let mut tmp = vec![0.0f64; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut tmp[y * w..(y + 1) * w];
        let mut sum: f64 = xs[..2 * r + 1].iter().map(|&i| f64::from(row[i])).sum();
        for x in 0..w {
            out[x] = sum;
            if x + 1 < w {
                sum += f64::from(row[xs[x + 2 * r + 1]]) - f64::from(row[xs[x]]);
            }
        }
    }
    // Vertical running sums over whole rows (contiguous, so the adds vectorise).
    let mut acc = vec![0.0f64; w];
    for &yy in &ys[..2 * r + 1] {
        for (a, v) in acc.iter_mut().zip(&tmp[yy * w..(yy + 1) * w]) {
            *a += v;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for (o, a) in out[y * w..(y + 1) * w].iter_mut().zip(&acc) {
            *o = (a / win) as f32;
        }
        if y + 1 < h {
            let (add, sub) = (ys[y + 2 * r + 1], ys[y]);
            for x in 0..w {
                acc[x] += tmp[add * w + x] - tmp[sub * w + x];
            }
        }
    }
    out
}

/// Refine `depth` with `mask` (8-bit, row-major, the map's size) as the guide, the authors'
/// way (module docs). A map with no positive finite maximum is returned as it is (there is
/// nothing to scale by).
pub fn mask_guided_filter(
    mask: &[u8],
    depth: &DepthMap,
    radius: u32,
    eps: f32,
) -> Result<DepthMap, DepthError> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    if w == 0 || h == 0 {
        return Err(DepthError::Empty("the depth map has no pixels".into()));
    }
    if mask.len() != w * h {
        return Err(DepthError::SizeMismatch(format!(
            "the mask has {} samples, the {w}×{h} map needs {}",
            mask.len(),
            w * h
        )));
    }
    if radius > super::guided::MAX_RADIUS {
        return Err(DepthError::InvalidParameter(format!(
            "gf_radius must be at most {}, got {radius}",
            super::guided::MAX_RADIUS
        )));
    }
    if !(eps.is_finite() && eps > 0.0) {
        return Err(DepthError::InvalidParameter(format!(
            "gf_eps must be a finite number > 0, got {eps}"
        )));
    }
    let max = depth.finite_range().map(|(_, hi)| hi).filter(|m| *m > 0.0);
    let Some(max) = max else {
        return Ok(depth.clone());
    };
    // Every per-pixel step in f32, in the order cv2.ximgproc.guidedFilter takes them: the
    // reference the authors' published maps come from. Exact (f64) arithmetic differs from it
    // by up to 1.8e-4 of the range on USOD10K frames, where a 255-valued mask makes
    // `mean(I²) − mean(I)²` cancel; this way the difference is at most 6.7e-5.
    let scale = 255.0 / max;
    let i: Vec<f32> = mask.iter().map(|&v| f32::from(v)).collect();
    let p: Vec<f32> = depth
        .data
        .iter()
        .map(|&v| if v.is_finite() { v * scale } else { 0.0 })
        .collect();
    let r = radius as usize;
    let ii: Vec<f32> = i.iter().map(|v| v * v).collect();
    let ip: Vec<f32> = i.iter().zip(&p).map(|(a, b)| a * b).collect();
    let (mi, mp) = (box_mean_reflect(&i, w, h, r), box_mean_reflect(&p, w, h, r));
    let (mii, mip) = (
        box_mean_reflect(&ii, w, h, r),
        box_mean_reflect(&ip, w, h, r),
    );
    let a: Vec<f32> = (0..w * h)
        .map(|k| (mip[k] - mi[k] * mp[k]) / (mii[k] - mi[k] * mi[k] + eps))
        .collect();
    let b: Vec<f32> = (0..w * h).map(|k| mp[k] - a[k] * mi[k]).collect();
    let (ma, mb) = (box_mean_reflect(&a, w, h, r), box_mean_reflect(&b, w, h, r));
    let data = (0..w * h).map(|k| (ma[k] * i[k] + mb[k]) / scale).collect();
    Ok(DepthMap::new(depth.width, depth.height, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Box mean by direct summation over the reflected window: an independent reference.
    fn naive_box(src: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
        let r = r as isize;
        let mut out = vec![0.0; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut s = 0.0;
                for dy in -r..=r {
                    for dx in -r..=r {
                        s += src[reflect(y + dy, h) * w + reflect(x + dx, w)];
                    }
                }
                out[y as usize * w + x as usize] = s / ((2 * r + 1) * (2 * r + 1)) as f64;
            }
        }
        out
    }

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn reflect_repeats_the_edge_sample() {
        let got: Vec<usize> = (-4..9).map(|i| reflect(i, 4)).collect();
        assert_eq!(got, [3, 2, 1, 0, 0, 1, 2, 3, 3, 2, 1, 0, 0]);
    }

    #[test]
    fn running_box_equals_direct_summation_even_when_windows_outgrow_the_map() {
        let mut seed = 7;
        let (w, h) = (13, 9);
        let src: Vec<f32> = (0..w * h).map(|_| lcg(&mut seed) as f32).collect();
        let wide: Vec<f64> = src.iter().map(|&v| f64::from(v)).collect();
        for r in [0, 1, 4, 6, 20] {
            let a = box_mean_reflect(&src, w, h, r);
            let b = naive_box(&wide, w, h, r);
            // Only the final rounding to f32 separates them.
            let worst = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (f64::from(*x) - y).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-7, "r = {r}: {worst}");
        }
    }

    #[test]
    fn the_filter_follows_the_mask_edge_and_keeps_the_scale() {
        // A map that is 0.2 left and 0.8 right, blurred across x = 8..12; a mask with a hard
        // edge at x = 10: the refined map snaps to the mask's edge.
        let (w, h) = (20u32, 8u32);
        let depth = DepthMap::new(
            w,
            h,
            (0..h)
                .flat_map(|_| (0..w).map(|x| 0.2 + 0.6 * ((x as f32 - 8.0) / 4.0).clamp(0.0, 1.0)))
                .collect(),
        );
        let mask: Vec<u8> = (0..h)
            .flat_map(|_| (0..w).map(|x| if x < 10 { 0 } else { 255 }))
            .collect();
        let out = mask_guided_filter(&mask, &depth, DEFAULT_RADIUS, DEFAULT_EPS).unwrap();
        let at = |x: u32| out.data[(3 * w + x) as usize];
        assert!(at(9) < 0.45 && at(10) > 0.55, "{} {}", at(9), at(10));
        assert!((at(0) - 0.2).abs() < 0.05 && (at(19) - 0.8).abs() < 0.05);
        // Errors are refused, not guessed.
        assert!(mask_guided_filter(&mask[1..], &depth, 4, 0.2).is_err());
        assert!(mask_guided_filter(&mask, &depth, 4, 0.0).is_err());
    }
}
