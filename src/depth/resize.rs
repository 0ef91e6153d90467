//! Bilinear resizing of f32 planes with half-pixel centres, and the 2×2 average downsample.
//!
//! Convention (the one of OpenCV `INTER_LINEAR` on float images and PyTorch
//! `interpolate(mode="bilinear", align_corners=False)`): destination pixel `d` samples the
//! source at `s = (d + 0.5)·(src/dst) − 0.5`, clamped below at 0; the two taps are `floor(s)`
//! and `floor(s) + 1` clamped to the last pixel (edge replication). For a factor of exactly
//! 2 down this is the mean of each 2×2 block, which [`downsample2x2_mean`] computes directly.

use super::{DepthError, DepthMap};

/// Precomputed taps for one axis: for destination index `d`, the samples `lo[d]`, `hi[d]`
/// and the weight `w[d]` of `hi`.
#[derive(Debug, Clone)]
pub(crate) struct Taps {
    pub lo: Vec<usize>,
    pub hi: Vec<usize>,
    pub w: Vec<f32>,
}

impl Taps {
    pub(crate) fn new(src: usize, dst: usize) -> Taps {
        let scale = src as f64 / dst as f64;
        let mut lo = Vec::with_capacity(dst);
        let mut hi = Vec::with_capacity(dst);
        let mut w = Vec::with_capacity(dst);
        for d in 0..dst {
            // f64 so that the sample position is exact for the usual integer ratios.
            let s = ((d as f64 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(src - 1);
            let i1 = (i0 + 1).min(src - 1);
            lo.push(i0);
            hi.push(i1);
            w.push(if i1 == i0 {
                0.0
            } else {
                (s - i0 as f64) as f32
            });
        }
        Taps { lo, hi, w }
    }
}

/// Resize one row-major plane of `sw × sh` to `dw × dh`.
///
/// Panics when `src.len() != sw·sh` or a size is zero; [`resize_map`] is the checked entry.
pub fn resize_plane(src: &[f32], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f32> {
    assert!(
        sw > 0 && sh > 0 && dw > 0 && dh > 0,
        "resize_plane: zero size"
    );
    assert_eq!(src.len(), sw * sh, "resize_plane: buffer size");
    if sw == dw && sh == dh {
        return src.to_vec();
    }
    let tx = Taps::new(sw, dw);
    let ty = Taps::new(sh, dh);
    let mut out = vec![0.0f32; dw * dh];
    // Horizontal pass into two reusable rows, then a vertical blend: each source row is
    // interpolated at most twice per destination row.
    let mut row_lo = vec![0.0f32; dw];
    let mut row_hi = vec![0.0f32; dw];
    for (dy, out_row) in out.chunks_exact_mut(dw).enumerate() {
        let (y0, y1, wy) = (ty.lo[dy], ty.hi[dy], ty.w[dy]);
        horizontal(&src[y0 * sw..(y0 + 1) * sw], &tx, &mut row_lo);
        if y1 != y0 && wy != 0.0 {
            horizontal(&src[y1 * sw..(y1 + 1) * sw], &tx, &mut row_hi);
            for ((o, &a), &b) in out_row.iter_mut().zip(&row_lo).zip(&row_hi) {
                *o = a + (b - a) * wy;
            }
        } else {
            out_row.copy_from_slice(&row_lo);
        }
    }
    out
}

/// One row interpolated along x with `tx` (`out.len()` destination samples).
pub(crate) fn horizontal(row: &[f32], tx: &Taps, out: &mut [f32]) {
    for (d, o) in out.iter_mut().enumerate() {
        let a = row[tx.lo[d]];
        let b = row[tx.hi[d]];
        *o = a + (b - a) * tx.w[d];
    }
}

/// Resize a map bilinearly (half-pixel centres) to `width × height`.
pub fn resize_map(map: &DepthMap, width: u32, height: u32) -> Result<DepthMap, DepthError> {
    if map.width == 0 || map.height == 0 {
        return Err(DepthError::Empty(
            "cannot resize a map with no pixels".into(),
        ));
    }
    if width == 0 || height == 0 {
        return Err(DepthError::Empty(format!(
            "cannot resize to {width}×{height}"
        )));
    }
    let data = resize_plane(
        &map.data,
        map.width as usize,
        map.height as usize,
        width as usize,
        height as usize,
    );
    Ok(DepthMap::new(width, height, data))
}

/// Mean of each 2×2 block: `W×H → W/2 × H/2`. Both sizes must be even (this is the
/// reference for the ONNX prior, which averages 480×640 down to 240×320).
pub fn downsample2x2_mean(map: &DepthMap) -> Result<DepthMap, DepthError> {
    let (w, h) = (map.width as usize, map.height as usize);
    if w == 0 || h == 0 || w % 2 != 0 || h % 2 != 0 {
        return Err(DepthError::SizeMismatch(format!(
            "2×2 average needs an even, non-zero size, got {w}×{h}"
        )));
    }
    let (ow, oh) = (w / 2, h / 2);
    let mut out = Vec::with_capacity(ow * oh);
    for y in 0..oh {
        let r0 = &map.data[2 * y * w..(2 * y + 1) * w];
        let r1 = &map.data[(2 * y + 1) * w..(2 * y + 2) * w];
        for x in 0..ow {
            // Pairwise sums in the order an ONNX AveragePool / bilinear blend would use
            // keep the result within float rounding of both.
            let top = r0[2 * x] + r0[2 * x + 1];
            let bottom = r1[2 * x] + r1[2 * x + 1];
            out.push((top + bottom) * 0.25);
        }
    }
    Ok(DepthMap::new(ow as u32, oh as u32, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_factor_two_down_are_block_pairs() {
        let t = Taps::new(8, 4);
        assert_eq!(t.lo, vec![0, 2, 4, 6]);
        assert_eq!(t.hi, vec![1, 3, 5, 7]);
        assert!(t.w.iter().all(|&w| (w - 0.5).abs() < 1e-7));
    }

    #[test]
    fn taps_clamp_at_both_edges() {
        let t = Taps::new(2, 4);
        // s = -0.25 → 0 (clamped), 0.25, 0.75, 1.25 → last pixel.
        assert_eq!(t.lo, vec![0, 0, 0, 1]);
        assert_eq!(t.hi, vec![1, 1, 1, 1]);
        assert_eq!(t.w, vec![0.0, 0.25, 0.75, 0.0]);
    }
}
