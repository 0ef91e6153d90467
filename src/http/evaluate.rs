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

use super::input::{multipart_parts, parse_opt, require_multipart};
use super::problem::ApiError;
use super::state::AppState;
use crate::codec::{self, DecodeLimits, DepthReadOptions, Mask};
use crate::depth::{Convention, DepthMap};
use crate::enhance::{EnhanceParams, Method};
use crate::error::Error;
use crate::eval::{self, Align, EvalOptions, Evaluation};
use crate::pipeline::{DepthOptions, OutputSize, Refine};

/// Query of `POST /evaluate`.
#[derive(Debug, Clone, Default, Deserialize, Serialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct EvaluateQuery {
    /// What to score: `depth` (default: a depth map against `ground_truth`) or `enhance` (enhancement quality of
    /// `image`: PSNR/SSIM against an optional `reference` part, UIQM and UCIQE; with `enhance` or `compare`, default `none`).
    #[param(value_type = Option<super::evaluate_enhance::KindName>)]
    pub kind: Option<String>,
    /// Alignment before scoring (default `auto`: `none` for metric predictions, least-squares scale and shift in
    /// inverse-depth space for inverse-relative ones).
    #[param(value_type = Option<Align>)]
    pub align: Option<String>,
    /// Ground truth at or below this is invalid; the prediction is clipped up to it (default 0.001).
    #[param(example = 0.001)]
    pub min_depth: Option<f64>,
    /// Ground truth at or above this is invalid; the prediction is clipped down to it (default: no bound).
    pub max_depth: Option<f64>,
    /// Convention of an uploaded `prediction`: default the file's own (aquadepth PNG/EXR outputs state it), else `metric`;
    /// one that contradicts the file's is a 422. Ignored with `image`: the model's convention is used.
    #[param(value_type = Option<Convention>)]
    pub pred_convention: Option<String>,
    /// With `image`: the model to predict with (default: the configured default model).
    pub model: Option<String>,
    /// With `image`: the enhancement before the model (default `fusion`). Ignored when `compare` is given.
    #[param(value_type = Option<Method>)]
    pub enhance: Option<String>,
    /// With `image`: comma-separated enhancement methods, one result per method (e.g. `none,ghe,unsharp,fusion`).
    #[param(
        example = "none,ghe,unsharp,fusion",
        pattern = r"^([ \t\n\f\r]*,)*[ \t\n\f\r]*(none|compensate|whitebalance|ghe|unsharp|fusion|ancuti)[ \t\n\f\r]*(,[ \t\n\f\r]*((none|compensate|whitebalance|ghe|unsharp|fusion|ancuti)[ \t\n\f\r]*)?)*$"
    )]
    pub compare: Option<String>,
    /// Metres per count of integer (8/16-bit PNG, TIFF, .npy) ground truth: 0.001 for millimetres, 1/256 for KITTI-style
    /// files. Required for such files unless they carry aquadepth's own metadata (422 naming it otherwise).
    pub gt_scale: Option<f64>,
    /// Depth per count of an integer uploaded prediction; not needed for aquadepth's own png16 outputs, which state it
    /// (a value that contradicts the file's is a 422).
    pub pred_scale: Option<f64>,
    /// With `image`: the refinement of the predicted map, as `/depth`'s `refine` (`guided` default, `none`, `mask` with a
    /// `refine_mask` part).
    #[param(value_type = Option<crate::pipeline::Refine>)]
    pub refine: Option<String>,
    /// With `image`: guided-filter radius (default 4).
    #[param(minimum = 0, maximum = 1024)]
    pub gf_radius: Option<u32>,
    /// With `image`: guided-filter ε (default 0.01; 0.2 with `refine=mask`).
    #[param(exclusive_minimum = 0.0)]
    pub gf_eps: Option<f32>,
    /// With `image` and `points`: the frame `WIDTHxHEIGHT` of the points' coordinates (default: the image's pixels).
    #[param(pattern = "^[1-9][0-9]{0,3}[xX×][1-9][0-9]{0,3}$")]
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
    /// `alignment` (`{method, space, scale, shift, clipped_low, clipped_high, cap, capped}`: in inverse space `cap` is the
    /// far cap and `capped` the pixels scored at it) and `pred_convention`.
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
    Enhance(super::evaluate_enhance::EnhanceQuality),
}

/// What the query states about the uploaded files.
#[derive(Debug, Clone, Copy)]
struct Stated {
    gt_scale: Option<f64>,
    pred_scale: Option<f64>,
    pred_convention: Option<Convention>,
}

fn options_of(q: &EvaluateQuery) -> Result<(EvalOptions, Stated), ApiError> {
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
    let pred_convention = q
        .pred_convention
        .as_deref()
        .map(eval::parse_convention)
        .transpose()
        .map_err(Error::from)?;
    o.validate().map_err(Error::from)?;
    let scale = |v: Option<f64>, name: &str| -> Result<Option<f64>, ApiError> {
        match v {
            Some(s) if !(s.is_finite() && s > 0.0) => Err(ApiError::bad_parameter(format!(
                "{name} must be a finite number > 0, got {s}"
            ))),
            v => Ok(v),
        }
    };
    let stated = Stated {
        gt_scale: scale(q.gt_scale, "gt_scale")?,
        pred_scale: scale(q.pred_scale, "pred_scale")?,
        pred_convention,
    };
    Ok((o, stated))
}

/// `refine` with its guided-filter parameters checked (400 on a bad value).
fn refine_of(q: &EvaluateQuery) -> Result<Refine, ApiError> {
    let refine = match &q.refine {
        Some(r) => r.parse::<Refine>()?,
        None => Refine::default(),
    };
    let probe = DepthOptions {
        refine,
        guided: refine.params(q.gf_radius, q.gf_eps),
        ..DepthOptions::default()
    };
    probe.validate()?;
    Ok(refine)
}

pub(super) fn methods_of(list: &str) -> Result<Vec<Method>, ApiError> {
    let mut out = Vec::new();
    // ASCII whitespace only, so that the OpenAPI pattern of `compare` says exactly what passes.
    for name in list
        .split(',')
        .map(|s| s.trim_matches(|c: char| c.is_ascii_whitespace()))
        .filter(|s| !s.is_empty())
    {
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
    /// An uploaded prediction and its convention (stated, else the file's own, else metric).
    pred: Option<(DepthMap, Convention)>,
    image: Option<image::RgbImage>,
    /// The guide of `refine=mask`.
    refine_mask: Option<Arc<image::GrayImage>>,
}

fn decode_all(
    parts: BTreeMap<String, Bytes>,
    limits: DecodeLimits,
    stated: Stated,
) -> Result<Decoded, Error> {
    let labelled = |what: &'static str| {
        move |e: codec::CodecError| -> Error {
            let e = Error::from(e);
            Error::new(e.kind, format!("{what}: {}", e.detail))
        }
    };
    let gt_opts = DepthReadOptions {
        scale: stated.gt_scale,
        scale_param: "gt_scale",
        convention: Some(Convention::Metric),
        convention_param: "ground truth (which must be metric depth)",
    };
    let gt = codec::read_depth(&parts["ground_truth"], &gt_opts, &limits)
        .map_err(labelled("ground_truth"))?
        .map;
    let mask = parts
        .get("mask")
        .map(|b| codec::decode_mask(b, &limits))
        .transpose()
        .map_err(labelled("mask"))?;
    let pred_opts = DepthReadOptions {
        scale: stated.pred_scale,
        scale_param: "pred_scale",
        convention: stated.pred_convention,
        convention_param: "pred_convention",
    };
    let pred = parts
        .get("prediction")
        .map(|b| codec::read_depth(b, &pred_opts, &limits))
        .transpose()
        .map_err(labelled("prediction"))?
        .map(|f| (f.map, f.convention.unwrap_or(Convention::Metric)));
    let image = parts
        .get("image")
        .map(|b| codec::decode_rgb8(b, &limits))
        .transpose()
        .map_err(labelled("image"))?;
    let refine_mask = parts
        .get("refine_mask")
        .map(|b| codec::decode_guide_mask(b, &limits).map(Arc::new))
        .transpose()
        .map_err(labelled("refine_mask"))?;
    Ok(Decoded {
        gt,
        mask,
        pred,
        image,
        refine_mask,
    })
}

/// `POST /evaluate`
#[utoipa::path(
    post,
    path = "/evaluate",
    tag = "inference",
    summary = "Score a depth map against ground truth",
    description = "multipart/form-data with `ground_truth` (float32 TIFF, OpenEXR or float .npy in metres; integer PNG/TIFF/.npy × `gt_scale`) \
        and either `prediction` (a depth file; aquadepth's own png16/exr outputs state their convention and scale, so need no parameter) or `image` (the service predicts it with `model` \
        after `enhance`, or once per method of `compare`); optional `mask` (8-bit, non-zero = valid; must have the ground truth's \
        size, else 422). A prediction of another size is resized bilinearly to the ground truth (reported in `resized`). \
        Ground truth with no valid pixel, or a degenerate alignment fit, is a 422. \
        With `image` and `points` (as `/depth`), the service makes the metric map with `points_method` and scores it \
        in metres (`align=auto` is then `none`); the result adds `points` (used, rejected, dropped). \
        With `image` and `refine=mask`, the part `refine_mask` is the guide of the authors' mask-guided filter (as `/depth`'s `mask`; \
        the name `mask` is the ground truth's validity mask here). \
        With `kind=enhance` it scores enhancement instead: parts `image` and optional `reference` (same size, else 422); \
        each method of `compare` (or `enhance`; default `none`, the upload as it is) is applied and scored with PSNR and SSIM \
        against the reference (when sent), UIQM and UCIQE; the answer is an `EnhanceQuality` object.",
    params(EvaluateQuery),
    request_body(
        description = "Parts `ground_truth`, `prediction` | `image`, optional `mask`, optional `points` (with `image`), `refine_mask` (with `image` and `refine=mask`)",
        content((super::openapi::EvaluateForm = "multipart/form-data"))
    ),
    responses(
        (status = 200, description = "Metrics (one object), or with `compare` `{model, results: [one object per method]}`; \
            with `kind=enhance` an `EnhanceQuality` object `{kind, width, height, reference, results: {method: {psnr, ssim, uiqm, uciqe}}}`",
            content(
                (EvaluationResult = "application/json", example = json!({
                    "abs_rel": 0.12, "sq_rel": 0.05, "rmse": 0.4, "rmse_log": 0.15, "log10": 0.05, "silog": 14.2,
                    "delta1": 0.86, "delta2": 0.97, "delta3": 0.99, "valid_pixels": 307200, "resized": null,
                    "alignment": {"method": "scale-shift", "space": "inverse", "scale": 1.7, "shift": 0.1, "clipped_low": 0,
                        "clipped_high": 0, "cap": 12.5, "capped": 0},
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
    match q.kind.as_deref() {
        None | Some("depth") => {}
        Some("enhance") => {
            return super::evaluate_enhance::evaluate_enhance(state, q, req).await;
        }
        Some(other) => {
            return Err(ApiError::bad_parameter(format!(
                "unknown kind '{other}' (expected depth or enhance)"
            )));
        }
    }
    let (opts, stated) = options_of(&q)?;
    require_multipart(req.headers())?;
    super::depth::points_params(q.points_frame.as_deref(), q.points_method.as_deref())?;
    let mut parts = multipart_parts(
        req,
        &[
            "ground_truth",
            "prediction",
            "image",
            "mask",
            "points",
            "refine_mask",
        ],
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
    if !from_image
        && (q.compare.is_some()
            || q.model.is_some()
            || q.enhance.is_some()
            || q.refine.is_some()
            || q.gf_radius.is_some()
            || q.gf_eps.is_some())
    {
        return Err(ApiError::bad_parameter(
            "compare, model, enhance, refine, gf_radius and gf_eps apply only with an 'image' part",
        ));
    }
    let refine = refine_of(&q)?;
    refine.check_mask_given(parts.contains_key("refine_mask"), "refine_mask")?;
    let methods = match (&q.compare, &q.enhance) {
        (Some(list), _) => Some(methods_of(list)?),
        (None, Some(m)) => Some(vec![m.parse::<Method>().map_err(Error::from)?]),
        (None, None) => None,
    };
    let compare = q.compare.is_some();

    let services = state.services()?.clone();
    let limits = *services.limits();
    let decoded = state
        .on_cpu(move || decode_all(parts, limits, stated))
        .await?;
    let Decoded {
        gt,
        mask,
        pred,
        image,
        refine_mask,
    } = decoded;
    let gt = Arc::new(gt);
    let mask = Arc::new(mask);

    if let Some((pred, convention)) = pred {
        let opts = EvalOptions {
            pred_convention: convention,
            ..opts
        };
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
            refine,
            guided: refine.params(q.gf_radius, q.gf_eps),
            mask: refine_mask.clone(),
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
