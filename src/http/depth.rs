//! `POST /depth`: image in, depth map out (SPEC §2, §4), through
//! [`crate::pipeline::Services::depth`]. The response says what the map is: `X-Model`,
//! `X-Depth-Convention`, `X-Depth-Min`/`X-Depth-Max`, `X-Depth-Scale` (png16) and
//! `Server-Timing`.

use axum::extract::{Query, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::enhance::server_timing;
use super::headers::{DepthHeaders, SERVER_TIMING};
use super::input::{ImageUpload, negotiate};
use super::problem::ApiError;
use super::state::AppState;
use crate::codec::DepthFormat;
use crate::enhance::{EnhanceParams, Method};
use crate::pipeline::{DepthOptions, DepthResponse, OutputSize, Refine};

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
    /// Refinement: guided filter (default) or none.
    #[param(value_type = Option<Refine>)]
    pub refine: Option<String>,
    /// Guided-filter radius in pixels at the model's resolution (default 4; at most 1024).
    #[param(minimum = 0, maximum = 1024)]
    pub gf_radius: Option<u32>,
    /// Guided-filter regularisation ε (default 0.01; finite, > 0).
    #[param(exclusive_minimum = 0.0)]
    pub gf_eps: Option<f32>,
    /// Encoding; overrides `Accept` (default `png16`).
    #[param(value_type = Option<DepthFormat>)]
    pub format: Option<String>,
    /// `input` (default: the uploaded image's size) or `model` (the model's native output size).
    #[param(value_type = Option<OutputSize>)]
    pub size: Option<String>,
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
    if let Some(r) = q.gf_radius {
        opts.guided.radius = r;
    }
    if let Some(e) = q.gf_eps {
        opts.guided.eps = e;
    }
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
        convention and range, and values are never flipped or rescaled silently. png16: `u16 = round(clamp(d / X-Depth-Scale, 0, 1)·65535)`.",
    params(DepthQuery),
    request_body(
        description = "The image: raw bytes with an image Content-Type, or multipart/form-data with the field `image`",
        content(
            (super::openapi::Binary = "image/png"),
            (super::openapi::Binary = "image/jpeg"),
            (super::openapi::Binary = "image/tiff"),
            (super::openapi::Binary = "image/webp"),
            (super::openapi::Binary = "application/octet-stream"),
            (super::openapi::ImageForm = "multipart/form-data"),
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
                ("Server-Timing" = String, description = "Stage durations in ms: `decode;dur=…, enhance;dur=…, preprocess;dur=…, queue;dur=…, infer;dur=…, postprocess;dur=…, encode;dur=…`"),
                ("Vary" = String, description = "`Accept`"),
            )
        ),
    )
)]
pub async fn depth(
    State(state): State<AppState>,
    Query(q): Query<DepthQuery>,
    headers: HeaderMap,
    ImageUpload(bytes): ImageUpload,
) -> Result<Response, ApiError> {
    let opts = options_of(&q)?;
    let format = depth_format(q.format.as_deref(), &headers)?;
    let out = state.services()?.depth(bytes, &opts, format).await?;
    let headers = response_headers(&out);
    let mut res = out.bytes.into_response();
    res.headers_mut().extend(headers);
    res.headers_mut()
        .insert(header::VARY, HeaderValue::from_static("accept"));
    Ok(res)
}
