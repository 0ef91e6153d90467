//! `POST /enhance`: image in, enhanced image out (SPEC §1, §4), through
//! [`crate::pipeline::Services::enhance`].
//!
//! `method=seathru` (SPEC §8) takes exactly one range source: a multipart `depth` part (a
//! metric map) or `points` part beside `image`, or the query's `range_min`/`range_max`; it
//! answers with `X-Restore-Source` (`depth`, `points` or `relative`) and `X-Restore-Fit`
//! (the fit and range report as compact JSON), through [`crate::pipeline::Services::restore`].

use axum::extract::{FromRequest, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::input::{ImageUpload, media_type, multipart_parts, negotiate};
use super::problem::ApiError;
use super::state::AppState;
use crate::codec::ImageFormat;
use crate::enhance::{EnhanceParams, Method};
use crate::pipeline::Encoded;

/// Query of `POST /enhance`.
#[derive(Debug, Clone, Default, Deserialize, Serialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct EnhanceQuery {
    /// Where the pipeline stops (default `fusion`).
    #[param(value_type = Option<Method>)]
    pub method: Option<String>,
    /// Gaussian σ of the unsharp step and of `ancuti2018`'s sharpened input (default 2.0; finite, 0 ≤ σ ≤ 64).
    #[param(minimum = 0.0, maximum = 64.0, example = 2.0)]
    pub sigma: Option<f32>,
    /// Compensate the blue channel too (default true; `ancuti` always compensates red only).
    pub compensate_blue: Option<bool>,
    /// Output format; overrides `Accept` (default `png`).
    #[param(value_type = Option<ImageFormat>)]
    pub format: Option<String>,
    /// `seathru` with the model's relative map: the nearest range in metres (with `range_max`).
    #[param(exclusive_minimum = 0.0, maximum = 1000.0)]
    pub range_min: Option<f32>,
    /// `seathru` with the model's relative map: the farthest range in metres (with `range_min`).
    #[param(exclusive_minimum = 0.0, maximum = 1000.0)]
    pub range_max: Option<f32>,
    /// `seathru` with an integer `depth` part that has no aquadepth metadata: metres per count.
    #[param(exclusive_minimum = 0.0)]
    pub depth_scale: Option<f64>,
    /// `seathru` with a `points` part: the frame `WIDTHxHEIGHT` of the points' row/column.
    #[param(pattern = "^[1-9][0-9]{0,3}[xX×][1-9][0-9]{0,3}$")]
    pub points_frame: Option<String>,
    /// `seathru` with a `points` part: `robust` (default), `global` or `points-only`.
    #[param(value_type = Option<super::depth::PointsMethodName>)]
    pub points_method: Option<String>,
}

/// multipart/form-data upload of `/enhance`.
#[derive(utoipa::ToSchema, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct EnhanceForm {
    /// The image (PNG, JPEG, TIFF or WebP).
    #[schema(value_type = String, format = Binary)]
    image: Vec<u8>,
    /// `seathru` only: a metric depth map of the frame (EXR, float TIFF, .npy in metres, or a png16 with aquadepth metadata or `depth_scale`); another size is resized to the image.
    #[schema(value_type = Option<String>, format = Binary)]
    depth: Option<Vec<u8>>,
    /// `seathru` only: range points, CSV `row,column,depth` (header required) or JSON `[{"row": r, "column": c, "depth": d}]`, depth in metres.
    #[schema(value_type = Option<String>, format = Binary)]
    points: Option<Vec<u8>>,
}

/// The parameters of a query (400 on a bad value).
pub fn params_of(q: &EnhanceQuery) -> Result<EnhanceParams, ApiError> {
    let mut p = EnhanceParams::default();
    if let Some(m) = &q.method {
        p.method = m
            .parse::<Method>()
            .map_err(|e| ApiError::from(crate::error::Error::from(e)))?;
    }
    if let Some(s) = q.sigma {
        p.sigma = s;
    }
    if let Some(b) = q.compensate_blue {
        p.compensate_blue = b;
    }
    p.validate()
        .map_err(|e| ApiError::from(crate::error::Error::from(e)))?;
    Ok(p)
}

/// `format` wins over `Accept`.
pub fn image_format(q: Option<&str>, headers: &HeaderMap) -> Result<ImageFormat, ApiError> {
    match q {
        Some("png") => Ok(ImageFormat::Png),
        Some("jpeg") | Some("jpg") => Ok(ImageFormat::Jpeg),
        Some(other) => Err(ApiError::bad_parameter(format!(
            "unknown format '{other}' (expected png or jpeg)"
        ))),
        None => Ok(negotiate(
            headers,
            &[
                ("image/png", ImageFormat::Png),
                ("image/jpeg", ImageFormat::Jpeg),
            ],
        )),
    }
}

/// `Server-Timing` value from pipeline timings: `name;dur=ms` for every stage, in pipeline
/// order (0 for a stage the request did not have), so clients can parse a fixed set.
pub fn server_timing(t: &crate::pipeline::Timings) -> HeaderValue {
    let text = t
        .entries()
        .iter()
        .map(|(name, d)| format!("{name};dur={:.3}", d.as_secs_f64() * 1e3))
        .collect::<Vec<_>>()
        .join(", ");
    HeaderValue::from_str(&text).unwrap_or_else(|_| HeaderValue::from_static(""))
}

/// The headers describing an enhanced image (`Content-Type`, `Server-Timing`,
/// `X-Enhance-Method`): what `/enhance` answers with and what `/stream` sends in its frame
/// messages.
pub fn response_headers(out: &Encoded, method: Method) -> HeaderMap {
    response_headers_with(out, method, None)
}

/// [`response_headers`] plus, for `seathru`, `X-Restore-Source` and `X-Restore-Fit`.
pub fn response_headers_with(
    out: &Encoded,
    method: Method,
    fit: Option<&crate::pipeline::RestoreFit>,
) -> HeaderMap {
    let mut h = HeaderMap::new();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(out.content_type),
    );
    h.insert(super::headers::SERVER_TIMING, server_timing(&out.timings));
    h.insert(
        super::headers::X_ENHANCE_METHOD,
        HeaderValue::from_static(method.name()),
    );
    if let Some(fit) = fit {
        h.insert("x-restore-source", HeaderValue::from_static(fit.source));
        if let Ok(v) = HeaderValue::from_str(&fit.json) {
            h.insert("x-restore-fit", v);
        }
    }
    h
}

/// `POST /enhance`
#[utoipa::path(
    post,
    path = "/enhance",
    tag = "inference",
    summary = "Enhance an underwater image",
    description = "Restores colour and contrast with the paper's pipeline (compensate → white balance → GHE | unsharp → fusion), \
        stopping at `method`. Without range, `ancuti` is the best choice: Ancuti et al. 2018's colour balance (red-only compensation, a gentler white balance), \
        0.6–0.9 dB over `whitebalance` on both shared voted-reference sets (UIEB and LSUI; docs/enhancement.md has the tables and how its constants were chosen); \
        `ancuti2018` is that paper's full multi-scale fusion (more local contrast, lower PSNR against voted references). \
        `seathru` restores colour physically from the range (SPEC §8): give exactly one of a multipart `depth` part (metric map), a `points` part (range points), \
        or `range_min` and `range_max` (metres, for the model's relative map, labelled approximate); without one it is a 422 naming them. The image is the raw body (`image/png`, `image/jpeg`, `image/tiff`, `image/webp`, or \
        `application/octet-stream`, `application/x-www-form-urlencoded` as curl sends it, or no `Content-Type`; the format is sniffed from the bytes) or the multipart field `image`. The output format is \
        `format`, else negotiated from `Accept` (`image/png` default, `image/jpeg`).",
    params(EnhanceQuery),
    request_body(
        description = "The image: raw bytes with an image Content-Type, or multipart/form-data with the field `image`",
        content(
            (super::openapi::Binary = "image/png"),
            (super::openapi::Binary = "image/jpeg"),
            (super::openapi::Binary = "image/tiff"),
            (super::openapi::Binary = "image/webp"),
            (EnhanceForm = "multipart/form-data"),
        )
    ),
    responses(
        (status = 200, description = "The enhanced image, same size as the input",
            content((super::openapi::Binary = "image/png"), (super::openapi::Binary = "image/jpeg")),
            headers(
                ("Server-Timing" = String, description = "Stage durations in ms: `decode;dur=…, enhance;dur=…, preprocess;dur=…, queue;dur=…, infer;dur=…, postprocess;dur=…, encode;dur=…`"),
                ("X-Enhance-Method" = String, description = "The method applied"),
                ("X-Restore-Source" = String, description = "`seathru` only: the range source, `depth`, `points` or `relative` (approximate)"),
                ("X-Restore-Fit" = String, description = "`seathru` only: compact JSON of the fit (`b_inf`, `beta_b`, `j_prime`, `beta_d_prime`, `beta_d` [min, max] per channel, `beta_d_curve`, `gains`, `range`, `valid_fraction`, `fallback`) and the range report (`source`: its kind, `approximate`, `resized_from`, `points`)"),
                ("Vary" = String, description = "`Accept`"),
            )
        ),
    )
)]
pub async fn enhance(
    State(state): State<AppState>,
    Query(q): Query<EnhanceQuery>,
    req: Request,
) -> Result<Response, ApiError> {
    let headers = req.headers().clone();
    let params = params_of(&q)?;
    let format = image_format(q.format.as_deref(), &headers)?;
    // Range parameters are checked before the body is read.
    let pair = crate::restore::range_pair(q.range_min, q.range_max)?;
    super::depth::points_params(q.points_frame.as_deref(), q.points_method.as_deref())?;
    if let Some(s) = q.depth_scale
        && !(s.is_finite() && s > 0.0)
    {
        return Err(ApiError::bad_parameter(format!(
            "depth_scale must be a finite number > 0 (metres per count), got {s}"
        )));
    }
    let seathru = params.method == Method::Seathru;
    let ranged = pair.is_some()
        || q.depth_scale.is_some()
        || q.points_frame.is_some()
        || q.points_method.is_some();
    if !seathru && ranged {
        return Err(ApiError::bad_parameter(
            "range_min, range_max, depth_scale, points_frame and points_method apply only to method=seathru",
        ));
    }
    let (bytes, depth, points) = if media_type(&headers).as_deref() == Some("multipart/form-data") {
        let mut parts = multipart_parts(req, &["image", "depth", "points"]).await?;
        let image = parts.remove("image").ok_or_else(|| {
            ApiError::bad_parameter("the multipart body has no field named 'image'")
        })?;
        (image, parts.remove("depth"), parts.remove("points"))
    } else {
        (ImageUpload::from_request(req, &()).await?.0, None, None)
    };
    let services = state.services()?;
    if !seathru {
        if depth.is_some() || points.is_some() {
            return Err(ApiError::bad_parameter(
                "'depth' and 'points' parts apply only to method=seathru",
            ));
        }
        let out = services.enhance(bytes, params, format).await?;
        return Ok(image_response(out, params.method, None));
    }
    let points = super::depth::points_of(
        q.points_frame.as_deref(),
        q.points_method.as_deref(),
        points.as_deref(),
    )?;
    let range =
        crate::restore::RangeInput::choose(depth.map(|d| (d, q.depth_scale)), points, pair)?;
    let (out, fit) = services.restore(bytes, range, format, None).await?;
    Ok(image_response(out, params.method, Some(fit)))
}

/// The image answer of `/enhance`, with the restoration's headers for `seathru`.
fn image_response(
    out: Encoded,
    method: Method,
    fit: Option<crate::pipeline::RestoreFit>,
) -> Response {
    let headers = response_headers_with(&out, method, fit.as_ref());
    let mut res = out.bytes.into_response();
    res.headers_mut().extend(headers);
    res.headers_mut()
        .insert(header::VARY, HeaderValue::from_static("accept"));
    res
}
