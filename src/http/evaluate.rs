//! `POST /evaluate`: score a depth map against ground truth (SPEC §3, §4). The prediction is
//! uploaded (`prediction`) or made by the service from `image` through the shared pipeline;
//! `compare` runs several enhancement methods on one image — the paper's Table I for that
//! frame. Files are decoded and scored on the CPU pool with [`crate::codec`] and
//! [`crate::eval::evaluate`].

use std::collections::BTreeMap;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Query, Request, State};
use bytes::Bytes;
use serde::{Deserialize, Serialize};

use super::enhance::MethodName;
use super::input::{multipart_parts, parse_opt, require_multipart};
use super::problem::ApiError;
use super::state::AppState;
use crate::codec::{self, DecodeLimits, Mask};
use crate::depth::{Convention, DepthMap};
use crate::enhance::{EnhanceParams, Method};
use crate::error::Error;
use crate::eval::{self, Align, EvalOptions, Evaluation};
use crate::pipeline::{DepthOptions, OutputSize};

/// Alignment choices.
#[derive(utoipa::ToSchema)]
#[schema(rename_all = "kebab-case")]
#[allow(dead_code)]
pub enum AlignName {
    None,
    Median,
    ScaleShift,
    Auto,
}

/// Prediction conventions.
#[derive(utoipa::ToSchema)]
#[schema(rename_all = "kebab-case")]
#[allow(dead_code)]
pub enum ConventionName {
    Metric,
    InverseRelative,
}

/// Default `gt_scale`/`pred_scale` for 16-bit PNGs (SPEC §3).
pub const DEFAULT_PNG16_SCALE: f64 = 1.0 / 65535.0;

/// Query of `POST /evaluate`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct EvaluateQuery {
    /// Alignment before scoring (default `auto`: `none` for metric predictions, least-squares scale and shift in
    /// inverse-depth space for inverse-relative ones).
    #[param(value_type = Option<AlignName>)]
    pub align: Option<String>,
    /// Ground truth at or below this is invalid; the prediction is clipped up to it (default 0.001).
    #[param(example = 0.001)]
    pub min_depth: Option<f64>,
    /// Ground truth at or above this is invalid; the prediction is clipped down to it (default: no bound).
    pub max_depth: Option<f64>,
    /// Convention of an uploaded `prediction` (default `metric`). Ignored with `image`: the model's convention is used.
    #[param(value_type = Option<ConventionName>)]
    pub pred_convention: Option<String>,
    /// With `image`: the model to predict with (default: the configured default model).
    pub model: Option<String>,
    /// With `image`: the enhancement before the model (default `fusion`). Ignored when `compare` is given.
    #[param(value_type = Option<MethodName>)]
    pub enhance: Option<String>,
    /// With `image`: comma-separated enhancement methods, one result per method (e.g. `none,ghe,unsharp,fusion`).
    #[param(example = "none,ghe,unsharp,fusion")]
    pub compare: Option<String>,
    /// Scale of a 16-bit PNG ground truth (default 1/65535; 8-bit PNGs are /255).
    pub gt_scale: Option<f64>,
    /// Scale of a 16-bit PNG uploaded prediction (default 1/65535, matching `/depth`'s png16 with `X-Depth-Scale` 1).
    pub pred_scale: Option<f64>,
    /// With `image` and `points`: the frame `WIDTHxHEIGHT` of the points' coordinates (default: the image's pixels).
    pub points_frame: Option<String>,
    /// With `image` and `points`: `robust` (default), `global` or `points-only`; the metric map is scored (`align=auto` = none).
    #[param(value_type = Option<super::depth::PointsMethodName>)]
    pub points_method: Option<String>,
}

/// The scores of one prediction.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct EvaluationResult {
    /// The enhancement method (only with `image`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// The model (only with `image`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// `mean(|g − p|/g)`, then `sq_rel`, `rmse`, `rmse_log`, `log10`, `silog`, `delta1..3`, `valid_pixels`
    /// (flat keys), `resized` (`{from, to}` when the prediction was resized to the ground truth, else null),
    /// `alignment` (`{space, scale, shift, …}`) and `pred_convention`.
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub evaluation: Evaluation,
    /// With `points`: `{method, used, rejected, dropped: {non_finite, non_positive, out_of_frame}, prior_weight}`.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub points: Option<Box<crate::pipeline::PointsReport>>,
}

/// `/evaluate` with `compare`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Comparison {
    /// The model that predicted every map.
    pub model: String,
    /// One result per method, in the order asked for.
    pub results: Vec<EvaluationResult>,
}

/// Either a single result or a comparison.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum EvaluateResponse {
    One(EvaluationResult),
    Compare(Comparison),
}

fn options_of(q: &EvaluateQuery) -> Result<(EvalOptions, f64, f64), ApiError> {
    let mut o = EvalOptions::default();
    if let Some(a) = parse_opt::<Align, _>(q.align.as_deref())? {
        o.align = a;
    }
    if let Some(v) = q.min_depth {
        o.min_depth = v;
    }
    if let Some(v) = q.max_depth {
        o.max_depth = v;
    }
    if let Some(c) = &q.pred_convention {
        o.pred_convention = eval::parse_convention(c).map_err(Error::from)?;
    }
    o.validate().map_err(Error::from)?;
    let scale = |v: Option<f64>, name: &str| -> Result<f64, ApiError> {
        let s = v.unwrap_or(DEFAULT_PNG16_SCALE);
        if s.is_finite() && s > 0.0 {
            Ok(s)
        } else {
            Err(ApiError::bad_parameter(format!(
                "{name} must be a finite number > 0, got {s}"
            )))
        }
    };
    Ok((
        o,
        scale(q.gt_scale, "gt_scale")?,
        scale(q.pred_scale, "pred_scale")?,
    ))
}

fn methods_of(list: &str) -> Result<Vec<Method>, ApiError> {
    let mut out = Vec::new();
    for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let m = name.parse::<Method>().map_err(Error::from)?;
        if out.contains(&m) {
            return Err(ApiError::bad_parameter(format!(
                "method '{name}' appears twice in compare"
            )));
        }
        out.push(m);
    }
    if out.is_empty() {
        return Err(ApiError::bad_parameter("compare lists no method"));
    }
    Ok(out)
}

/// Ground truth, mask and (uploaded) prediction, decoded.
struct Decoded {
    gt: DepthMap,
    mask: Option<Mask>,
    pred: Option<DepthMap>,
    image: Option<image::RgbImage>,
}

fn decode_all(
    parts: BTreeMap<String, Bytes>,
    limits: DecodeLimits,
    gt_scale: f64,
    pred_scale: f64,
) -> Result<Decoded, Error> {
    let labelled = |what: &'static str| {
        move |e: codec::CodecError| -> Error {
            let e = Error::from(e);
            Error::new(e.kind, format!("{what}: {}", e.detail))
        }
    };
    let gt = codec::decode_depth(&parts["ground_truth"], gt_scale, &limits)
        .map_err(labelled("ground_truth"))?;
    let mask = parts
        .get("mask")
        .map(|b| codec::decode_mask(b, &limits))
        .transpose()
        .map_err(labelled("mask"))?;
    let pred = parts
        .get("prediction")
        .map(|b| codec::decode_depth(b, pred_scale, &limits))
        .transpose()
        .map_err(labelled("prediction"))?;
    let image = parts
        .get("image")
        .map(|b| codec::decode_rgb8(b, &limits))
        .transpose()
        .map_err(labelled("image"))?;
    Ok(Decoded {
        gt,
        mask,
        pred,
        image,
    })
}

/// `POST /evaluate`
#[utoipa::path(
    post,
    path = "/evaluate",
    tag = "inference",
    summary = "Score a depth map against ground truth",
    description = "multipart/form-data with `ground_truth` (16-bit PNG × `gt_scale`, 8-bit PNG / 255, float32 TIFF, OpenEXR, .npy) \
        and either `prediction` (a depth file, convention `pred_convention`) or `image` (the service predicts it with `model` \
        after `enhance`, or once per method of `compare`); optional `mask` (8-bit, non-zero = valid; must have the ground truth's \
        size, else 422). A prediction of another size is resized bilinearly to the ground truth (reported in `resized`). \
        Ground truth with no valid pixel, or a degenerate alignment fit, is a 422. \
        With `image` and `points` (as `/depth`), the service makes the metric map with `points_method` and scores it \
        in metres (`align=auto` is then `none`); the result adds `points` (used, rejected, dropped).",
    params(EvaluateQuery),
    request_body(
        description = "Parts `ground_truth`, `prediction` | `image`, optional `mask`, optional `points` (with `image`)",
        content((super::openapi::EvaluateForm = "multipart/form-data"))
    ),
    responses(
        (status = 200, description = "Metrics (one object), or with `compare` `{model, results: [one object per method]}`",
            content(
                (EvaluationResult = "application/json", example = json!({
                    "abs_rel": 0.12, "sq_rel": 0.05, "rmse": 0.4, "rmse_log": 0.15, "log10": 0.05, "silog": 14.2,
                    "delta1": 0.86, "delta2": 0.97, "delta3": 0.99, "valid_pixels": 307200, "resized": null,
                    "alignment": {"space": "inverse", "scale": 1.7, "shift": 0.1, "clipped_low": 0},
                    "pred_convention": "inverse-relative", "method": "fusion", "model": "prior"
                })),
            )
        ),
    )
)]
pub async fn evaluate(
    State(state): State<AppState>,
    Query(q): Query<EvaluateQuery>,
    req: Request,
) -> Result<Json<EvaluateResponse>, ApiError> {
    let (opts, gt_scale, pred_scale) = options_of(&q)?;
    require_multipart(req.headers())?;
    super::depth::points_params(q.points_frame.as_deref(), q.points_method.as_deref())?;
    let mut parts = multipart_parts(
        req,
        &["ground_truth", "prediction", "image", "mask", "points"],
    )
    .await?;
    let points_bytes = parts.remove("points");
    if points_bytes.is_some() && !parts.contains_key("image") {
        return Err(ApiError::bad_parameter(
            "a 'points' part needs an 'image' part (the service makes the metric map from both)",
        ));
    }
    let points = super::depth::points_of(
        q.points_frame.as_deref(),
        q.points_method.as_deref(),
        points_bytes.as_deref(),
    )?;
    if !parts.contains_key("ground_truth") {
        return Err(ApiError::bad_parameter(
            "the multipart body has no 'ground_truth' part",
        ));
    }
    let from_image = match (
        parts.contains_key("prediction"),
        parts.contains_key("image"),
    ) {
        (true, false) => false,
        (false, true) => true,
        (true, true) => {
            return Err(ApiError::bad_parameter(
                "send either 'prediction' or 'image', not both",
            ));
        }
        (false, false) => {
            return Err(ApiError::bad_parameter(
                "the multipart body needs a 'prediction' or an 'image' part",
            ));
        }
    };
    if !from_image && (q.compare.is_some() || q.model.is_some() || q.enhance.is_some()) {
        return Err(ApiError::bad_parameter(
            "compare, model and enhance apply only with an 'image' part",
        ));
    }
    let methods = match (&q.compare, &q.enhance) {
        (Some(list), _) => Some(methods_of(list)?),
        (None, Some(m)) => Some(vec![m.parse::<Method>().map_err(Error::from)?]),
        (None, None) => None,
    };
    let compare = q.compare.is_some();

    let services = state.services()?.clone();
    let limits = *services.limits();
    let decoded = state
        .on_cpu(move || decode_all(parts, limits, gt_scale, pred_scale))
        .await?;
    let Decoded {
        gt,
        mask,
        pred,
        image,
    } = decoded;
    let gt = Arc::new(gt);
    let mask = Arc::new(mask);

    if let Some(pred) = pred {
        let (g, m) = (gt.clone(), mask.clone());
        let evaluation = state
            .on_cpu(move || {
                eval::evaluate(&pred, &g, m.as_ref().as_ref(), &opts).map_err(Error::from)
            })
            .await?;
        return Ok(Json(EvaluateResponse::One(EvaluationResult {
            method: None,
            model: None,
            evaluation,
            points: None,
        })));
    }

    let image = Arc::new(image.expect("an image part was checked above"));
    let methods = methods.unwrap_or_else(|| vec![EnhanceParams::default().method]);
    let mut results = Vec::with_capacity(methods.len());
    let mut model_name = String::new();
    for method in methods {
        let depth_opts = DepthOptions {
            model: q.model.clone(),
            enhance: EnhanceParams {
                method,
                ..EnhanceParams::default()
            },
            size: OutputSize::Input,
            ..DepthOptions::default()
        };
        let (p, report) = match &points {
            Some(pts) => {
                let (p, r) = services
                    .predict_metric_image(image.clone(), &depth_opts, pts)
                    .await?;
                (p, Some(r))
            }
            None => (
                services.predict_image(image.clone(), &depth_opts).await?,
                None,
            ),
        };
        let convention: Convention = p.info.convention;
        model_name = p.info.model.clone();
        let opts = EvalOptions {
            pred_convention: convention,
            ..opts
        };
        let (g, m) = (gt.clone(), mask.clone());
        let map = p.map;
        let evaluation = state
            .on_cpu(move || {
                eval::evaluate(&map, &g, m.as_ref().as_ref(), &opts).map_err(Error::from)
            })
            .await?;
        results.push(EvaluationResult {
            method: Some(method.name().to_owned()),
            model: Some(p.info.model),
            evaluation,
            points: report.map(Box::new),
        });
    }
    if compare {
        Ok(Json(EvaluateResponse::Compare(Comparison {
            model: model_name,
            results,
        })))
    } else {
        Ok(Json(EvaluateResponse::One(
            results.pop().expect("one method"),
        )))
    }
}
