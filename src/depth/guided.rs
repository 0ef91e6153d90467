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

/// Apply the guided filter to `src` with `guide` (both the same size).
pub fn guided_filter(
    guide: &DepthMap,
    src: &DepthMap,
    params: GuidedParams,
) -> Result<DepthMap, DepthError> {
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

    // Pass 1: means of I, p, I·p, I·I → the linear coefficients a, b of every window.
    let mut a = vec![0.0f32; w * h];
    let mut b = vec![0.0f32; w * h];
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
            let ar = &mut a[y * w..(y + 1) * w];
            let br = &mut b[y * w..(y + 1) * w];
            for ((m, ao), bo) in means.iter().zip(ar).zip(br) {
                let [mi, mp, mip, mii] = *m;
                let cov = mip - mi * mp;
                let var = mii - mi * mi;
                let av = cov / (var + eps);
                *ao = av as f32;
                *bo = (mp - av * mi) as f32;
            }
        },
    );

    // Pass 2: q = mean(a)·I + mean(b).
    let mut q = vec![0.0f32; w * h];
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
        |y, means| {
            let gi = &guide[y * w..(y + 1) * w];
            let qr = &mut q[y * w..(y + 1) * w];
            for ((o, m), &i) in qr.iter_mut().zip(means).zip(gi) {
                *o = (m[0] * i as f64 + m[1]) as f32;
            }
        },
    );
    q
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
fn box_means<const C: usize>(
    w: usize,
    h: usize,
    r: usize,
    mut fill: impl FnMut(usize, &mut [[f64; C]]),
    mut emit: impl FnMut(usize, &[[f64; C]]),
) {
    let mut colsum = vec![[0.0f64; C]; w];
    let mut row = vec![[0.0f64; C]; w];
    let mut means = vec![[0.0f64; C]; w];
    let inv_cx: Vec<f64> = (0..w).map(|x| 1.0 / window_count(x, r, w) as f64).collect();

    for y in 0..=r.min(h - 1) {
        fill(y, &mut row);
        for (s, v) in colsum.iter_mut().zip(&row) {
            for c in 0..C {
                s[c] += v[c];
            }
        }
    }
    for y in 0..h {
        let inv_cy = 1.0 / window_count(y, r, h) as f64;
        horizontal(&colsum, r, &inv_cx, inv_cy, &mut means);
        emit(y, &means);
        if y + 1 == h {
            break;
        }
        // Window of row y+1 is [y+1−r, y+1+r]: row y+1+r enters, row y−r leaves.
        if y + 1 + r < h {
            fill(y + 1 + r, &mut row);
            for (s, v) in colsum.iter_mut().zip(&row) {
                for c in 0..C {
                    s[c] += v[c];
                }
            }
        }
        if y >= r {
            fill(y - r, &mut row);
            for (s, v) in colsum.iter_mut().zip(&row) {
                for c in 0..C {
                    s[c] -= v[c];
                }
            }
        }
    }
}

/// Horizontal running sum of one row of column sums, scaled to means.
#[inline]
fn horizontal<const C: usize>(
    colsum: &[[f64; C]],
    r: usize,
    inv_cx: &[f64],
    inv_cy: f64,
    out: &mut [[f64; C]],
) {
    let w = colsum.len();
    let mut acc = [0.0f64; C];
    for s in &colsum[..=r.min(w - 1)] {
        for c in 0..C {
            acc[c] += s[c];
        }
    }
    for x in 0..w {
        let k = inv_cx[x] * inv_cy;
        for c in 0..C {
            out[x][c] = acc[c] * k;
        }
        if x + 1 + r < w {
            let s = &colsum[x + 1 + r];
            for c in 0..C {
                acc[c] += s[c];
            }
        }
        if x >= r {
            let s = &colsum[x - r];
            for c in 0..C {
                acc[c] -= s[c];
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
    fn box_mean_of_a_ramp_row() {
        // 1×5 row 0..4, r = 1: [0.5, 1, 2, 3, 3.5].
        let out = box_mean(&[0.0, 1.0, 2.0, 3.0, 4.0], 5, 1, 1);
        assert_eq!(out, vec![0.5, 1.0, 2.0, 3.0, 3.5]);
    }
}
