//! `POST /depth`: image in, depth map out (SPEC §2, §4), through
//! [`crate::pipeline::Services::depth`]. The response says what the map is: `X-Model`,
//! `X-Depth-Convention`, `X-Depth-Min`/`X-Depth-Max`, `X-Depth-Scale` (png16) and
//! `Server-Timing`.
//!
//! With a `points` part (multipart with `image` and `points`, SPEC §7) the map is metric:
//! metres, convention `metric`, png16 at 0.001 m per count (`X-Depth-Scale: 65.535`), plus
//! `X-Points-Used`, `X-Points-Rejected` and `X-Points-Method`.

use axum::extract::{FromRequest, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::enhance::server_timing;
use super::headers::{DepthHeaders, SERVER_TIMING};
use super::input::{ImageUpload, media_type, multipart_parts, negotiate};
use super::problem::ApiError;
use super::state::AppState;
use crate::codec::DepthFormat;
use crate::depth::metric::PointsMethod;
use crate::depth::points::Frame;
use crate::enhance::{EnhanceParams, Method};
use crate::pipeline::{DepthOptions, DepthResponse, OutputSize, PointsInput, Refine};

/// Query of `POST /depth`.
#[derive(Debug, Clone, Default, Deserialize, Serialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct DepthQuery {
    /// Model name (see `/models`); default: the configured default model, `prior` when none.
    #[param(example = "prior")]
    pub model: Option<String>,
    /// Enhancement applied before the model: a method name or `none` (default `fusion`).
    #[param(value_type = Option<Method>)]
    pub enhance: Option<String>,
    /// Gaussian σ of the enhancement's unsharp step (default 2.0; 0 ≤ σ ≤ 64).
    #[param(minimum = 0.0, maximum = 64.0)]
    pub sigma: Option<f32>,
    /// Refinement: `guided` (default: guided filter with the image's I channel), `none`, or `mask` (the UDepth
    /// authors' refinement: guided filter with the uploaded `mask` part as guide; see docs/depth.md).
    #[param(value_type = Option<Refine>)]
    pub refine: Option<String>,
    /// Guided-filter radius in pixels at the model's resolution (default 4; at most 1024).
    #[param(minimum = 0, maximum = 1024)]
    pub gf_radius: Option<u32>,
    /// Guided-filter regularisation ε (finite, > 0): default 0.01 with `refine=guided` (guide in [0, 1]), 0.2 with
    /// `refine=mask` (guide in 0–255, the authors' value).
    #[param(exclusive_minimum = 0.0)]
    pub gf_eps: Option<f32>,
    /// Encoding; overrides `Accept` (default `png16`).
    #[param(value_type = Option<DepthFormat>)]
    pub format: Option<String>,
    /// `input` (default: the uploaded image's size) or `model` (the model's native output size).
    #[param(value_type = Option<OutputSize>)]
    pub size: Option<String>,
    /// With a `points` part: the frame `WIDTHxHEIGHT` the points' row/column are in (default: the uploaded image's pixels).
    #[param(pattern = "^[1-9][0-9]{0,3}[xX×][1-9][0-9]{0,3}$")]
    pub points_frame: Option<String>,
    /// With a `points` part: `robust` (default), `global` or `points-only`.
    #[param(value_type = Option<PointsMethodName>)]
    pub points_method: Option<String>,
}

/// multipart/form-data upload of `/depth`.
#[derive(utoipa::ToSchema, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct DepthForm {
    /// The image (PNG, JPEG, TIFF or WebP).
    #[schema(value_type = String, format = Binary)]
    image: Vec<u8>,
    /// Optional range points for a metric map: CSV `row,column,depth` (header required) or JSON
    /// `[{"row": r, "column": c, "depth": d}]`, row/column in pixels of `points_frame`, depth in metres.
    #[schema(value_type = Option<String>, format = Binary)]
    points: Option<Vec<u8>>,
    /// With `refine=mask` (and only then): the guide, an 8-bit salient-object mask of the frame (PNG/JPEG/TIFF/WebP;
    /// grey as it is, RGB reduced to BT.601 luma; 16-bit or float is a 422). Another size is resized to the model's
    /// native resolution (bilinear) and reported in `X-Mask-Resized-From`.
    #[schema(value_type = Option<String>, format = Binary)]
    mask: Option<Vec<u8>>,
}

/// Metric-depth methods (SPEC §7).
#[derive(utoipa::ToSchema)]
#[schema(rename_all = "kebab-case")]
#[allow(dead_code)]
pub enum PointsMethodName {
    Robust,
    Global,
    PointsOnly,
}

/// `points_frame` and `points_method` parsed (400 on a bad value).
pub fn points_params(
    points_frame: Option<&str>,
    points_method: Option<&str>,
) -> Result<(Option<Frame>, Option<PointsMethod>), ApiError> {
    let frame = points_frame
        .map(|f| f.parse::<Frame>())
        .transpose()
        .map_err(crate::error::Error::from)?;
    let method = points_method
        .map(|m| m.parse::<PointsMethod>())
        .transpose()
        .map_err(crate::error::Error::from)?;
    Ok((frame, method))
}

/// The points options of a query with the points bytes: parsed points, frame, method. Without
/// points, `points_frame`/`points_method` are a 400 (they would be silently ignored).
pub fn points_of(
    points_frame: Option<&str>,
    points_method: Option<&str>,
    bytes: Option<&[u8]>,
) -> Result<Option<PointsInput>, ApiError> {
    let (frame, method) = points_params(points_frame, points_method)?;
    let Some(bytes) = bytes else {
        if frame.is_some() || method.is_some() {
            return Err(ApiError::bad_parameter(
                "points_frame and points_method apply only with a 'points' part",
            ));
        }
        return Ok(None);
    };
    let points = crate::depth::points::parse(bytes).map_err(crate::error::Error::from)?;
    Ok(Some(PointsInput {
        points,
        frame,
        method: method.unwrap_or_default(),
    }))
}

/// The pipeline options of a query (400 on a bad value).
pub fn options_of(q: &DepthQuery) -> Result<DepthOptions, ApiError> {
    let mut opts = DepthOptions {
        model: q.model.clone(),
        ..DepthOptions::default()
    };
    let mut enhance = EnhanceParams::default();
    if let Some(m) = &q.enhance {
        enhance.method = m
            .parse::<Method>()
            .map_err(|e| ApiError::from(crate::error::Error::from(e)))?;
    }
    if let Some(s) = q.sigma {
        enhance.sigma = s;
    }
    opts.enhance = enhance;
    if let Some(r) = &q.refine {
        opts.refine = r.parse::<Refine>()?;
    }
    opts.guided = opts.refine.params(q.gf_radius, q.gf_eps);
    if let Some(s) = &q.size {
        opts.size = s.parse::<OutputSize>()?;
    }
    opts.validate()?;
    Ok(opts)
}

/// `format` wins over `Accept` (`image/png` → png16, `image/x-exr`, `application/x-npy`;
/// the colour map is only asked for by name since it shares `image/png`).
pub fn depth_format(q: Option<&str>, headers: &HeaderMap) -> Result<DepthFormat, ApiError> {
    match q {
        Some("png16") => Ok(DepthFormat::Png16),
        Some("exr") => Ok(DepthFormat::Exr),
        Some("npy") => Ok(DepthFormat::Npy),
        Some("colormap") => Ok(DepthFormat::Colormap),
        Some(other) => Err(ApiError::bad_parameter(format!(
            "unknown format '{other}' (expected png16, exr, npy or colormap)"
        ))),
        None => Ok(negotiate(
            headers,
            &[
                ("image/png", DepthFormat::Png16),
                ("image/x-exr", DepthFormat::Exr),
                ("application/x-npy", DepthFormat::Npy),
            ],
        )),
    }
}

/// The headers describing a depth map (`Content-Type`, `X-Model`, `X-Depth-*`,
/// `Server-Timing`): what `/depth` answers with and what `/stream` sends in its frame messages.
pub fn response_headers(out: &DepthResponse) -> HeaderMap {
    let mut h = HeaderMap::new();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(out.content_type),
    );
    DepthHeaders::of(&out.info, out.format).write(&mut h);
    h.insert(SERVER_TIMING, server_timing(&out.timings));
    h
}

/// `POST /depth`
#[utoipa::path(
    post,
    path = "/depth",
    tag = "inference",
    summary = "Estimate a dense depth map",
    description = "Enhancement (`enhance`, default `fusion`) → model (`prior` = UDepth's domain projection computed natively; \
        other names are ONNX models, see `/models`) → guided-filter refinement → bilinear resize to `size`. \
        The map is `inverse-relative` (larger = nearer) for UDepth and the prior; the response headers state the \
        convention and range, and values are never flipped or rescaled silently. png16: `u16 = round(clamp(d / X-Depth-Scale, 0, 1)·65535)`. \
        With a `points` part (multipart `image` + `points`: CSV with the header `row,column,depth` or JSON `[{\"row\", \"column\", \"depth\"}]`, \
        depth in metres) the map is metric (metres, larger = farther; png16 at 0.001 m per count, `X-Depth-Scale` 65.535), made by `points_method`; \
        points that are non-finite, non-positive or outside `points_frame` are dropped; too few usable points is a 422. \
        With `refine=mask` (multipart `image` + `mask`) the map is refined the UDepth authors' way: \
        `GF(mask, 255·d/max d, gf_radius, gf_eps)·max d/255` (cv2.ximgproc.guidedFilter semantics, defaults 4 and 0.2); \
        no mask is a 400 naming `mask`, a mask that is not 8-bit a 422.",
    params(DepthQuery),
    request_body(
        description = "The image: raw bytes with an image Content-Type, or multipart/form-data with the field `image`",
        content(
            (super::openapi::Binary = "image/png"),
            (super::openapi::Binary = "image/jpeg"),
            (super::openapi::Binary = "image/tiff"),
            (super::openapi::Binary = "image/webp"),
            (DepthForm = "multipart/form-data"),
        )
    ),
    responses(
        (status = 200, description = "The depth map: png16 (16-bit gray PNG) or colormap (8-bit RGB PNG, inferno) as image/png, \
            exr (float32 channel `Z`) as image/x-exr, npy (little-endian float32, shape (H, W)) as application/x-npy",
            content(
                (super::openapi::Binary = "image/png"),
                (super::openapi::Binary = "image/x-exr"),
                (super::openapi::Binary = "application/x-npy"),
            ),
            headers(
                ("X-Model" = String, description = "The model that produced the map"),
                ("X-Depth-Convention" = String, description = "`inverse-relative` (larger = nearer) or `metric` (metres)"),
                ("X-Depth-Min" = f32, description = "Smallest finite value of the map"),
                ("X-Depth-Max" = f32, description = "Largest finite value of the map"),
                ("X-Depth-Scale" = f32, description = "png16 only: the value that maps to 65535"),
                ("X-Depth-Width" = u32, description = "Width of the map"),
                ("X-Depth-Height" = u32, description = "Height of the map"),
                ("X-Points-Used" = u32, description = "With points: the points the metric map rests on"),
                ("X-Points-Rejected" = u32, description = "With points: usable points rejected as outliers"),
                ("X-Points-Dropped" = u32, description = "With points: points dropped before the method (non-finite, depth ≤ 0, outside the frame)"),
                ("X-Points-Method" = String, description = "With points: the method used"),
                ("X-Mask-Resized-From" = String, description = "`refine=mask` with a mask of another size than the model's native map: the mask's own `WIDTHxHEIGHT`"),
                ("Server-Timing" = String, description = "Stage durations in ms: `decode;dur=…, enhance;dur=…, preprocess;dur=…, queue;dur=…, infer;dur=…, postprocess;dur=…, encode;dur=…`"),
                ("Vary" = String, description = "`Accept`"),
            )
        ),
    )
)]
pub async fn depth(
    State(state): State<AppState>,
    Query(q): Query<DepthQuery>,
    req: Request,
) -> Result<Response, ApiError> {
    let headers = req.headers().clone();
    let opts = options_of(&q)?;
    let format = depth_format(q.format.as_deref(), &headers)?;
    // Bad values are refused before the body is read.
    points_params(q.points_frame.as_deref(), q.points_method.as_deref())?;
    let (bytes, points_bytes, mask_bytes) =
        if media_type(&headers).as_deref() == Some("multipart/form-data") {
            let mut parts = multipart_parts(req, &["image", "points", "mask"]).await?;
            let points = parts.remove("points");
            let mask = parts.remove("mask");
            let image = parts.remove("image").ok_or_else(|| {
                ApiError::bad_parameter(if points.is_some() || mask.is_some() {
                    "the multipart body has no 'image' part"
                } else {
                    "the multipart body has no field named 'image'"
                })
            })?;
            (image, points, mask)
        } else {
            if opts.refine == Refine::Mask {
                // Refused before the body is read: a raw image body cannot carry the mask.
                return Err(ApiError::bad_parameter(format!(
                    "{}; send multipart/form-data with parts 'image' and 'mask'",
                    crate::pipeline::NEEDS_MASK
                )));
            }
            (ImageUpload::from_request(req, &()).await?.0, None, None)
        };
    let mut opts = opts;
    let services = state.services()?;
    // Refused before the mask is decoded.
    opts.refine.check_mask_given(mask_bytes.is_some(), "mask")?;
    if let Some(m) = mask_bytes {
        opts.mask = Some(services.decode_guide_mask(m).await?);
    }
    let points = points_of(
        q.points_frame.as_deref(),
        q.points_method.as_deref(),
        points_bytes.as_deref(),
    )?;
    let (out, report) = match &points {
        Some(p) => {
            let (out, report) = services.depth_metric(bytes, &opts, p, format).await?;
            (out, Some(report))
        }
        None => (services.depth(bytes, &opts, format).await?, None),
    };
    let headers = response_headers(&out);
    let mut res = out.bytes.into_response();
    res.headers_mut().extend(headers);
    let h = res.headers_mut();
    if let Some([w, h0]) = out.info.mask_resized_from {
        h.insert(
            "x-mask-resized-from",
            HeaderValue::from_str(&format!("{w}x{h0}")).expect("digits and x"),
        );
    }
    if let Some(r) = report {
        h.insert("x-points-used", HeaderValue::from(r.used));
        h.insert("x-points-rejected", HeaderValue::from(r.rejected));
        h.insert("x-points-dropped", HeaderValue::from(r.dropped.total()));
        h.insert("x-points-method", HeaderValue::from_static(r.method.name()));
    }
    h.insert(header::VARY, HeaderValue::from_static("accept"));
    Ok(res)
}
