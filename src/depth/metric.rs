//! Metric depth from sparse range points and the model's relative map (SPEC §7), as pure
//! functions over buffers. Three methods ([`PointsMethod`]):
//!
//! - `points-only`: the points alone, depth interpolated linearly over their Delaunay
//!   triangulation (`spade`) inside the convex hull, nearest point outside. No image, no
//!   model: the honest baseline.
//! - `global`: the published baseline (MiDaS, VI-Depth): one least-squares scale and shift of
//!   the relative map in inverse depth, `1/d ≈ s·p + t`, no robustness; an aligned inverse
//!   depth below `1/(GLOBAL_CAP_FACTOR·max point depth)` is held there (farther than any
//!   point, never "nearest").
//! - `robust` (default), in log depth `ℓ = ln d`, with `q = −ln max(p, REL_FLOOR)` the
//!   relative map as a log depth up to scale:
//!   1. points at the same pixel position are merged (geometric mean);
//!   2. the *prior weight* `b` is chosen from [`PRIOR_WEIGHTS`] by leave-one-out: each point's
//!      `v = ℓ − b·q` is predicted from its Delaunay neighbours (below); the `b` with the
//!      smallest median absolute error wins, ties to the smaller. So the relative map shapes
//!      the result exactly as much as it predicts held-out points (on FLSea it mostly does
//!      not, and `b = 0`);
//!   3. outlier rejection, up to [`REJECT_ROUNDS`] rounds (until nothing changes), per input
//!      reading (two readings at one pixel are judged separately), every reading re-judged
//!      each round against the points kept by the last: a vertex's prediction is a
//!      Huber-weighted plane fit (3 IRLS steps) of `v` over up to [`NEIGHBOURS`] nearest kept
//!      points among its 1- and 2-ring Delaunay neighbours; residual `r`; threshold
//!      `τ = max(REJECT_SIGMAS·1.4826·MAD(r), REJECT_FLOOR)`. A reading with `|r| > τ` is a
//!      suspect; it is rejected unless
//!      - a kept direct (1-ring) neighbour is a worse suspect: then it keeps its state this
//!        round, because that neighbour may be what pulls its prediction off (it is judged
//!        again once the worse one is out), or
//!      - at least [`REJECT_SUPPORT`] kept direct neighbours `j` *carry* to it: `v_j` plus
//!        `j`'s own fitted plane slope times the offset, that slope term held within `±τ`,
//!        lies within `τ` of its `v`. A point at a real depth edge agrees with the planes
//!        of its own side and is kept; a gross outlier agrees with none, even on a steep
//!        slope where its value happens to equal a point one or two columns away (plain
//!        value agreement, or agreement anywhere in the 2-ring, would let it through);
//!   4. densification of the residual `v` of the kept points: linear over their Delaunay
//!      triangles inside the hull; outside, a weighted plane fit of the [`EXTRAP_K`] nearest
//!      points (weights `1/(dist + EXTRAP_OFFSET·L)²` with `L = 0.0874·diagonal`, ridge [`EXTRAP_RIDGE`] on the slopes)
//!      evaluated on a grid every [`EXTRAP_STEP`] pixels and bilinearly interpolated, held
//!      within [`EXTRAP_MARGIN`] of those points' range;
//!   5. `ℓ(x) = v(x) + b·q(x)`, then a guided filter (radius [`EDGE_RADIUS`], ε
//!      [`EDGE_EPS`]) of `ℓ` with the image's luma as guide, so the correction follows image
//!      edges rather than triangle edges; `d = exp(ℓ)`. It is the fast guided filter with its
//!      coefficients at 1/[`EDGE_SUBSAMPLE`] of the size: `ℓ` is smooth between the points,
//!      and on FLSea the result is as good as the full filter's at a quarter of the work.
//!
//! Why log depth: a relative error is symmetric there, an outlier factor of ×3 and ×⅓ are
//! equally far, and a planar patch's depth is smooth in it.

use std::fmt;
use std::str::FromStr;

use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

use super::DepthMap;
use super::guided::{GuidedParams, fast_guided_filter};
use super::points::{MapPoint, PointsError};

/// Floor of the relative map before its logarithm (its range is [0.001, 1]).
pub const REL_FLOOR: f64 = 1e-3;
/// `global`: aligned inverse depth is held at or above `1/(this · largest point depth)`.
pub const GLOBAL_CAP_FACTOR: f64 = 2.0;
/// `robust`: candidate weights of the relative map's log shape.
pub const PRIOR_WEIGHTS: [f64; 4] = [0.0, 0.25, 0.5, 1.0];
/// `robust`: neighbours of a point's leave-one-out prediction.
pub const NEIGHBOURS: usize = 10;
/// `robust`: most rejection rounds (each on the points kept by the previous one; it stops
/// early when nothing changes). Suspects next to a worse suspect wait a round, so clustered
/// outliers need several.
pub const REJECT_ROUNDS: usize = 6;
/// `robust`: threshold in robust standard deviations of the residuals.
pub const REJECT_SIGMAS: f64 = 3.0;
/// `robust`: smallest threshold in log depth (≈ ±16 %): clean points are never rejected for
/// residuals smaller than the scene's own roughness.
pub const REJECT_FLOOR: f64 = 0.15;
/// `robust`: direct (1-ring) neighbours agreeing within the threshold that keep a point anyway.
pub const REJECT_SUPPORT: usize = 2;
/// `robust`: fewer points than this skip the rejection (nothing to vote with).
pub const REJECT_MIN_POINTS: usize = 6;
/// `robust`: points in the plane fit outside the hull.
pub const EXTRAP_K: usize = 12;
/// `robust`: ridge on the plane's slopes outside the hull (relative to the weights).
pub const EXTRAP_RIDGE: f64 = 0.1;
/// `robust`: weight offset of the plane fit outside the hull, in neighbourhood scales.
pub const EXTRAP_OFFSET: f64 = 0.1;
/// `robust`: weight offset of the leave-one-out plane fits, in neighbourhood scales.
pub const LOO_OFFSET: f64 = 0.3;
/// `robust`: ridge of the leave-one-out plane fits, relative to their total weight.
pub const LOO_RIDGE: f64 = 1e-2;
/// `robust`: grid step (pixels) of the extrapolated field.
pub const EXTRAP_STEP: usize = 8;
/// `robust`: extrapolated log depth stays within this of its points' range (≈ ×1.22).
pub const EXTRAP_MARGIN: f64 = 0.2;
/// `robust`: guided filter of the log depth.
pub const EDGE_RADIUS: u32 = 4;
pub const EDGE_EPS: f32 = 0.01;
/// `robust`: the guided filter's coefficients are computed at 1/this of the size.
pub const EDGE_SUBSAMPLE: u32 = 2;
/// Neighbourhood length scale as a fraction of the image diagonal (plane fits' coordinates
/// and weights are expressed in it).
const SCALE_OF_DIAG: f64 = 0.0874;

/// How metric depth is made from the points (`points_method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PointsMethod {
    /// Outlier rejection + log-residual densification shaped by the relative map (default).
    #[default]
    Robust,
    /// One least-squares scale-shift of the relative map in inverse depth.
    Global,
    /// The points interpolated alone.
    PointsOnly,
}

impl PointsMethod {
    pub const ALL: [PointsMethod; 3] = [
        PointsMethod::Robust,
        PointsMethod::Global,
        PointsMethod::PointsOnly,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PointsMethod::Robust => "robust",
            PointsMethod::Global => "global",
            PointsMethod::PointsOnly => "points-only",
        }
    }

    /// Fewest usable points the method accepts: a triangle for `robust`, two unknowns for
    /// `global`, one for `points-only` (nearest everywhere).
    pub fn min_points(self) -> usize {
        match self {
            PointsMethod::Robust => 3,
            PointsMethod::Global => 2,
            PointsMethod::PointsOnly => 1,
        }
    }
}

impl FromStr for PointsMethod {
    type Err = PointsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        PointsMethod::ALL
            .into_iter()
            .find(|m| m.name() == s.trim())
            .ok_or_else(|| {
                PointsError::BadParameter(format!(
                    "unknown points_method '{s}' (expected robust, global or points-only)"
                ))
            })
    }
}

impl fmt::Display for PointsMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A metric map and what the method did with the points.
#[derive(Debug, Clone)]
pub struct MetricDepth {
    /// Metres, larger = farther.
    pub map: DepthMap,
    /// Input points the map rests on.
    pub used: usize,
    /// Input points the method rejected as outliers (always 0 for `global`, `points-only`).
    pub rejected: usize,
    /// `robust`: the weight chosen for the relative map's shape (0 otherwise).
    pub prior_weight: f64,
}

/// Metric depth at the size of `relative` (an inverse-relative map) from `points` in its pixel
/// coordinates. `guide` (the image's luma at the same size) is used by `robust`.
pub fn metric_depth(
    relative: &DepthMap,
    guide: &DepthMap,
    points: &[MapPoint],
    method: PointsMethod,
) -> Result<MetricDepth, PointsError> {
    let (w, h) = (relative.width as usize, relative.height as usize);
    if w == 0 || h == 0 || (guide.width, guide.height) != (relative.width, relative.height) {
        return Err(PointsError::BadParameter(format!(
            "metric depth needs a non-empty relative map and a guide of its size ({}×{} vs {}×{})",
            relative.width, relative.height, guide.width, guide.height
        )));
    }
    if points.len() < method.min_points() {
        return Err(too_few(method, points.len()));
    }
    match method {
        PointsMethod::PointsOnly => points_only(w, h, points),
        PointsMethod::Global => global(relative, points),
        PointsMethod::Robust => robust(relative, guide, points),
    }
}

fn too_few(method: PointsMethod, usable: usize) -> PointsError {
    PointsError::TooFew(format!(
        "points_method {method} needs at least {} usable points, got {usable}",
        method.min_points()
    ))
}

/// A vertex of the triangulation: its position and its index in the merged point list.
#[derive(Debug, Clone, Copy)]
struct Vtx {
    x: f64,
    y: f64,
}

impl HasPosition for Vtx {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        Point2::new(self.x, self.y)
    }
}

type Tri = DelaunayTriangulation<Vtx>;

/// Points merged by identical position: positions, log depths (geometric mean) and, for each
/// input point, its merged index.
struct Merged {
    x: Vec<f64>,
    y: Vec<f64>,
    ld: Vec<f64>,
    of_input: Vec<usize>,
}

fn merge(points: &[MapPoint]) -> Merged {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        (points[a].x, points[a].y)
            .partial_cmp(&(points[b].x, points[b].y))
            .expect("finite coordinates")
    });
    let mut m = Merged {
        x: Vec::new(),
        y: Vec::new(),
        ld: Vec::new(),
        of_input: vec![0; points.len()],
    };
    let mut count: Vec<f64> = Vec::new();
    for i in order {
        let p = points[i];
        let same = m.x.last() == Some(&p.x) && m.y.last() == Some(&p.y);
        if !same {
            m.x.push(p.x);
            m.y.push(p.y);
            m.ld.push(0.0);
            count.push(0.0);
        }
        let k = m.x.len() - 1;
        m.ld[k] += p.depth.ln();
        count[k] += 1.0;
        m.of_input[i] = k;
    }
    for (l, c) in m.ld.iter_mut().zip(&count) {
        *l /= c;
    }
    m
}

fn triangulate(xs: &[f64], ys: &[f64]) -> Result<Tri, PointsError> {
    let v: Vec<Vtx> = xs.iter().zip(ys).map(|(&x, &y)| Vtx { x, y }).collect();
    Tri::bulk_load_stable(v)
        .map_err(|e| PointsError::BadParameter(format!("cannot triangulate the points: {e:?}")))
}

/// Whether a pixel with area-scaled barycentric weights `wt` lies in a triangle of signed
/// `area`, edges included to within `eps` (≤ 0), so shared edges are never left out.
#[inline]
fn inside(area: f64, eps: f64, wt: [f64; 3]) -> bool {
    if area > 0.0 {
        wt.iter().all(|&x| x >= eps)
    } else {
        wt.iter().all(|&x| x <= -eps)
    }
}

/// Fill `out` inside the triangles of `tri` by linear interpolation of `values` (indexed like
/// the vertices); `filled` marks the pixels written. Pixel centres are at integer coordinates.
fn rasterize(tri: &Tri, values: &[f64], w: usize, h: usize, out: &mut [f64], filled: &mut [bool]) {
    for face in tri.inner_faces() {
        let [a, b, c] = face.vertices();
        let (pa, pb, pc) = (a.position(), b.position(), c.position());
        let (va, vb, vc) = (
            values[a.fix().index()],
            values[b.fix().index()],
            values[c.fix().index()],
        );
        let area = (pb.x - pa.x) * (pc.y - pa.y) - (pc.x - pa.x) * (pb.y - pa.y);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = pa.x.min(pb.x).min(pc.x).ceil().max(0.0) as usize;
        let x1 = pa.x.max(pb.x).max(pc.x).floor().min((w - 1) as f64);
        let y0 = pa.y.min(pb.y).min(pc.y).ceil().max(0.0) as usize;
        let y1 = pa.y.max(pb.y).max(pc.y).floor().min((h - 1) as f64);
        if x1 < 0.0 || y1 < 0.0 {
            continue;
        }
        let (x1, y1) = (x1 as usize, y1 as usize);
        let eps = -1e-9 * area.abs();
        let sign = area.signum();
        // The three edge functions below are linear in x along a row; where `sign·w ≥ eps`
        // for all three is an interval. Only that interval, widened by a pixel against
        // rounding, is tested (the test itself is unchanged): the bounding box of a thin
        // triangle is mostly outside it.
        let slopes = [
            sign * (pb.y - pc.y),  // wa
            sign * (pc.y - pa.y),  // wb
            -sign * (pb.y - pa.y), // wc
        ];
        for y in y0..=y1 {
            let fy = y as f64;
            let at_x0 = {
                let fx = x0 as f64;
                let wb = (fx - pa.x) * (pc.y - pa.y) - (pc.x - pa.x) * (fy - pa.y);
                let wc = (pb.x - pa.x) * (fy - pa.y) - (fx - pa.x) * (pb.y - pa.y);
                [sign * (area - wb - wc), sign * wb, sign * wc]
            };
            let (mut lo, mut hi) = (x0 as f64, x1 as f64);
            for (&a, &b) in slopes.iter().zip(&at_x0) {
                // sign·w(x) = b + a·(x − x0) ≥ eps
                if a > 0.0 {
                    lo = lo.max(x0 as f64 + (eps - b) / a);
                } else if a < 0.0 {
                    hi = hi.min(x0 as f64 + (eps - b) / a);
                } else if b < eps - 1e-9 * area.abs() {
                    hi = lo - 3.0; // nowhere on this row
                }
            }
            if lo > hi + 2.0 {
                continue;
            }
            let xs = ((lo.floor() - 1.0).max(x0 as f64)) as usize;
            let xe = ((hi.ceil() + 1.0).min(x1 as f64)) as usize;
            // Barycentric weights of b and c, scaled by the signed area: exact at the span's
            // start, then stepped along the row (they are linear in x).
            let fx = xs as f64;
            let mut wb = (fx - pa.x) * (pc.y - pa.y) - (pc.x - pa.x) * (fy - pa.y);
            let mut wc = (pb.x - pa.x) * (fy - pa.y) - (fx - pa.x) * (pb.y - pa.y);
            let (dwb, dwc) = (pc.y - pa.y, -(pb.y - pa.y));
            for x in xs..=xe {
                if x > xs {
                    wb += dwb;
                    wc += dwc;
                }
                let wa = area - wb - wc;
                let i = y * w + x;
                if inside(area, eps, [wa, wb, wc]) && !filled[i] {
                    out[i] = (wa * va + wb * vb + wc * vc) / area;
                    filled[i] = true;
                }
            }
        }
    }
}

fn points_only(w: usize, h: usize, points: &[MapPoint]) -> Result<MetricDepth, PointsError> {
    let m = merge(points);
    let depth: Vec<f64> = m.ld.iter().map(|l| l.exp()).collect();
    let tri = triangulate(&m.x, &m.y)?;
    let mut out = vec![0.0f64; w * h];
    let mut filled = vec![false; w * h];
    rasterize(&tri, &depth, w, h, &mut out, &mut filled);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !filled[i] {
                let v = tri
                    .nearest_neighbor(Point2::new(x as f64, y as f64))
                    .expect("at least one vertex");
                out[i] = depth[v.fix().index()];
            }
        }
    }
    Ok(MetricDepth {
        map: to_map(w, h, out.into_iter().map(|v| v as f32)),
        used: points.len(),
        rejected: 0,
        prior_weight: 0.0,
    })
}

fn to_map(w: usize, h: usize, values: impl Iterator<Item = f32>) -> DepthMap {
    DepthMap::new(w as u32, h as u32, values.collect())
}

/// `e^x` of every value, in place: `2^(x·log2 e)` as `2^n` by the exponent bits times a
/// degree-5 fit of `2^f` on `f ∈ [−½, ½]`, `x` held within ±80. Relative error < 1e−6 for
/// |x| ≤ 10, i.e. depths from 45 µm to 22 km (tested). libm's `expf` is a call per pixel;
/// this loop vectorises (a 640×480 map: 0.55 ms with `expf`).
fn exp_all(mut v: Vec<f32>) -> Vec<f32> {
    // n = round(y) from the bits of y + 1.5·2^23 (no saturating float-to-int cast, which
    // would be done one lane at a time).
    const SHIFTER: f32 = 12_582_912.0;
    const C: [f32; 6] = [
        1.000_000_1,
        std::f32::consts::LN_2, // the fitted value, to f32 precision
        0.240_221_07,
        0.055_503_27,
        0.009_676_037,
        0.001_340_043_3,
    ];
    for x in v.iter_mut() {
        let y = x.clamp(-80.0, 80.0) * std::f32::consts::LOG2_E;
        let t = y + SHIFTER;
        let f = y - (t - SHIFTER);
        let p = C[0] + f * (C[1] + f * (C[2] + f * (C[3] + f * (C[4] + f * C[5]))));
        let n = t.to_bits().wrapping_sub(SHIFTER.to_bits());
        *x = p * f32::from_bits(n.wrapping_add(127) << 23);
    }
    v
}

/// Bilinear sample of `map` at pixel coordinates (centres at integers), clamped to the edges.
fn sample(map: &DepthMap, x: f64, y: f64) -> f64 {
    let (w, h) = (map.width as usize, map.height as usize);
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |xx: usize, yy: usize| f64::from(map.data[yy * w + xx]);
    (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x1, y0))
        + fy * ((1.0 - fx) * at(x0, y1) + fx * at(x1, y1))
}

fn global(relative: &DepthMap, points: &[MapPoint]) -> Result<MetricDepth, PointsError> {
    let (mut sp, mut st, mut spp, mut spt) = (0.0, 0.0, 0.0, 0.0);
    let n = points.len() as f64;
    let mut dmax: f64 = 0.0;
    for q in points {
        let p = sample(relative, q.x, q.y);
        let t = 1.0 / q.depth;
        sp += p;
        st += t;
        spp += p * p;
        spt += p * t;
        dmax = dmax.max(q.depth);
    }
    let det = n * spp - sp * sp;
    if det.abs() <= 1e-12 * n * n || !det.is_finite() {
        return Err(PointsError::TooFew(
            "points_method global: the relative map is constant over the points, so no \
             scale can be fitted"
                .into(),
        ));
    }
    let s = (n * spt - sp * st) / det;
    let t = (st - s * sp) / n;
    let floor = 1.0 / (GLOBAL_CAP_FACTOR * dmax);
    let map = relative
        .data
        .iter()
        .map(|&p| (1.0 / (s * f64::from(p) + t).max(floor)) as f32);
    Ok(MetricDepth {
        map: to_map(relative.width as usize, relative.height as usize, map),
        used: points.len(),
        rejected: 0,
        prior_weight: 0.0,
    })
}

/// The 1-ring (direct Delaunay neighbours) of each of the `n` vertices.
fn one_ring(tri: &Tri, n: usize) -> Vec<Vec<usize>> {
    (0..n)
        .map(|i| {
            let v = tri.vertex(spade::handles::FixedVertexHandle::from_index(i));
            v.out_edges().map(|e| e.to().fix().index()).collect()
        })
        .collect()
}

/// Neighbour lists of every vertex: its 1-ring, and its 1- and 2-ring together.
fn rings(tri: &Tri, n: usize) -> (Vec<Vec<usize>>, Vec<Vec<usize>>) {
    let one = one_ring(tri, n);
    let two = (0..n)
        .map(|i| {
            let mut r: Vec<usize> = one[i].clone();
            for &j in &one[i] {
                r.extend(one[j].iter().copied().filter(|&k| k != i));
            }
            r.sort_unstable();
            r.dedup();
            r
        })
        .collect();
    (one, two)
}

/// Weighted least-squares plane `v ≈ c0 + c1·dx + c2·dy` around (0, 0) with `ridge` added to
/// the slopes' normal equations; None when singular. Coordinates are in the neighbourhood scale.
fn plane_fit(dx: &[f64], dy: &[f64], v: &[f64], wt: &[f64], ridge: f64) -> Option<[f64; 3]> {
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    let mut sw = 0.0;
    for (((&x, &y), &val), &wi) in dx.iter().zip(dy).zip(v).zip(wt) {
        let row = [1.0, x, y];
        for (ar, (br, &rr)) in a.iter_mut().zip(b.iter_mut().zip(&row)) {
            for (acell, &rc) in ar.iter_mut().zip(&row) {
                *acell += wi * rr * rc;
            }
            *br += wi * rr * val;
        }
        sw += wi;
    }
    a[0][0] += 1e-9 * sw;
    a[1][1] += ridge;
    a[2][2] += ridge;
    solve3(a, b)
}

/// The plane's value at (0, 0), or the weighted mean when the fit is singular.
fn plane_at(dx: &[f64], dy: &[f64], v: &[f64], wt: &[f64], ridge: f64) -> f64 {
    plane_fit(dx, dy, v, wt, ridge).map_or_else(
        || {
            let sw: f64 = wt.iter().sum();
            v.iter().zip(wt).map(|(a, b)| a * b).sum::<f64>() / sw.max(1e-300)
        },
        |c| c[0],
    )
}

fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&a);
    if d.abs() <= 1e-300 || !d.is_finite() {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut m = a;
        for (mr, &br) in m.iter_mut().zip(&b) {
            mr[k] = br;
        }
        *o = det(&m) / d;
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(|a, b| a.partial_cmp(b).expect("finite"));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Comparators of a 10-input sorting network (29, depth 9; Waksman's): applied in order, each
/// puts the smaller of its pair first. Checked on every 0/1 input by a test, which proves it
/// sorts every input.
const SORT10: [(usize, usize); 29] = [
    (4, 9),
    (3, 8),
    (2, 7),
    (1, 6),
    (0, 5),
    (1, 4),
    (6, 9),
    (0, 3),
    (5, 8),
    (0, 2),
    (3, 6),
    (7, 9),
    (0, 1),
    (2, 4),
    (5, 7),
    (8, 9),
    (1, 2),
    (4, 6),
    (7, 8),
    (3, 5),
    (2, 5),
    (6, 8),
    (1, 3),
    (4, 7),
    (2, 3),
    (6, 7),
    (3, 4),
    (5, 6),
    (4, 5),
];

/// [`median`] of at most [`NEIGHBOURS`] finite values, by the branch-free network [`SORT10`]
/// over the values padded with +∞: the leave-one-out fits take four medians per point per
/// round, and a comparison sort of ten values was a sixth of the step's time.
#[inline]
fn small_median(v: &[f64]) -> f64 {
    const _: () = assert!(NEIGHBOURS == 10);
    let n = v.len();
    assert!((1..=NEIGHBOURS).contains(&n));
    let mut s = [f64::INFINITY; NEIGHBOURS];
    s[..n].copy_from_slice(v);
    sort10(&mut s);
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

#[inline]
fn sort10<T: PartialOrd + Copy>(s: &mut [T; 10]) {
    for &(a, b) in &SORT10 {
        let (x, y) = (s[a], s[b]);
        (s[a], s[b]) = if y < x { (y, x) } else { (x, y) };
    }
}

/// Leave-one-out prediction of `v[i]` from its nearest kept ring neighbours: a Huber-weighted
/// plane fit. Returns the plane `[value at i, slope x, slope y]` (slopes per neighbourhood
/// scale), None with fewer than 3 neighbours.
fn predict_loo(
    i: usize,
    m: &Merged,
    v: &[f64],
    ring: &[usize],
    keep: &[bool],
    scale: f64,
    nb: &mut Vec<(f64, usize)>,
) -> Option<[f64; 3]> {
    nb.clear();
    nb.extend(ring.iter().filter(|&&j| keep[j]).map(|&j| {
        let (dx, dy) = (m.x[j] - m.x[i], m.y[j] - m.y[i]);
        ((dx * dx + dy * dy).sqrt(), j)
    }));
    if nb.len() < 3 {
        return None;
    }
    // The NEIGHBOURS nearest (in no particular order: the fit does not depend on it).
    let by_distance = |a: &(f64, usize), b: &(f64, usize)| a.0.partial_cmp(&b.0).expect("finite");
    if nb.len() > NEIGHBOURS {
        nb.select_nth_unstable_by(NEIGHBOURS - 1, by_distance);
        nb.truncate(NEIGHBOURS);
    }
    let k = nb.len();
    // Fixed-size buffers: this runs for every point in every round (thousands of calls).
    let mut buf = [[0.0f64; NEIGHBOURS]; 4];
    for (t, &(d, j)) in nb.iter().enumerate() {
        buf[0][t] = (m.x[j] - m.x[i]) / scale;
        buf[1][t] = (m.y[j] - m.y[i]) / scale;
        buf[2][t] = v[j];
        buf[3][t] = 1.0 / (d / scale + LOO_OFFSET).powi(2);
    }
    let [dx, dy, vv, base] = &buf;
    let (dx, dy, vv, base) = (&dx[..k], &dy[..k], &vv[..k], &base[..k]);
    // IRLS with Huber weights, starting from the median (a flat plane).
    let mut c = [small_median(vv), 0.0, 0.0];
    let mut scratch = [0.0f64; NEIGHBOURS];
    let mut wt = [0.0f64; NEIGHBOURS];
    wt[..k].copy_from_slice(base);
    let mut r = [0.0f64; NEIGHBOURS];
    for _ in 0..3 {
        for (t, rt) in r[..k].iter_mut().enumerate() {
            *rt = vv[t] - (c[0] + c[1] * dx[t] + c[2] * dy[t]);
        }
        for (s, &rt) in scratch[..k].iter_mut().zip(&r[..k]) {
            *s = rt.abs();
        }
        let s = 1.4826 * small_median(&scratch[..k]) + 0.02;
        for ((wt_t, &bt), &rt) in wt[..k].iter_mut().zip(base).zip(&r[..k]) {
            *wt_t = bt * (2.0 * s / rt.abs().max(1e-12)).min(1.0);
        }
        let sw: f64 = wt[..k].iter().sum();
        match plane_fit(dx, dy, vv, &wt[..k], LOO_RIDGE * sw) {
            Some(next) => c = next,
            None => break,
        }
    }
    Some(c)
}

/// [`predict_loo`] of every vertex; a vertex with no prediction gets `[NaN, 0, 0]`.
fn loo_planes(
    m: &Merged,
    v: &[f64],
    ring: &[Vec<usize>],
    keep: &[bool],
    scale: f64,
    nb: &mut Vec<(f64, usize)>,
) -> Vec<[f64; 3]> {
    (0..v.len())
        .map(|i| predict_loo(i, m, v, &ring[i], keep, scale, nb).unwrap_or([f64::NAN, 0.0, 0.0]))
        .collect()
}

fn robust(
    relative: &DepthMap,
    guide: &DepthMap,
    points: &[MapPoint],
) -> Result<MetricDepth, PointsError> {
    let (w, h) = (relative.width as usize, relative.height as usize);
    let m = merge(points);
    let n = m.x.len();
    if n < PointsMethod::Robust.min_points() {
        return Err(PointsError::TooFew(format!(
            "points_method robust needs at least 3 points at distinct positions, got {n}"
        )));
    }
    let diag = ((w * w + h * h) as f64).sqrt();
    let scale = SCALE_OF_DIAG * diag;
    let q: Vec<f64> = (0..n)
        .map(|i| -sample(relative, m.x[i], m.y[i]).max(REL_FLOOR).ln())
        .collect();
    let tri = triangulate(&m.x, &m.y)?;
    let (one, ring) = rings(&tri, n);
    let mut nb = Vec::new();
    let all = vec![true; n];

    // The prior weight by leave-one-out over all points (median error: outliers do not vote).
    // The winner's planes are the first rejection round's predictions (all points kept).
    let mut best = (f64::INFINITY, 0.0, None);
    for &b in &PRIOR_WEIGHTS {
        let v: Vec<f64> = (0..n).map(|i| m.ld[i] - b * q[i]).collect();
        let planes = loo_planes(&m, &v, &ring, &all, scale, &mut nb);
        let mut errs: Vec<f64> = (0..n)
            .filter(|&i| planes[i][0].is_finite())
            .map(|i| (v[i] - planes[i][0]).abs())
            .collect();
        if errs.is_empty() {
            break;
        }
        let e = median(&mut errs);
        if e < best.0 - 1e-12 {
            best = (e, b, Some(planes));
        }
    }
    let (b, mut first_planes) = (best.1, best.2);

    // Rejection works on the input points, not the merged vertices: two readings at one
    // pixel that disagree are judged one by one against the neighbours. A vertex's value is
    // the mean of its kept readings.
    let lin: Vec<f64> = points.iter().map(|p| p.depth.ln()).collect();
    let mut keep_in = vec![true; points.len()];
    let vertex_values = |keep_in: &[bool]| -> (Vec<f64>, Vec<bool>) {
        let mut sum = vec![0.0f64; n];
        let mut cnt = vec![0usize; n];
        for (i, &k) in m.of_input.iter().enumerate() {
            if keep_in[i] {
                sum[k] += lin[i];
                cnt[k] += 1;
            }
        }
        let v = (0..n)
            .map(|k| {
                if cnt[k] > 0 {
                    sum[k] / cnt[k] as f64 - b * q[k]
                } else {
                    f64::NAN
                }
            })
            .collect();
        (v, cnt.iter().map(|&c| c > 0).collect())
    };
    let (mut v, mut keep) = vertex_values(&keep_in);

    if n >= REJECT_MIN_POINTS {
        for _ in 0..REJECT_ROUNDS {
            let planes = first_planes
                .take()
                .unwrap_or_else(|| loo_planes(&m, &v, &ring, &keep, scale, &mut nb));
            let own = |i: usize| lin[i] - b * q[m.of_input[i]];
            let resid: Vec<f64> = (0..points.len())
                .map(|i| own(i) - planes[m.of_input[i]][0])
                .collect();
            let mut kept_r: Vec<f64> = (0..points.len())
                .filter(|&i| keep_in[i] && resid[i].is_finite())
                .map(|i| resid[i])
                .collect();
            if kept_r.len() < 3 {
                break;
            }
            let med = median(&mut kept_r);
            let mut dev: Vec<f64> = kept_r.iter().map(|r| (r - med).abs()).collect();
            let tau = (REJECT_SIGMAS * 1.4826 * median(&mut dev)).max(REJECT_FLOOR);
            // Each kept vertex's own residual (NaN when it has no prediction or is out).
            let vres: Vec<f64> = (0..n)
                .map(|k| {
                    if keep[k] {
                        (v[k] - planes[k][0]).abs()
                    } else {
                        f64::NAN
                    }
                })
                .collect();
            let next: Vec<bool> = (0..points.len())
                .map(|i| {
                    let r = resid[i].abs();
                    if !resid[i].is_finite() || r <= tau {
                        return true;
                    }
                    let k = m.of_input[i];
                    // A suspect next to a worse suspect waits: that one may be what pulls
                    // this prediction off, and is judged first.
                    if one[k].iter().any(|&j| vres[j] > tau && vres[j] > r) {
                        return keep_in[i];
                    }
                    // Support: a direct neighbour whose own plane, carried to this point,
                    // agrees within τ (the slope's share held within ±τ, so a far
                    // neighbour's slope cannot manufacture agreement).
                    let vi = own(i);
                    let support = one[k]
                        .iter()
                        .filter(|&&j| {
                            if !keep[j] {
                                return false;
                            }
                            let c = planes[j];
                            let carried = if c[0].is_finite() {
                                ((c[1] * (m.x[k] - m.x[j]) + c[2] * (m.y[k] - m.y[j])) / scale)
                                    .clamp(-tau, tau)
                            } else {
                                0.0
                            };
                            (v[j] + carried - vi).abs() <= tau
                        })
                        .count();
                    support >= REJECT_SUPPORT
                })
                .collect();
            let (nv, nkeep) = vertex_values(&next);
            if nkeep.iter().filter(|&&k| k).count() < PointsMethod::Robust.min_points() {
                break;
            }
            if next == keep_in {
                break;
            }
            keep_in = next;
            v = nv;
            keep = nkeep;
        }
    }

    // Densify the kept residuals.
    let idx: Vec<usize> = (0..n).filter(|&i| keep[i]).collect();
    let kx: Vec<f64> = idx.iter().map(|&i| m.x[i]).collect();
    let ky: Vec<f64> = idx.iter().map(|&i| m.y[i]).collect();
    let kv: Vec<f64> = idx.iter().map(|&i| v[i]).collect();
    let ktri = triangulate(&kx, &ky)?;
    let mut field = vec![0.0f64; w * h];
    let mut filled = vec![false; w * h];
    rasterize(&ktri, &kv, w, h, &mut field, &mut filled);
    extrapolate(&ktri, &kx, &ky, &kv, w, h, scale, &mut field, &filled);

    // ℓ = v + b·q with q = −ln max(p, REL_FLOOR); with b = 0 (the usual choice on FLSea)
    // that is v itself, and the logarithm of every pixel is skipped.
    let log_map = DepthMap::new(
        w as u32,
        h as u32,
        if b == 0.0 {
            field.iter().map(|&f| f as f32).collect()
        } else {
            field
                .iter()
                .zip(&relative.data)
                .map(|(&f, &p)| (f - b * f64::from(p).max(REL_FLOOR).ln()) as f32)
                .collect()
        },
    );
    let log_map = fast_guided_filter(
        guide,
        &log_map,
        GuidedParams {
            radius: EDGE_RADIUS,
            eps: EDGE_EPS,
        },
        EDGE_SUBSAMPLE,
    )
    .map_err(|e| PointsError::BadParameter(e.to_string()))?;
    let rejected = keep_in.iter().filter(|&&k| !k).count();
    Ok(MetricDepth {
        map: DepthMap::new(w as u32, h as u32, exp_all(log_map.data)),
        used: points.len() - rejected,
        rejected,
        prior_weight: b,
    })
}

/// Outside the hull: plane fits of the [`EXTRAP_K`] nearest points on a coarse grid,
/// bilinearly interpolated to the unfilled pixels.
#[allow(clippy::too_many_arguments)]
fn extrapolate(
    tri: &Tri,
    xs: &[f64],
    ys: &[f64],
    vs: &[f64],
    w: usize,
    h: usize,
    scale: f64,
    field: &mut [f64],
    filled: &[bool],
) {
    let step = EXTRAP_STEP;
    let (gw, gh) = ((w - 1).div_ceil(step) + 1, (h - 1).div_ceil(step) + 1);
    // Which step×step blocks hold an unfilled pixel; a block needs its four corners.
    let (bw, bh) = (w.div_ceil(step), h.div_ceil(step));
    let mut open = vec![false; bw * bh];
    for (y, row) in filled.chunks_exact(w).enumerate() {
        let blocks = &mut open[(y / step) * bw..(y / step + 1) * bw];
        for (b, part) in blocks.iter_mut().zip(row.chunks(step)) {
            *b |= !part.iter().all(|&f| f);
        }
    }
    if !open.contains(&true) {
        return;
    }
    let mut need = vec![false; gw * gh];
    for cy in 0..bh {
        for cx in 0..bw {
            if open[cy * bw + cx] {
                for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    need[(cy + oy).min(gh - 1) * gw + (cx + ox).min(gw - 1)] = true;
                }
            }
        }
    }
    let n = xs.len();
    let one = one_ring(tri, n);
    let mut grid = vec![0.0f64; gw * gh];
    let mut seen = vec![usize::MAX; n];
    let mut cand: Vec<usize> = Vec::new();
    let mut by_d: Vec<(f64, usize)> = Vec::new();
    let offset = EXTRAP_OFFSET * scale;
    for gy in 0..gh {
        for gx in 0..gw {
            let gi = gy * gw + gx;
            if !need[gi] {
                continue;
            }
            let (px, py) = ((gx * step) as f64, (gy * step) as f64);
            let start = tri
                .nearest_neighbor(Point2::new(px, py))
                .expect("a vertex")
                .fix()
                .index();
            // Breadth-first over the triangulation until enough candidates (3 rings at most).
            cand.clear();
            cand.push(start);
            seen[start] = gi;
            let mut frontier = 0;
            for _ in 0..3 {
                let end = cand.len();
                for c in frontier..end {
                    for &j in &one[cand[c]] {
                        if seen[j] != gi {
                            seen[j] = gi;
                            cand.push(j);
                        }
                    }
                }
                frontier = end;
                if cand.len() >= 2 * EXTRAP_K {
                    break;
                }
            }
            // The EXTRAP_K nearest, in order of distance (ties by index, so the fit's
            // summation order is fixed).
            by_d.clear();
            by_d.extend(
                cand.iter()
                    .map(|&j| (((xs[j] - px).powi(2) + (ys[j] - py).powi(2)).sqrt(), j)),
            );
            let by_dist =
                |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
            let k = by_d.len().min(EXTRAP_K);
            if by_d.len() > k {
                by_d.select_nth_unstable_by(k - 1, by_dist);
            }
            let near = &mut by_d[..k];
            near.sort_unstable_by(by_dist);
            let (mut dx, mut dy, mut vv, mut wt) = (
                [0.0; EXTRAP_K],
                [0.0; EXTRAP_K],
                [0.0; EXTRAP_K],
                [0.0; EXTRAP_K],
            );
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for (t, &(d, j)) in near.iter().enumerate() {
                dx[t] = (xs[j] - px) / scale;
                dy[t] = (ys[j] - py) / scale;
                vv[t] = vs[j];
                wt[t] = 1.0 / ((d + offset) / scale).powi(2);
                lo = lo.min(vs[j]);
                hi = hi.max(vs[j]);
            }
            grid[gi] = plane_at(&dx[..k], &dy[..k], &vv[..k], &wt[..k], EXTRAP_RIDGE)
                .clamp(lo - EXTRAP_MARGIN, hi + EXTRAP_MARGIN);
        }
    }
    // Bilinear between the four corners of each block, written where unfilled; blocks with
    // no unfilled pixel are skipped whole.
    for y in 0..h {
        let cy = y / step;
        let fy = (y - cy * step) as f64 / step as f64;
        let cy1 = (cy + 1).min(gh - 1);
        let row = y * w;
        for cx in 0..bw {
            if !open[cy * bw + cx] {
                continue;
            }
            let cx1 = (cx + 1).min(gw - 1);
            let g = |a: usize, b: usize| grid[b * gw + a];
            let (g00, g10, g01, g11) = (g(cx, cy), g(cx1, cy), g(cx, cy1), g(cx1, cy1));
            for x in cx * step..((cx + 1) * step).min(w) {
                let i = row + x;
                let fx = (x - cx * step) as f64 / step as f64;
                let v =
                    (1.0 - fy) * ((1.0 - fx) * g00 + fx * g10) + fy * ((1.0 - fx) * g01 + fx * g11);
                if !filled[i] {
                    field[i] = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_all_is_exp_within_its_bound() {
        let xs: Vec<f32> = (-2000..=2000).map(|i| i as f32 / 200.0).collect();
        let got = exp_all(xs.clone());
        for (&x, &e) in xs.iter().zip(&got) {
            let want = f64::from(x).exp();
            assert!(
                (f64::from(e) / want - 1.0).abs() < 1e-6,
                "{x}: {e} vs {want}"
            );
        }
        assert!(exp_all(vec![-1000.0])[0] > 0.0 && exp_all(vec![1000.0])[0].is_finite());
    }

    /// A comparator network sorts every input iff it sorts every 0/1 input (the 0-1
    /// principle): all 1024 of them.
    #[test]
    fn sort10_is_a_sorting_network() {
        for bits in 0u32..1024 {
            let mut s: [u8; 10] = std::array::from_fn(|k| ((bits >> k) & 1) as u8);
            sort10(&mut s);
            assert!(s.windows(2).all(|p| p[0] <= p[1]), "{bits:010b}: {s:?}");
        }
    }

    #[test]
    fn small_median_is_the_median_of_every_length() {
        let vals = [3.5, -1.0, 7.25, 0.0, 2.0, 2.0, 9.0, -4.5, 1.5, 6.0];
        for n in 1..=10 {
            let mut v = vals[..n].to_vec();
            assert_eq!(small_median(&v), median(&mut v), "{n}");
        }
    }

    /// The rasteriser as first written: every pixel of each triangle's bounding box tested.
    fn rasterize_box(tri: &Tri, values: &[f64], w: usize, h: usize) -> (Vec<f64>, Vec<bool>) {
        let (mut out, mut filled) = (vec![0.0; w * h], vec![false; w * h]);
        for face in tri.inner_faces() {
            let [a, b, c] = face.vertices();
            let (pa, pb, pc) = (a.position(), b.position(), c.position());
            let v = [a, b, c].map(|v| values[v.fix().index()]);
            let area = (pb.x - pa.x) * (pc.y - pa.y) - (pc.x - pa.x) * (pb.y - pa.y);
            if area.abs() < 1e-12 {
                continue;
            }
            let eps = -1e-9 * area.abs();
            for y in 0..h {
                for x in 0..w {
                    let (fx, fy) = (x as f64, y as f64);
                    let wb = (fx - pa.x) * (pc.y - pa.y) - (pc.x - pa.x) * (fy - pa.y);
                    let wc = (pb.x - pa.x) * (fy - pa.y) - (fx - pa.x) * (pb.y - pa.y);
                    let wa = area - wb - wc;
                    let i = y * w + x;
                    if inside(area, eps, [wa, wb, wc]) && !filled[i] {
                        out[i] = (wa * v[0] + wb * v[1] + wc * v[2]) / area;
                        filled[i] = true;
                    }
                }
            }
        }
        (out, filled)
    }

    /// Scanline intervals fill exactly the pixels the full test does (values to rounding), on random
    /// points, on points at pixel centres (edges through pixels) and on a thin sliver.
    #[test]
    fn rasterize_matches_the_bounding_box_test() {
        let (w, h) = (61usize, 47usize);
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut sets: Vec<Vec<(f64, f64)>> = Vec::new();
        for _ in 0..4 {
            sets.push(
                (0..40)
                    .map(|_| (next() * 70.0 - 5.0, next() * 55.0 - 4.0))
                    .collect(),
            );
        }
        sets.push(
            (0..30)
                .map(|_| ((next() * 60.0).round(), (next() * 46.0).round()))
                .collect(),
        );
        sets.push(vec![(0.0, 0.0), (60.0, 0.5), (30.0, 0.2), (10.0, 46.0)]);
        for pts in sets {
            let (xs, ys): (Vec<f64>, Vec<f64>) = pts.iter().copied().unzip();
            let Ok(tri) = triangulate(&xs, &ys) else {
                continue;
            };
            let values: Vec<f64> = (0..xs.len()).map(|i| i as f64 * 0.37 + 1.0).collect();
            let (mut out, mut filled) = (vec![0.0; w * h], vec![false; w * h]);
            rasterize(&tri, &values, w, h, &mut out, &mut filled);
            let (want_out, want_filled) = rasterize_box(&tri, &values, w, h);
            assert_eq!(filled, want_filled);
            // The weights are stepped along rows rather than recomputed: values agree to
            // rounding.
            for (a, b) in out.iter().zip(&want_out) {
                assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
            }
        }
    }
}
