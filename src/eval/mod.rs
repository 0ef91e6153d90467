//! Evaluation (SPEC §3): depth metrics, alignment, and the dataset runner behind Table I; the
//! enhancement-quality scores (PSNR, SSIM, UIQM, UCIQE) are in [`quality`].
//!
//! Pure mathematics over buffers, no I/O: callers decode the files (`crate::codec`) and run
//! the predictions (`crate::pipeline`); [`evaluate`] scores one pair, [`mean`] averages images,
//! [`dataset`] pairs files by name and runs a whole folder, [`table`] renders Table I.
//! Every degenerate case is an [`EvalError`] (422), so a NaN never reaches an output.

pub mod align;
pub mod dataset;
pub mod metrics;
pub mod points;
pub mod quality;
pub mod quality_dataset;
pub mod resize;
pub mod table;

pub use align::{Align, Alignment, Space};
pub use metrics::{METRIC_NAMES, Metrics, mean};

use crate::codec::Mask;
use crate::depth::{Convention, DepthMap};
use serde::Serialize;

/// How to score a prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalOptions {
    pub align: Align,
    /// Ground truth at or below this is invalid; the prediction is clipped up to it. > 0.
    pub min_depth: f64,
    /// Ground truth at or above this is invalid; the prediction is clipped down to it (+∞:
    /// no upper bound).
    pub max_depth: f64,
    /// What the prediction's values mean: `metric` (the default for uploaded predictions) or
    /// `inverse-relative` (UDepth and the prior).
    pub pred_convention: Convention,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            align: Align::Auto,
            min_depth: 1e-3,
            max_depth: f64::INFINITY,
            pred_convention: Convention::Metric,
        }
    }
}

impl EvalOptions {
    /// Reject bounds that cannot define a valid range. `min_depth` must be > 0 because the
    /// log metrics need positive depths.
    pub fn validate(&self) -> Result<(), EvalError> {
        if !(self.min_depth.is_finite() && self.min_depth > 0.0) {
            return Err(EvalError::BadOption(format!(
                "min_depth must be a finite number > 0, got {}",
                self.min_depth
            )));
        }
        if self.max_depth.is_nan() || self.max_depth <= self.min_depth {
            return Err(EvalError::BadOption(format!(
                "max_depth must be greater than min_depth ({}), got {}",
                self.min_depth, self.max_depth
            )));
        }
        Ok(())
    }
}

/// Width and height of a map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Size {
    pub width: u32,
    pub height: u32,
}

/// The prediction was resized bilinearly from `from` to the ground truth's size `to`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Resized {
    pub from: Size,
    pub to: Size,
}

/// One scored pair. Serialises with the metric keys at the top level, then `resized` (null
/// when the sizes matched), `alignment` and `pred_convention`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Evaluation {
    #[serde(flatten)]
    pub metrics: Metrics,
    pub resized: Option<Resized>,
    pub alignment: Alignment,
    pub pred_convention: Convention,
}

/// Why a pair could not be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// An option is out of range or unknown (400).
    #[error("{0}")]
    BadOption(String),
    /// The mask is not the ground truth's size (422).
    #[error("mask is {mask_w}×{mask_h} but the ground truth is {gt_w}×{gt_h}")]
    MaskSize {
        mask_w: u32,
        mask_h: u32,
        gt_w: u32,
        gt_h: u32,
    },
    /// A map has no pixels at all (422).
    #[error("the {0} has no pixels")]
    Empty(&'static str),
    /// No pixel passes the validity test (422).
    #[error("no valid pixel: {0}")]
    NoValidPixels(String),
    /// The alignment cannot be fitted (constant prediction, singular system, bad median) (422).
    #[error("{0}")]
    DegenerateFit(String),
    /// The scores came out infinite or NaN (422).
    #[error("the metrics are not finite ({0}); check the prediction's convention and range")]
    NonFinite(String),
}

impl EvalError {
    pub fn kind(&self) -> crate::ErrorKind {
        match self {
            EvalError::BadOption(_) => crate::ErrorKind::BadParameter,
            _ => crate::ErrorKind::Unprocessable,
        }
    }
}

impl From<EvalError> for crate::error::Error {
    fn from(e: EvalError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

/// Parse `metric` | `inverse-relative`.
pub fn parse_convention(s: &str) -> Result<Convention, EvalError> {
    match s {
        "metric" => Ok(Convention::Metric),
        "inverse-relative" => Ok(Convention::InverseRelative),
        _ => Err(EvalError::BadOption(format!(
            "unknown prediction convention '{s}' (expected metric or inverse-relative)"
        ))),
    }
}

/// Score `pred` against `gt` exactly as SPEC §3 says.
///
/// 1. A prediction of another size is resized bilinearly (half-pixel centres) to `gt`'s size.
/// 2. Valid pixels: `finite(gt) && min_depth < gt < max_depth && mask != 0 && finite(pred)`.
/// 3. Alignment is fitted over the valid pixels: in depth space (target `g`, `p ← s·p + t`)
///    for metric predictions, in inverse-depth space (target `1/g`,
///    `p ← 1/max(s·p + t, 1/cap)`) for inverse-relative ones, as MiDaS does: an aligned
///    inverse depth below `1/cap` (zero and negative ones included) means "at least as far as
///    the cap", never "nearest". `cap` is `max_depth` when finite, else the largest valid
///    ground-truth depth of the image; those pixels are counted in `alignment.capped`.
/// 4. The aligned prediction is clipped to `[min_depth, max_depth]`, then the metrics computed.
pub fn evaluate(
    pred: &DepthMap,
    gt: &DepthMap,
    mask: Option<&Mask>,
    opts: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    opts.validate()?;
    if gt.data.is_empty() {
        return Err(EvalError::Empty("ground truth"));
    }
    if pred.data.is_empty() {
        return Err(EvalError::Empty("prediction"));
    }
    if let Some(m) = mask
        && ((m.width, m.height) != (gt.width, gt.height) || m.valid.len() != gt.data.len())
    {
        return Err(EvalError::MaskSize {
            mask_w: m.width,
            mask_h: m.height,
            gt_w: gt.width,
            gt_h: gt.height,
        });
    }

    // Resized values only when the sizes differ; otherwise the f32 map is read in place (no
    // full-size f64 copy of an 8K frame).
    let (resampled, resized) = if (pred.width, pred.height) == (gt.width, gt.height) {
        (None, None)
    } else {
        let r = Resized {
            from: Size {
                width: pred.width,
                height: pred.height,
            },
            to: Size {
                width: gt.width,
                height: gt.height,
            },
        };
        (Some(resize::bilinear(pred, gt.width, gt.height)), Some(r))
    };
    let pred_at = |i: usize| match &resampled {
        Some(v) => v[i],
        None => f64::from(pred.data[i]),
    };

    // Gather the valid pixels once; counters say which test emptied the set.
    let (mut g, mut p) = (Vec::new(), Vec::new());
    let (mut in_range, mut in_mask) = (0u64, 0u64);
    for (i, &gv) in gt.data.iter().enumerate() {
        let gv = f64::from(gv);
        if !(gv.is_finite() && gv > opts.min_depth && gv < opts.max_depth) {
            continue;
        }
        in_range += 1;
        if mask.is_some_and(|m| !m.valid[i]) {
            continue;
        }
        in_mask += 1;
        let pv = pred_at(i);
        if !pv.is_finite() {
            continue;
        }
        g.push(gv);
        p.push(pv);
    }
    if g.is_empty() {
        let why = if in_range == 0 {
            format!(
                "no finite ground-truth value lies in ({}, {})",
                opts.min_depth, opts.max_depth
            )
        } else if in_mask == 0 {
            format!("the mask excludes all {in_range} ground-truth pixels in range")
        } else {
            format!(
                "the prediction is not finite at any of the {in_mask} valid ground-truth pixels"
            )
        };
        return Err(EvalError::NoValidPixels(why));
    }

    let convention = opts.pred_convention;
    let space = Space::of(convention);
    let method = opts.align.resolve(convention);
    let inverse_target: Vec<f64>;
    let target: &[f64] = match space {
        Space::Depth => &g,
        Space::Inverse => {
            inverse_target = g.iter().map(|v| 1.0 / v).collect();
            &inverse_target
        }
    };
    let (scale, shift) = match method {
        Align::None | Align::Auto => (1.0, 0.0),
        Align::Median => (align::fit_median(&p, target)?, 0.0),
        Align::ScaleShift => align::fit_scale_shift(&p, target)?,
    };

    let cap = match space {
        Space::Depth => None,
        Space::Inverse if opts.max_depth.is_finite() => Some(opts.max_depth),
        Space::Inverse => Some(g.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
    };
    let floor = cap.map_or(0.0, |c| 1.0 / c);
    let (mut clipped_low, mut clipped_high, mut capped) = (0u64, 0u64, 0u64);
    for v in p.iter_mut() {
        let q = scale * *v + shift;
        let d = match cap {
            None => q,
            Some(c) if q < floor => {
                capped += 1;
                c
            }
            Some(_) => 1.0 / q,
        };
        *v = if d < opts.min_depth {
            clipped_low += 1;
            opts.min_depth
        } else if d > opts.max_depth {
            clipped_high += 1;
            opts.max_depth
        } else {
            d
        };
    }

    let metrics = metrics::compute(&g, &p).expect("at least one valid pixel");
    if !metrics.all_finite() {
        let bad: Vec<&str> = METRIC_NAMES
            .iter()
            .zip(metrics.values())
            .filter(|(_, v)| !v.is_finite())
            .map(|(n, _)| *n)
            .collect();
        return Err(EvalError::NonFinite(bad.join(", ")));
    }
    Ok(Evaluation {
        metrics,
        resized,
        alignment: Alignment {
            method,
            space,
            scale,
            shift,
            clipped_low,
            clipped_high,
            cap,
            capped,
        },
        pred_convention: convention,
    })
}
