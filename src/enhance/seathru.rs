//! Method `seathru`: depth-aware colour restoration (SPEC §8) after Akkaynak & Treibitz,
//! "Sea-thru: A Method For Removing Water From Underwater Images" (CVPR 2019). Pure functions
//! over an 8-bit RGB frame and a metric range map of the same size (metres, larger = farther).
//!
//! The revised formation model, per channel `c`, on linear values:
//! `I_c = J_c·exp(−β_c^D(z)·z) + B_c^∞·(1 − exp(−β_c^B·z))`.
//!
//! [`fit`] estimates a [`SeathruModel`] (a plain value) and [`apply`] inverts it on a frame;
//! a video stream fits once and applies the same model to later frames ([`restore`] does
//! both on one frame). Steps:
//!
//! 1. **Linearise**: undo the sRGB transfer (a 256-entry table).
//! 2. **Range**: samples that are not finite, ≤ 0 or beyond [`MAX_RANGE`] have no range and
//!    get the largest valid range (SPEC §8). The fit runs on a decimated grid of about
//!    [`FIT_PIXELS`] samples (every `s`-th pixel, no averaging, so the darkest pixels stay as
//!    dark as they are).
//! 3. **Backscatter**: [`BINS`] equal range bins between the 0.1st and 99.9th percentile of the
//!    valid range; in each, the darkest [`DARK_FRACTION`] of the samples by `R+G+B`. Per
//!    channel the curve `B^∞(1 − e^{−β^B z}) + J′e^{−β^{D′} z}` is fitted to those points
//!    with box bounds (`B^∞, J′ ∈ [0, 1]`, `β^B, β^{D′} ∈ [0, 5]`/m, Sea-thru's own). *Why
//!    this fit*: the curve is linear in `B^∞` and `J′` once the two rates are fixed, so the
//!    fit is a variable projection: for every pair of rates on a log grid the two linear
//!    parameters are the exact box-constrained least-squares solution (KKT enumeration of a
//!    2×2 problem), the best pair is then refined on a finer local grid. No starting point,
//!    no random restarts (what the public Python implementations need `curve_fit` restarts
//!    for), a global optimum on the grid, and a few milliseconds. Robustness: three rounds of
//!    iteratively reweighted least squares with soft-L1 weights `1/sqrt(1 + (r/δ)²)`,
//!    `δ = 1.4826·MAD` of the residuals, so a dark object that is not backscatter (a shadow,
//!    a black fish) loses its pull. Only the backscatter term is subtracted:
//!    `D_c = max(I_c − B_c(z), 0)`.
//! 4. **Illuminant / attenuation**: the local space-average colour of `D` among neighbours at
//!    similar range. Because the recovery uses `β^D` as a function of range only (SPEC §8,
//!    and Sea-thru's own refined `β^D(z)`), the neighbourhood is every sample in the same
//!    range slab: the limit of Sea-thru's iterative averaging over ε-connected regions of
//!    similar range, without its iterations. [`SLABS`] slabs; per slab the Minkowski mean of
//!    `D_c` with `p` = [`SLAB_P`] (the space-average colour up to Sea-thru's geometry factor
//!    `f`, which the white balance absorbs). `ln Ê_c(z) = k_c − β_c^D(z)·z` is then fitted
//!    in two parts ([`Attenuation`]): a common curve `a·e^{bz} + c·e^{dz}` (`a, c ≥ 0`,
//!    `−1/z_far ≤ b, d ≤ 0`, so attenuation never decreases with range) to the slabs' mean
//!    log brightness, by variable projection (`k, a, c` linear for fixed `b, d`); and per
//!    channel a constant chromatic `β` (bounded by [`MAX_CHROMA_BETA`]) to the slabs' log
//!    chromaticity. Both fits are weighted by the slab's sample count and reweighted as above,
//!    so a slab dominated by one coloured object does not bend them. `k_c` is a constant per
//!    channel, so the white balance takes it over. `J_c = D_c·exp(β_c^D(z)·z)`, with `z`
//!    clamped to the fitted span (an exponential is not extrapolated) and the gain relative
//!    to the span's least to [`MAX_EXPONENT`].
//! 5. **White balance and exposure** on `J`: shades of grey (Finlayson & Trezzi 2004, the
//!    Minkowski mean with `p` = [`WB_P`]) over the samples that have range, then one gain
//!    that puts the 99.5th percentile of the brightest channel at 1.
//!
//! The two exponents were chosen on synthetic frames (`tools/seathru_synthetic.py`: voted
//! reference scenes with grey boards and a chart, rendered at six FLSea range maps through
//! four Jerlov water types) among `SLAB_P` ∈ {1, 4, 8, 16} × `WB_P` ∈ {1, 4, 8, 16} by the
//! mean board error, then confirmed on the other six range maps (docs/enhancement.md).
//! 6. **sRGB** written back (a 16384-entry table, ≤ ½ level of error).
//!
//! [`apply`] is a per-pixel pass over tables indexed by range ([`APPLY_TABLE`] entries):
//! `out_c = srgb(clamp((lin(I_c) − B_c(z))·G_c(z), 0, 1))` with
//! `G_c(z) = gain_c·exp(β_c^D(z)·z)`.
//!
//! Degenerate input never reaches a NaN: fewer than [`MIN_VALID_FRACTION`] of the pixels with
//! range, or a span of range under [`MIN_SPAN`], gives a constant backscatter (the mean of the
//! frame's darkest samples) and no range-dependent attenuation (a global white balance only);
//! too few dark samples gives the constant backscatter; too few populated slabs gives no
//! attenuation. Each such case is named in [`SeathruModel::fallback`].

use crate::depth::DepthMap;
use crate::eval::quality::srgb_table;
use image::RgbImage;
use std::sync::OnceLock;

/// Samples the fit works on (decimated grid).
pub const FIT_PIXELS: usize = 160_000;
/// Range bins of the backscatter search (Sea-thru's 10).
pub const BINS: usize = 10;
/// Darkest fraction of each bin taken as backscatter points (Sea-thru's 1 %).
pub const DARK_FRACTION: f32 = 0.01;
/// Range slabs of the space-average colour.
pub const SLABS: usize = 24;
/// Ranges beyond this (metres) count as "no range".
pub const MAX_RANGE: f32 = 1000.0;
/// Below this fraction of pixels with range the fit falls back (SPEC §8: < 1 %).
pub const MIN_VALID_FRACTION: f32 = 0.01;
/// Smallest span of range (metres) that separates backscatter from attenuation.
pub const MIN_SPAN: f32 = 0.25;
/// Largest `β^D(z)·z` above its least value over the span: a gain of at most e^3.5 ≈ 33
/// on the direct signal relative to the nearest range. An 8-bit frame holds about 5 bits of
/// a channel that water has dimmed 33-fold; more gain than that only amplifies noise.
pub const MAX_EXPONENT: f32 = 3.5;
/// Minkowski exponent of the white balance (1 = grey world, ∞ = white patch).
pub const WB_P: f64 = 8.0;
/// Minkowski exponent of each slab's space-average colour (1 = Sea-thru's plain mean).
pub const SLAB_P: f64 = 16.0;
/// Percentile of the brightest channel that the exposure puts at 1.
pub const EXPOSURE_PERCENTILE: f64 = 0.995;
/// Entries of the range tables of [`apply`].
pub const APPLY_TABLE: usize = 4096;

/// Why a simpler model was used (none when the full model was fitted).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fallback {
    /// Fewer than 1 % of the pixels have a range: constant backscatter, global white balance.
    FewValidRange,
    /// The range is (nearly) flat: constant backscatter, global white balance.
    FlatRange,
    /// Too few dark samples across the range bins: constant backscatter.
    FewDarkPixels,
    /// Too few populated range slabs for the attenuation curve: global white balance.
    FewSlabs,
}

impl Fallback {
    pub fn describe(self) -> &'static str {
        match self {
            Fallback::FewValidRange => "fewer than 1% of the pixels have a range",
            Fallback::FlatRange => {
                "the range span is too small to separate backscatter from attenuation"
            }
            Fallback::FewDarkPixels => "too few dark pixels across the range bins",
            Fallback::FewSlabs => "too few populated range slabs for the attenuation curve",
        }
    }
}

/// Backscatter of one channel: `B^∞(1 − e^{−β^B z}) + J′e^{−β^{D′} z}` (only the first term is
/// backscatter; `J′` absorbs the direct signal left in the darkest pixels).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ChannelBackscatter {
    pub b_inf: f32,
    pub beta_b: f32,
    pub j_prime: f32,
    pub beta_d_prime: f32,
}

/// The backscatter model, per channel R, G, B.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind", content = "channels")]
pub enum Backscatter {
    Fitted([ChannelBackscatter; 3]),
    /// The same backscatter at every range (a fallback).
    Constant([f32; 3]),
}

impl Backscatter {
    /// Backscatter of channel `c` at range `z`.
    pub fn at(&self, c: usize, z: f32) -> f32 {
        match self {
            Backscatter::Fitted(ch) => ch[c].b_inf * (1.0 - (-ch[c].beta_b * z).exp()),
            Backscatter::Constant(b) => b[c],
        }
    }
}

/// `β^D(z) = a·e^{bz} + c·e^{dz}` of one channel, per metre.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BetaCurve {
    pub a: f32,
    pub b: f32,
    pub c: f32,
    pub d: f32,
}

impl BetaCurve {
    pub fn at(&self, z: f32) -> f32 {
        self.a * (self.b * z).exp() + self.c * (self.d * z).exp()
    }
}

/// The attenuation of the direct signal: `β_c^D(z) = common(z) + chroma_c(z)`.
///
/// The common (achromatic) curve is fitted to the slabs' mean log brightness with rates
/// `b, d ≥ −1/z_far`, so `common(z)·z` never decreases over the span (attenuation only
/// accumulates with range; a near slab of dark rock cannot ask for *less* light at short range
/// than at long). The chromatic curves are fitted to the slabs' log chromaticity (each
/// channel's log mean minus the mean over channels), where scene content weighs far less than
/// in brightness, and may take either sign (blue attenuates less than the average channel).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Attenuation {
    Curve {
        common: BetaCurve,
        chroma: [BetaCurve; 3],
    },
    /// No range-dependent attenuation (a fallback): the white balance alone.
    Uniform,
}

impl Attenuation {
    /// `β_c^D(z)` per metre (0 when uniform).
    pub fn beta_d(&self, c: usize, z: f32) -> f32 {
        match self {
            Attenuation::Curve { common, chroma } => common.at(z) + chroma[c].at(z),
            Attenuation::Uniform => 0.0,
        }
    }
}

/// A fitted restoration: apply it to this frame or later ones of the same scene.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SeathruModel {
    pub backscatter: Backscatter,
    pub attenuation: Attenuation,
    /// White balance × exposure, per channel, on the recovered linear `J`.
    pub gains: [f32; 3],
    /// The span of range the fit saw (metres); attenuation is evaluated inside it.
    pub range: [f32; 2],
    /// Fraction of the fitted frame's pixels that had a range.
    pub valid_fraction: f32,
    /// Backscatter points used, after the darkest-pixel search.
    pub dark_points: usize,
    /// Why a simpler model was taken, if one was.
    pub fallback: Option<Fallback>,
    /// Per channel, the least `β^D(z)·z` over the span: gains are taken relative to it.
    pub exponent_floor: [f32; 3],
}

impl SeathruModel {
    /// `β^D` of each channel at the two ends of the fitted span: `[[min, max]; 3]`.
    pub fn beta_d_range(&self) -> [[f32; 2]; 3] {
        std::array::from_fn(|c| {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for z in span_points(self.range) {
                let b = self.attenuation.beta_d(c, z);
                lo = lo.min(b);
                hi = hi.max(b);
            }
            [lo, hi]
        })
    }

    /// A compact summary (what `X-Restore-Fit` carries): every fitted number, rounded.
    pub fn summary(&self) -> FitSummary {
        let r4 = |v: f32| (f64::from(v) * 1e4).round() / 1e4;
        let (b_inf, beta_b, j_prime, beta_d_prime) = match &self.backscatter {
            Backscatter::Fitted(ch) => (
                ch.map(|c| r4(c.b_inf)),
                Some(ch.map(|c| r4(c.beta_b))),
                Some(ch.map(|c| r4(c.j_prime))),
                Some(ch.map(|c| r4(c.beta_d_prime))),
            ),
            Backscatter::Constant(b) => (b.map(r4), None, None, None),
        };
        FitSummary {
            b_inf,
            beta_b,
            j_prime,
            beta_d_prime,
            beta_d: self.beta_d_range().map(|r| r.map(r4)),
            beta_d_curve: match &self.attenuation {
                Attenuation::Curve { common, chroma } => {
                    let q = |k: &BetaCurve| [r4(k.a), r4(k.b), r4(k.c), r4(k.d)];
                    Some(BetaSummary {
                        common: q(common),
                        chroma: chroma.map(|k| q(&k)),
                    })
                }
                Attenuation::Uniform => None,
            },
            gains: self.gains.map(r4),
            range: self.range.map(r4),
            valid_fraction: r4(self.valid_fraction),
            fallback: self.fallback,
        }
    }
}

/// What [`SeathruModel::summary`] reports (serialised as the `X-Restore-Fit` JSON).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FitSummary {
    /// `B^∞` per channel (with a constant-backscatter fallback: that constant).
    pub b_inf: [f64; 3],
    pub beta_b: Option<[f64; 3]>,
    pub j_prime: Option<[f64; 3]>,
    pub beta_d_prime: Option<[f64; 3]>,
    /// `β^D(z)` over the fitted span, `[min, max]` per channel (zeros when uniform).
    pub beta_d: [[f64; 2]; 3],
    /// The `β^D(z)` curves (none when uniform).
    pub beta_d_curve: Option<BetaSummary>,
    pub gains: [f64; 3],
    /// The range span of the fit, metres.
    pub range: [f64; 2],
    pub valid_fraction: f64,
    pub fallback: Option<Fallback>,
}

/// `[a, b, c, d]` of each `a·e^{bz} + c·e^{dz}` of [`Attenuation::Curve`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BetaSummary {
    pub common: [f64; 4],
    pub chroma: [[f64; 4]; 3],
}

/// 33 ranges evenly across a span.
fn span_points(range: [f32; 2]) -> impl Iterator<Item = f32> {
    (0..=32).map(move |i| range[0] + (range[1] - range[0]) * i as f32 / 32.0)
}

/// Input the method cannot work on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SeathruError {
    #[error("the range map is {range_w}×{range_h} but the image is {image_w}×{image_h}")]
    SizeMismatch {
        image_w: u32,
        image_h: u32,
        range_w: u32,
        range_h: u32,
    },
}

impl From<SeathruError> for crate::error::Error {
    fn from(e: SeathruError) -> Self {
        crate::error::Error::new(crate::ErrorKind::Unprocessable, e.to_string())
    }
}

/// Fit on `img` with its `range`, then apply: the restored frame and its model.
pub fn restore(img: &RgbImage, range: &DepthMap) -> Result<(RgbImage, SeathruModel), SeathruError> {
    let model = fit(img, range)?;
    let out = apply(&model, img, range)?;
    Ok((out, model))
}

fn check_size(img: &RgbImage, range: &DepthMap) -> Result<(), SeathruError> {
    if (img.width(), img.height()) != (range.width, range.height) {
        return Err(SeathruError::SizeMismatch {
            image_w: img.width(),
            image_h: img.height(),
            range_w: range.width,
            range_h: range.height,
        });
    }
    Ok(())
}

pub(crate) fn has_range(z: f32) -> bool {
    z > 0.0 && z <= MAX_RANGE
}

/// Largest valid range of a map and the fraction of pixels that have one.
fn range_stats(range: &DepthMap) -> (f32, f32) {
    let (mut max, mut n) = (0.0f32, 0usize);
    for &z in &range.data {
        if has_range(z) {
            n += 1;
            max = max.max(z);
        }
    }
    (max, n as f32 / range.data.len().max(1) as f32)
}

/// One decimated sample: linear RGB and range (`None`: no range).
struct Samples {
    rgb: Vec<[f32; 3]>,
    z: Vec<f32>,
    valid: Vec<bool>,
}

fn samples(img: &RgbImage, range: &DepthMap, fill: f32) -> Samples {
    let lin = linear_table();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let stride = ((w * h) as f64 / FIT_PIXELS as f64).sqrt().ceil().max(1.0) as usize;
    let raw = img.as_raw();
    let n = w.div_ceil(stride) * h.div_ceil(stride);
    let mut s = Samples {
        rgb: Vec::with_capacity(n),
        z: Vec::with_capacity(n),
        valid: Vec::with_capacity(n),
    };
    for y in (0..h).step_by(stride) {
        for x in (0..w).step_by(stride) {
            let i = y * w + x;
            let p = &raw[3 * i..3 * i + 3];
            s.rgb
                .push([lin[p[0] as usize], lin[p[1] as usize], lin[p[2] as usize]]);
            let z = range.data[i];
            let ok = has_range(z);
            s.z.push(if ok { z } else { fill });
            s.valid.push(ok);
        }
    }
    s
}

/// `q`-quantile of `v` (reorders it); 0 for an empty slice.
pub(crate) fn quantile(v: &mut [f32], q: f64) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

/// Estimate the restoration of `img` seen at `range` (metres, same size).
pub fn fit(img: &RgbImage, range: &DepthMap) -> Result<SeathruModel, SeathruError> {
    check_size(img, range)?;
    let (zmax, valid_fraction) = range_stats(range);
    let s = samples(img, range, zmax);
    let mut valid_z: Vec<f32> =
        s.z.iter()
            .zip(&s.valid)
            .filter(|(_, v)| **v)
            .map(|(z, _)| *z)
            .collect();
    let z_lo = quantile(&mut valid_z, 0.001);
    let z_hi = quantile(&mut valid_z, 0.999);

    let mut fallback = None;
    if valid_fraction < MIN_VALID_FRACTION || valid_z.is_empty() {
        fallback = Some(Fallback::FewValidRange);
    } else if z_hi - z_lo < MIN_SPAN {
        fallback = Some(Fallback::FlatRange);
    }

    let (backscatter, dark_points) = match fallback {
        Some(_) => (constant_backscatter(&s), 0),
        None => {
            let dark = dark_points(&s, z_lo, z_hi);
            let bins_hit = dark.iter().filter(|b| !b.is_empty()).count();
            let total: usize = dark.iter().map(Vec::len).sum();
            if bins_hit < 3 || total < 12 {
                fallback = Some(Fallback::FewDarkPixels);
                (constant_backscatter(&s), total)
            } else {
                let pts: Vec<usize> = dark.into_iter().flatten().collect();
                let ch = std::array::from_fn(|c| {
                    let z: Vec<f64> = pts.iter().map(|&i| f64::from(s.z[i])).collect();
                    let y: Vec<f64> = pts.iter().map(|&i| f64::from(s.rgb[i][c])).collect();
                    fit_backscatter(&z, &y)
                });
                (Backscatter::Fitted(ch), total)
            }
        }
    };

    // The direct signal on the samples.
    let table = RangeTable::new(zmax.max(z_hi));
    let back = table.backscatter(&backscatter);
    let direct: Vec<[f32; 3]> = s
        .rgb
        .iter()
        .zip(&s.z)
        .map(|(p, &z)| {
            let b = &back[table.index(z)];
            std::array::from_fn(|c| (p[c] - b[c]).max(0.0))
        })
        .collect();

    let attenuation = match fallback {
        Some(Fallback::FewValidRange | Fallback::FlatRange) => Attenuation::Uniform,
        _ => match fit_attenuation(&direct, &s, z_lo, z_hi) {
            Some(a) => a,
            None => {
                fallback = fallback.or(Some(Fallback::FewSlabs));
                Attenuation::Uniform
            }
        },
    };
    let range_span = if valid_z.is_empty() {
        [0.0, 0.0]
    } else {
        [z_lo, z_hi.max(z_lo)]
    };
    let mut model = SeathruModel {
        backscatter,
        attenuation,
        gains: [1.0; 3],
        range: range_span,
        valid_fraction,
        dark_points,
        fallback,
        exponent_floor: [0.0; 3],
    };
    model.exponent_floor = std::array::from_fn(|c| {
        span_points(model.range)
            .map(|z| model.attenuation.beta_d(c, z) * z)
            .fold(f32::INFINITY, f32::min)
    });
    if model.exponent_floor.iter().any(|v| !v.is_finite()) {
        model.exponent_floor = [0.0; 3];
    }
    let gain = table.direct_gains(&model);
    model.gains = white_balance(&direct, &s, |z| &gain[table.index(z)]);
    Ok(model)
}

/// Indices of the darkest samples (by `R+G+B`) of each range bin.
fn dark_points(s: &Samples, z_lo: f32, z_hi: f32) -> Vec<Vec<usize>> {
    let mut bins: Vec<Vec<usize>> = vec![Vec::new(); BINS];
    let span = (z_hi - z_lo).max(f32::MIN_POSITIVE);
    for (i, (&z, &ok)) in s.z.iter().zip(&s.valid).enumerate() {
        if !ok || z < z_lo || z > z_hi {
            continue;
        }
        let b = (((z - z_lo) / span * BINS as f32) as usize).min(BINS - 1);
        bins[b].push(i);
    }
    for bin in &mut bins {
        let k = (bin.len() as f32 * DARK_FRACTION).floor() as usize;
        if k == 0 {
            bin.clear();
            continue;
        }
        let sum = |i: &usize| s.rgb[*i].iter().sum::<f32>();
        bin.select_nth_unstable_by(k - 1, |a, b| sum(a).total_cmp(&sum(b)));
        bin.truncate(k);
        // At most MAX_BIN_POINTS of them, evenly through the selection: the fit's cost is
        // linear in its points, and a bin's darkest 1 % are a sample of one curve value.
        if bin.len() > MAX_BIN_POINTS {
            let step = bin.len() as f64 / MAX_BIN_POINTS as f64;
            let picked: Vec<usize> = (0..MAX_BIN_POINTS)
                .map(|i| bin[(i as f64 * step) as usize])
                .collect();
            *bin = picked;
        }
    }
    bins
}

/// Most backscatter points kept per range bin.
const MAX_BIN_POINTS: usize = 400;

/// The fallback backscatter: per channel, the mean of the darkest 1 % of all samples.
fn constant_backscatter(s: &Samples) -> Backscatter {
    let mut idx: Vec<usize> = (0..s.rgb.len()).collect();
    let k = ((idx.len() as f32 * DARK_FRACTION).ceil() as usize).clamp(1, idx.len().max(1));
    if idx.is_empty() {
        return Backscatter::Constant([0.0; 3]);
    }
    let sum = |i: &usize| s.rgb[*i].iter().sum::<f32>();
    idx.select_nth_unstable_by(k - 1, |a, b| sum(a).total_cmp(&sum(b)));
    let mut b = [0.0f64; 3];
    for &i in &idx[..k] {
        for (c, v) in b.iter_mut().enumerate() {
            *v += f64::from(s.rgb[i][c]);
        }
    }
    Backscatter::Constant(b.map(|v| (v / k as f64) as f32))
}

/// Exact minimiser of `‖A θ − y‖²` (weighted) over the box `lo ≤ θ ≤ hi`, given the normal
/// equations `G = AᵀWA`, `g = AᵀWy` and `yᵀWy`, for `M ≤ 3` unknowns: every assignment of
/// each unknown to free / at lower / at upper bound is solved and the feasible one of least
/// loss wins (the problem is convex, so that is its global minimum).
fn box_ls<const M: usize>(
    gram: &[[f64; M]; M],
    g: &[f64; M],
    yy: f64,
    lo: &[f64; M],
    hi: &[f64; M],
) -> Option<([f64; M], f64)> {
    let loss = |t: &[f64; M]| {
        let mut l = yy;
        for i in 0..M {
            l -= 2.0 * t[i] * g[i];
            for j in 0..M {
                l += t[i] * gram[i][j] * t[j];
            }
        }
        l
    };
    let mut best: Option<([f64; M], f64)> = None;
    let combos = 3usize.pow(M as u32);
    for code in 0..combos {
        let mut state = [0u8; M];
        let mut c = code;
        for s in state.iter_mut() {
            *s = (c % 3) as u8;
            c /= 3;
        }
        let mut t = [0.0f64; M];
        let free: Vec<usize> = (0..M).filter(|&i| state[i] == 0).collect();
        for i in 0..M {
            t[i] = match state[i] {
                1 => lo[i],
                2 => hi[i],
                _ => 0.0,
            };
        }
        if !free.is_empty() {
            // Reduced system over the free unknowns.
            let n = free.len();
            let mut a = [[0.0f64; 3]; 3];
            let mut b = [0.0f64; 3];
            for (r, &i) in free.iter().enumerate() {
                b[r] = g[i];
                for j in 0..M {
                    if state[j] != 0 {
                        b[r] -= gram[i][j] * t[j];
                    }
                }
                for (q, &j) in free.iter().enumerate() {
                    a[r][q] = gram[i][j];
                }
                // A touch of ridge keeps nearly collinear columns solvable.
                a[r][r] += 1e-12 * (1.0 + gram[i][i].abs());
            }
            let Some(x) = solve(&a, &b, n) else { continue };
            let mut ok = true;
            for (r, &i) in free.iter().enumerate() {
                if !(x[r] >= lo[i] - 1e-12 && x[r] <= hi[i] + 1e-12) {
                    ok = false;
                }
                t[i] = x[r].clamp(lo[i], hi[i]);
            }
            if !ok {
                continue;
            }
        }
        let l = loss(&t);
        if l.is_finite() && best.is_none_or(|(_, bl)| l < bl) {
            best = Some((t, l));
        }
    }
    best
}

/// Gaussian elimination with partial pivoting on the leading `n×n` block.
fn solve(a: &[[f64; 3]; 3], b: &[f64; 3], n: usize) -> Option<[f64; 3]> {
    let (mut a, mut b) = (*a, *b);
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..n {
            let f = a[r][col] / a[col][col];
            let pivot_row = a[col];
            for (v, p) in a[r][col..n].iter_mut().zip(&pivot_row[col..n]) {
                *v -= f * p;
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0f64; 3];
    for r in (0..n).rev() {
        let mut v = b[r];
        for k in r + 1..n {
            v -= a[r][k] * x[k];
        }
        x[r] = v / a[r][r];
    }
    x.iter().take(n).all(|v| v.is_finite()).then_some(x)
}

/// Soft-L1 weights of residuals `r` with scale `1.4826·MAD` (floored so a perfect fit keeps
/// unit weights).
fn soft_l1_weights(r: &[f64], floor: f64) -> Vec<f64> {
    let mut abs: Vec<f64> = r.iter().map(|v| v.abs()).collect();
    let mid = abs.len() / 2;
    let mad = if abs.is_empty() {
        0.0
    } else {
        *abs.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    let delta = (1.4826 * mad).max(floor);
    r.iter()
        .map(|v| 1.0 / (1.0 + (v / delta).powi(2)).sqrt())
        .collect()
}

/// Log-spaced rates from `lo` to `hi` (inclusive), `n` of them.
fn log_grid(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64))
        .collect()
}

/// Fit one channel's backscatter curve to the dark points `(z, y)`.
fn fit_backscatter(z: &[f64], y: &[f64]) -> ChannelBackscatter {
    const BETA_MAX: f64 = 5.0;
    let mut w = vec![1.0f64; z.len()];
    let coarse = log_grid(0.005, BETA_MAX, 32);
    let mut best = (0.0, 0.0, 0.0, 0.0);
    for round in 0..4 {
        // The first round searches the whole coarse grid; every round then refines around
        // its best pair (in log steps). Reweighting moves the optimum only locally.
        let (mut bb, mut bd, mut lin, mut loss) = if round == 0 {
            grid_backscatter(z, y, &w, &coarse, &coarse)
        } else {
            let (b, d) = (best.1, best.3);
            let around = |v: f64| log_grid((v / 1.6).max(0.005), (v * 1.6).min(BETA_MAX), 9);
            grid_backscatter(z, y, &w, &around(b), &around(d))
        };
        for _ in 0..2 {
            let fine_b = log_grid((bb / 1.25).max(0.005), (bb * 1.25).min(BETA_MAX), 11);
            let fine_d = log_grid((bd / 1.25).max(0.005), (bd * 1.25).min(BETA_MAX), 11);
            let (b2, d2, l2, loss2) = grid_backscatter(z, y, &w, &fine_b, &fine_d);
            if loss2 <= loss {
                (bb, bd, lin, loss) = (b2, d2, l2, loss2);
            }
        }
        best = (lin[0], bb, lin[1], bd);
        if round == 3 {
            break;
        }
        let r: Vec<f64> = z
            .iter()
            .zip(y)
            .map(|(&z, &y)| {
                y - (best.0 * (1.0 - (-best.1 * z).exp()) + best.2 * (-best.3 * z).exp())
            })
            .collect();
        w = soft_l1_weights(&r, 1e-4);
    }
    ChannelBackscatter {
        b_inf: best.0 as f32,
        beta_b: best.1 as f32,
        j_prime: best.2 as f32,
        beta_d_prime: best.3 as f32,
    }
}

/// Best `(β^B, β^{D′}, [B^∞, J′], loss)` over a grid of rate pairs.
fn grid_backscatter(
    z: &[f64],
    y: &[f64],
    w: &[f64],
    betas_b: &[f64],
    betas_d: &[f64],
) -> (f64, f64, [f64; 2], f64) {
    let yy: f64 = y.iter().zip(w).map(|(y, w)| w * y * y).sum();
    // Columns per rate: a = 1 − e^{−β^B z}, b = e^{−β^{D′} z}.
    let cols_a: Vec<Vec<f64>> = betas_b
        .iter()
        .map(|&b| z.iter().map(|&z| 1.0 - (-b * z).exp()).collect())
        .collect();
    let cols_b: Vec<Vec<f64>> = betas_d
        .iter()
        .map(|&b| z.iter().map(|&z| (-b * z).exp()).collect())
        .collect();
    let dot =
        |u: &[f64], v: &[f64]| -> f64 { u.iter().zip(v).zip(w).map(|((u, v), w)| u * v * w).sum() };
    let aa: Vec<f64> = cols_a.iter().map(|a| dot(a, a)).collect();
    let ay: Vec<f64> = cols_a.iter().map(|a| dot(a, y)).collect();
    let bb: Vec<f64> = cols_b.iter().map(|b| dot(b, b)).collect();
    let by: Vec<f64> = cols_b.iter().map(|b| dot(b, y)).collect();
    let mut best = (betas_b[0], betas_d[0], [0.0, 0.0], f64::INFINITY);
    for (i, a) in cols_a.iter().enumerate() {
        for (j, b) in cols_b.iter().enumerate() {
            let ab = dot(a, b);
            let gram = [[aa[i], ab], [ab, bb[j]]];
            if let Some((t, l)) = box_ls(&gram, &[ay[i], by[j]], yy, &[0.0, 0.0], &[1.0, 1.0])
                && l < best.3
            {
                best = (betas_b[i], betas_d[j], t, l);
            }
        }
    }
    best
}

/// Fit `ln Ê_c(z) = k_c − β_c^D(z)·z` to the per-slab mean direct signal.
fn fit_attenuation(direct: &[[f32; 3]], s: &Samples, z_lo: f32, z_hi: f32) -> Option<Attenuation> {
    let span = (z_hi - z_lo).max(f32::MIN_POSITIVE);
    let mut sum = [[0.0f64; 3]; SLABS];
    let mut zsum = [0.0f64; SLABS];
    let mut count = [0usize; SLABS];
    for ((d, &z), &ok) in direct.iter().zip(&s.z).zip(&s.valid) {
        if !ok || z < z_lo || z > z_hi {
            continue;
        }
        let k = (((z - z_lo) / span * SLABS as f32) as usize).min(SLABS - 1);
        for c in 0..3 {
            sum[k][c] += f64::from(d[c]).powi(SLAB_P as i32);
        }
        zsum[k] += f64::from(z);
        count[k] += 1;
    }
    let total: usize = count.iter().sum();
    let min_count = (total / 500).max(20);
    let slabs: Vec<usize> = (0..SLABS).filter(|&k| count[k] >= min_count).collect();
    if slabs.len() < 3 {
        return None;
    }
    let zs: Vec<f64> = slabs.iter().map(|&k| zsum[k] / count[k] as f64).collect();
    let wt: Vec<f64> = slabs.iter().map(|&k| count[k] as f64).collect();
    let logs: Vec<[f64; 3]> = slabs
        .iter()
        .map(|&k| {
            std::array::from_fn(|c| {
                ((sum[k][c] / count[k] as f64).max(1e-30).ln() / SLAB_P).max(-14.0)
            })
        })
        .collect();
    let bright: Vec<f64> = logs.iter().map(|l| (l[0] + l[1] + l[2]) / 3.0).collect();
    // Rates that keep common(z)·z non-decreasing up to the far end: b ≥ −1/z_far.
    let floor = -1.0 / f64::from(z_hi.max(1e-3));
    let monotone: Vec<f64> = RATES.iter().copied().filter(|&r| r >= floor).collect();
    let common = fit_beta_curve(&zs, &bright, &wt, &monotone, [0.0, 10.0]);
    let chroma = std::array::from_fn(|c| {
        let y: Vec<f64> = logs.iter().zip(&bright).map(|(l, b)| l[c] - b).collect();
        fit_chroma_slope(&zs, &y, &wt)
    });
    Some(Attenuation::Curve { common, chroma })
}

/// Rates `b`, `d` of the common curve's grid (per metre).
const RATES: [f64; 12] = [
    0.0, -0.02, -0.05, -0.1, -0.15, -0.25, -0.35, -0.5, -0.7, -1.0, -1.5, -2.5,
];
/// Largest chromatic departure of one channel's `β^D` from the mean channel's, per metre.
/// Natural waters stay well inside it (Jerlov 9C, the most turbid type: red and blue depart
/// by about 0.3 from their mean); scene colour that changes with range must not buy more.
pub const MAX_CHROMA_BETA: f64 = 0.6;

/// The chromatic part of one channel: a constant `β` (`y ≈ k − β·z`), robustly fitted and
/// bounded by [`MAX_CHROMA_BETA`]. One parameter per channel: log chromaticity over a span of
/// a few metres does not support a curve (a two-exponential fit to it follows scene content).
fn fit_chroma_slope(z: &[f64], y: &[f64], w0: &[f64]) -> BetaCurve {
    let mut w = w0.to_vec();
    let mut beta = 0.0;
    for round in 0..3 {
        let sw: f64 = w.iter().sum();
        let mz = z.iter().zip(&w).map(|(z, w)| z * w).sum::<f64>() / sw;
        let my = y.iter().zip(&w).map(|(y, w)| y * w).sum::<f64>() / sw;
        let szz: f64 = z.iter().zip(&w).map(|(z, w)| w * (z - mz).powi(2)).sum();
        let szy: f64 = z
            .iter()
            .zip(y)
            .zip(&w)
            .map(|((z, y), w)| w * (z - mz) * (y - my))
            .sum();
        beta = if szz > 1e-12 {
            (-szy / szz).clamp(-MAX_CHROMA_BETA, MAX_CHROMA_BETA)
        } else {
            0.0
        };
        if round == 2 {
            break;
        }
        let r: Vec<f64> = z
            .iter()
            .zip(y)
            .map(|(z, y)| y - (my - beta * (z - mz)))
            .collect();
        let rw = soft_l1_weights(&r, 1e-3);
        w = w0.iter().zip(&rw).map(|(a, b)| a * b).collect();
    }
    BetaCurve {
        a: beta as f32,
        b: 0.0,
        c: 0.0,
        d: 0.0,
    }
}

/// `β(z) = a·e^{bz} + c·e^{dz}` (`b, d` from `rates`, `a, c` within `bounds`) and `k`
/// minimising `Σ w (y − k + β(z)·z)²`.
fn fit_beta_curve(z: &[f64], y: &[f64], w0: &[f64], rates: &[f64], bounds: [f64; 2]) -> BetaCurve {
    let wsum: f64 = w0.iter().sum();
    let mut w: Vec<f64> = w0.iter().map(|v| v / wsum).collect();
    let mut best = BetaCurve {
        a: 0.0,
        b: 0.0,
        c: 0.0,
        d: 0.0,
    };
    for round in 0..3 {
        let mut best_loss = f64::INFINITY;
        for (i, &b) in rates.iter().enumerate() {
            for &d in &rates[i..] {
                // Columns: 1, −z·e^{bz}, −z·e^{dz}; unknowns k, a, c.
                let cols: [Vec<f64>; 3] = [
                    vec![1.0; z.len()],
                    z.iter().map(|&z| -z * (b * z).exp()).collect(),
                    z.iter().map(|&z| -z * (d * z).exp()).collect(),
                ];
                let mut gram = [[0.0f64; 3]; 3];
                let mut g = [0.0f64; 3];
                let mut yy = 0.0;
                for n in 0..z.len() {
                    yy += w[n] * y[n] * y[n];
                    for p in 0..3 {
                        g[p] += w[n] * cols[p][n] * y[n];
                        for q in 0..3 {
                            gram[p][q] += w[n] * cols[p][n] * cols[q][n];
                        }
                    }
                }
                let lo = [-60.0, bounds[0], bounds[0]];
                let hi = [60.0, bounds[1], bounds[1]];
                if let Some((t, l)) = box_ls(&gram, &g, yy, &lo, &hi)
                    && l < best_loss - 1e-15
                {
                    best_loss = l;
                    best = BetaCurve {
                        a: t[1] as f32,
                        b: b as f32,
                        c: t[2] as f32,
                        d: d as f32,
                    };
                }
            }
        }
        if round == 2 {
            break;
        }
        // The fitted k is not kept: the white balance takes it over. Recompute it for the
        // residuals as the weighted mean offset.
        let pred: Vec<f64> = z
            .iter()
            .map(|&z| -f64::from(best.at(z as f32)) * z)
            .collect();
        let k = y
            .iter()
            .zip(&pred)
            .zip(&w)
            .map(|((y, p), w)| w * (y - p))
            .sum::<f64>()
            / w.iter().sum::<f64>();
        let r: Vec<f64> = y.iter().zip(&pred).map(|(y, p)| y - p - k).collect();
        let rw = soft_l1_weights(&r, 1e-3);
        let s: f64 = w0.iter().zip(&rw).map(|(a, b)| a * b).sum();
        w = w0.iter().zip(&rw).map(|(a, b)| a * b / s).collect();
    }
    best
}

/// `exp(β^D(z)·z)` of channel `c`, `z` clamped to the fitted span.
fn direct_gain(model: &SeathruModel, c: usize, z: f32) -> f32 {
    match &model.attenuation {
        Attenuation::Uniform => 1.0,
        a => {
            let z = z.clamp(model.range[0], model.range[1]);
            let e = a.beta_d(c, z) * z - model.exponent_floor[c];
            if e.is_finite() {
                e.clamp(0.0, MAX_EXPONENT).exp()
            } else {
                1.0
            }
        }
    }
}

/// Shades-of-grey white balance and the exposure gain, from the recovered samples.
fn white_balance<'a>(
    direct: &[[f32; 3]],
    s: &Samples,
    gain: impl Fn(f32) -> &'a [f32; 3],
) -> [f32; 3] {
    let any_valid = s.valid.iter().any(|&v| v);
    let mut j: Vec<[f64; 3]> = Vec::with_capacity(direct.len());
    for ((d, &z), &ok) in direct.iter().zip(&s.z).zip(&s.valid) {
        if any_valid && !ok {
            continue;
        }
        let g = gain(z);
        j.push(std::array::from_fn(|c| f64::from(d[c] * g[c])));
    }
    if j.is_empty() {
        return [1.0; 3];
    }
    let norm: [f64; 3] = std::array::from_fn(|c| {
        let m = j.iter().map(|p| p[c].powi(WB_P as i32)).sum::<f64>() / j.len() as f64;
        m.powf(1.0 / WB_P)
    });
    let grey = (norm[0] * norm[1] * norm[2]).cbrt();
    let wb: [f64; 3] = std::array::from_fn(|c| {
        if norm[c] > 1e-9 && grey > 1e-9 {
            (grey / norm[c]).clamp(1.0 / 64.0, 64.0)
        } else {
            1.0
        }
    });
    let mut brightest: Vec<f32> = j
        .iter()
        .map(|p| (0..3).map(|c| p[c] * wb[c]).fold(0.0, f64::max) as f32)
        .collect();
    let top = f64::from(quantile(&mut brightest, EXPOSURE_PERCENTILE));
    let exposure = if top > 1e-6 {
        (1.0 / top).min(1e4)
    } else {
        1.0
    };
    wb.map(|g| (g * exposure) as f32)
}

/// Ranges `0..=top` in [`APPLY_TABLE`] steps: what is a function of range alone is computed
/// once per step, not per pixel.
struct RangeTable {
    top: f32,
    scale: f32,
}

impl RangeTable {
    fn new(top: f32) -> Self {
        let top = top.max(1e-3);
        RangeTable {
            top,
            scale: (APPLY_TABLE - 1) as f32 / top,
        }
    }

    fn index(&self, z: f32) -> usize {
        ((z.max(0.0) * self.scale + 0.5) as usize).min(APPLY_TABLE - 1)
    }

    fn ranges(&self) -> impl Iterator<Item = f32> + '_ {
        (0..APPLY_TABLE).map(|i| self.top * i as f32 / (APPLY_TABLE - 1) as f32)
    }

    fn backscatter(&self, b: &Backscatter) -> Vec<[f32; 3]> {
        self.ranges()
            .map(|z| std::array::from_fn(|c| b.at(c, z)))
            .collect()
    }

    fn direct_gains(&self, model: &SeathruModel) -> Vec<[f32; 3]> {
        self.ranges()
            .map(|z| std::array::from_fn(|c| direct_gain(model, c, z)))
            .collect()
    }
}

/// 8-bit sRGB → linear.
fn linear_table() -> &'static [f32; 256] {
    static T: OnceLock<[f32; 256]> = OnceLock::new();
    T.get_or_init(|| srgb_table().map(|v| v as f32))
}

const ENCODE_STEPS: usize = 16384;

/// Linear [0, 1] in `ENCODE_STEPS` steps → 8-bit sRGB, rounded.
fn encode_table() -> &'static [u8] {
    static T: OnceLock<Vec<u8>> = OnceLock::new();
    T.get_or_init(|| {
        (0..=ENCODE_STEPS)
            .map(|i| {
                let v = i as f64 / ENCODE_STEPS as f64;
                let e = if v <= 0.003_130_8 {
                    12.92 * v
                } else {
                    1.055 * v.powf(1.0 / 2.4) - 0.055
                };
                (e * 255.0 + 0.5).floor().clamp(0.0, 255.0) as u8
            })
            .collect()
    })
}

/// Restore `img` seen at `range` with a fitted `model` (from this frame or an earlier one).
/// Pixels without range take this frame's largest valid range (the model's far end when the
/// frame has none).
pub fn apply(
    model: &SeathruModel,
    img: &RgbImage,
    range: &DepthMap,
) -> Result<RgbImage, SeathruError> {
    check_size(img, range)?;
    let (frame_max, _) = range_stats(range);
    let fill = if frame_max > 0.0 {
        frame_max
    } else {
        model.range[1]
    };
    let table = RangeTable::new(fill.max(model.range[1]));
    // Per range step: backscatter and total gain of each channel.
    let back = table.backscatter(&model.backscatter);
    let mut gain = table.direct_gains(model);
    for g in &mut gain {
        for (v, w) in g.iter_mut().zip(model.gains) {
            *v *= w;
        }
    }
    let lin = linear_table();
    let enc = encode_table();
    let mut out = img.clone();
    for (p, &z) in out.as_mut().chunks_exact_mut(3).zip(&range.data) {
        let z = if has_range(z) { z } else { fill };
        let k = table.index(z);
        let (b, g) = (&back[k], &gain[k]);
        for c in 0..3 {
            let j = ((lin[p[c] as usize] - b[c]) * g[c]).clamp(0.0, 1.0);
            p[c] = enc[(j * ENCODE_STEPS as f32 + 0.5) as usize];
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_ls_respects_bounds() {
        // Unconstrained optimum (2, −1); the box [0, 1]² gives (1, 0).
        let gram = [[1.0, 0.0], [0.0, 1.0]];
        let (t, _) = box_ls(&gram, &[2.0, -1.0], 5.0, &[0.0, 0.0], &[1.0, 1.0]).unwrap();
        assert_eq!(t, [1.0, 0.0]);
        let (t, l) = box_ls(&gram, &[0.5, 0.25], 0.3125, &[0.0, 0.0], &[1.0, 1.0]).unwrap();
        assert!((t[0] - 0.5).abs() < 1e-9 && (t[1] - 0.25).abs() < 1e-9);
        assert!(l.abs() < 1e-9);
    }

    #[test]
    fn backscatter_curve_is_recovered_from_exact_points() {
        let z: Vec<f64> = (0..200).map(|i| 0.5 + i as f64 * 0.05).collect();
        let truth = (0.35, 0.4, 0.05, 1.2);
        let y: Vec<f64> = z
            .iter()
            .map(|&z| truth.0 * (1.0 - (-truth.1 * z).exp()) + truth.2 * (-truth.3 * z).exp())
            .collect();
        let f = fit_backscatter(&z, &y);
        // The curves, not each parameter (they trade off along them): the whole model within
        // 0.006 (the rate grids are log-spaced, 1.25 apart before refining), its backscatter
        // term (what is subtracted) within 0.03: a slow J′ term can stand in for part of it.
        let total = |b: f64, bb: f64, j: f64, bd: f64, z: f64| {
            (b * (1.0 - (-bb * z).exp()), j * (-bd * z).exp())
        };
        for &zz in &[0.5f64, 2.0, 5.0, 10.0] {
            let t = total(truth.0, truth.1, truth.2, truth.3, zz);
            let g = total(
                f64::from(f.b_inf),
                f64::from(f.beta_b),
                f64::from(f.j_prime),
                f64::from(f.beta_d_prime),
                zz,
            );
            assert!(
                (g.0 + g.1 - t.0 - t.1).abs() < 0.006,
                "model at {zz}: {g:?} vs {t:?}"
            );
            assert!(
                (g.0 - t.0).abs() < 0.03,
                "B({zz}) = {}, truth {}: {f:?}",
                g.0,
                t.0
            );
        }
        assert!((f64::from(f.b_inf) - truth.0).abs() < 0.03, "{f:?}");
    }

    #[test]
    fn a_few_gross_outliers_do_not_move_the_backscatter() {
        let z: Vec<f64> = (0..300).map(|i| 1.0 + i as f64 * 0.03).collect();
        let mut y: Vec<f64> = z.iter().map(|&z| 0.3 * (1.0 - (-0.5 * z).exp())).collect();
        for k in (0..300).step_by(25) {
            y[k] = 0.0; // a black object among the darkest pixels
        }
        let f = fit_backscatter(&z, &y);
        assert!((f.b_inf - 0.3).abs() < 0.03, "{f:?}");
        assert!((f.beta_b - 0.5).abs() < 0.1, "{f:?}");
    }

    #[test]
    fn flat_and_missing_range_fall_back_and_stay_finite() {
        let img = crate::enhance::synthetic::example_frame(64, 48);
        let flat = DepthMap::new(64, 48, vec![3.0; 64 * 48]);
        let m = fit(&img, &flat).unwrap();
        assert_eq!(m.fallback, Some(Fallback::FlatRange));
        assert!(m.gains.iter().all(|g| g.is_finite() && *g > 0.0));
        let none = DepthMap::new(64, 48, vec![f32::NAN; 64 * 48]);
        let m = fit(&img, &none).unwrap();
        assert_eq!(m.fallback, Some(Fallback::FewValidRange));
        apply(&m, &img, &none).unwrap();
        let sparse = DepthMap::new(
            64,
            48,
            (0..64 * 48)
                .map(|i| if i % 200 == 0 { 2.0 } else { 0.0 })
                .collect(),
        );
        assert_eq!(
            fit(&img, &sparse).unwrap().fallback,
            Some(Fallback::FewValidRange)
        );
    }

    #[test]
    fn a_black_frame_and_a_white_frame_give_finite_models() {
        let z = crate::enhance::synthetic::depth_map(40, 30);
        let range = DepthMap::new(40, 30, z);
        for v in [0u8, 255] {
            let img = RgbImage::from_pixel(40, 30, image::Rgb([v, v, v]));
            let (out, m) = restore(&img, &range).unwrap();
            assert!(m.gains.iter().all(|g| g.is_finite()));
            assert_eq!(out.dimensions(), (40, 30));
        }
    }

    #[test]
    fn size_mismatch_is_refused() {
        let img = RgbImage::new(10, 10);
        let r = DepthMap::new(5, 5, vec![1.0; 25]);
        assert!(matches!(
            fit(&img, &r),
            Err(SeathruError::SizeMismatch { .. })
        ));
    }
}
