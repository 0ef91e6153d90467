//! Alignment of a prediction to the ground truth before scoring (SPEC §3): `none`, `median`
//! (one scale from the medians) and `scale-shift` (closed-form least squares), in depth space
//! for metric predictions or inverse-depth space for inverse-relative ones.

use super::EvalError;
use crate::depth::Convention;
use serde::{Deserialize, Serialize};

/// Requested alignment (`align`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    Default,
    utoipa::ToSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case", parse_err_ty = EvalError, parse_err_fn = unknown_align)]
pub enum Align {
    /// Score the prediction as it is (an inverse-relative one is only inverted).
    None,
    /// One scale, `median(target) / median(prediction)`.
    Median,
    /// Least-squares scale and shift.
    ScaleShift,
    /// `none` for metric predictions, `scale-shift` in inverse space for inverse-relative ones.
    #[default]
    Auto,
}

impl Align {
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// What `auto` means for a prediction of `convention`; other values are returned as is.
    pub fn resolve(self, convention: Convention) -> Align {
        match (self, convention) {
            (Align::Auto, Convention::Metric) => Align::None,
            (Align::Auto, Convention::InverseRelative) => Align::ScaleShift,
            (other, _) => other,
        }
    }
}

fn unknown_align(s: &str) -> EvalError {
    EvalError::BadOption(format!(
        "unknown align '{s}' (expected one of {})",
        crate::names::comma_list::<Align>()
    ))
}

/// The space an alignment is fitted and applied in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// `p ← s·p + t`, target `g`.
    Depth,
    /// `p ← 1 / max(s·p + t, 1/cap)`, target `1/g`.
    Inverse,
}

impl Space {
    pub fn of(convention: Convention) -> Space {
        match convention {
            Convention::Metric => Space::Depth,
            Convention::InverseRelative => Space::Inverse,
        }
    }
}

/// What was applied to the prediction, reported with every evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    /// The alignment actually used (`auto` resolved).
    pub method: Align,
    pub space: Space,
    pub scale: f64,
    pub shift: f64,
    /// Valid pixels whose aligned prediction fell below `min_depth` and were clipped up to it.
    pub clipped_low: u64,
    /// Valid pixels whose aligned prediction exceeded `max_depth` and were clipped down to it
    /// (depth space only: in inverse space the far cap keeps every pixel at or below it).
    pub clipped_high: u64,
    /// Inverse space only (else `null`): the far cap, `max_depth` when finite, else the
    /// largest valid ground-truth depth of the image.
    pub cap: Option<f64>,
    /// Inverse space only: valid pixels whose aligned inverse depth `s·p + t` was below
    /// `1/cap` (non-positive ones included), i.e. "at least as far as the cap", scored at the
    /// cap (MiDaS's rule).
    pub capped: u64,
}

/// The median as numpy defines it (mean of the two middle values for an even count).
/// `v` is reordered. Expects a non-empty slice of finite values.
pub(crate) fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    debug_assert!(n > 0);
    let mid = n / 2;
    let (_, &mut upper, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    if n % 2 == 1 {
        upper
    } else {
        // The lower middle is the largest of the values left of `mid` after selection.
        let lower = v[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

/// The scale of `median` alignment: `median(target) / median(source)`.
pub(crate) fn fit_median(source: &[f64], target: &[f64]) -> Result<f64, EvalError> {
    let ms = median(&mut source.to_vec());
    let mt = median(&mut target.to_vec());
    if ms.is_nan() || ms <= 0.0 {
        return Err(EvalError::DegenerateFit(format!(
            "median alignment needs a positive median prediction over the valid pixels, got {ms}"
        )));
    }
    let scale = mt / ms;
    if !scale.is_finite() || scale <= 0.0 {
        return Err(EvalError::DegenerateFit(format!(
            "median alignment gives a scale of {scale} (median target {mt}, median prediction {ms})"
        )));
    }
    Ok(scale)
}

/// Least-squares `(s, t)` minimising `Σ(s·source + t − target)²`: the 2×2 normal equations,
/// solved in centred form (`s = cov / var`, `t = mean(target) − s·mean(source)`) so that large
/// offsets do not cost precision.
pub(crate) fn fit_scale_shift(source: &[f64], target: &[f64]) -> Result<(f64, f64), EvalError> {
    let n = source.len() as f64;
    let (lo, hi) = source
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    // A constant prediction (up to rounding) leaves the scale undetermined.
    if source.len() < 2 || hi - lo <= 1e-12 * hi.abs().max(lo.abs()) {
        return Err(EvalError::DegenerateFit(format!(
            "scale-shift alignment is singular: the prediction is constant ({lo}) over the {} valid pixels",
            source.len()
        )));
    }
    let mean_s = source.iter().sum::<f64>() / n;
    let mean_t = target.iter().sum::<f64>() / n;
    let (mut cov, mut var) = (0.0, 0.0);
    for (&s, &t) in source.iter().zip(target) {
        let ds = s - mean_s;
        cov += ds * (t - mean_t);
        var += ds * ds;
    }
    let scale = cov / var;
    let shift = mean_t - scale * mean_s;
    if var <= 0.0 || !scale.is_finite() || !shift.is_finite() {
        return Err(EvalError::DegenerateFit(format!(
            "scale-shift alignment is singular (scale {scale}, shift {shift})"
        )));
    }
    Ok((scale, shift))
}
