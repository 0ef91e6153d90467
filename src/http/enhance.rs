//! `POST /enhance`: image in, enhanced image out (SPEC §1, §4), through
//! [`crate::pipeline::Services::enhance`].

use axum::extract::{Query, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::input::{ImageUpload, negotiate};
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
    /// Gaussian σ of the unsharp step and of `ancuti`'s sharpened input (default 2.0; finite, 0 ≤ σ ≤ 64).
    #[param(minimum = 0.0, maximum = 64.0, example = 2.0)]
    pub sigma: Option<f32>,
    /// Compensate the blue channel too (default true).
    pub compensate_blue: Option<bool>,
    /// Output format; overrides `Accept` (default `png`).
    #[param(value_type = Option<ImageFormat>)]
    pub format: Option<String>,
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
    h
}

/// `POST /enhance`
#[utoipa::path(
    post,
    path = "/enhance",
    tag = "inference",
    summary = "Enhance an underwater image",
    description = "Restores colour and contrast with the paper's pipeline (compensate → white balance → GHE | unsharp → fusion), \
        stopping at `method`; `ancuti` is the full multi-scale fusion of Ancuti et al. 2018 (see docs/enhancement.md). The image is the raw body (`image/png`, `image/jpeg`, `image/tiff`, `image/webp`, or \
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
            (super::openapi::ImageForm = "multipart/form-data"),
        )
    ),
    responses(
        (status = 200, description = "The enhanced image, same size as the input",
            content((super::openapi::Binary = "image/png"), (super::openapi::Binary = "image/jpeg")),
            headers(
                ("Server-Timing" = String, description = "Stage durations in ms: `decode;dur=…, enhance;dur=…, preprocess;dur=…, queue;dur=…, infer;dur=…, postprocess;dur=…, encode;dur=…`"),
                ("X-Enhance-Method" = String, description = "The method applied"),
                ("Vary" = String, description = "`Accept`"),
            )
        ),
    )
)]
pub async fn enhance(
    State(state): State<AppState>,
    Query(q): Query<EnhanceQuery>,
    headers: HeaderMap,
    ImageUpload(bytes): ImageUpload,
) -> Result<Response, ApiError> {
    let params = params_of(&q)?;
    let format = image_format(q.format.as_deref(), &headers)?;
    let out = state.services()?.enhance(bytes, params, format).await?;
    let headers = response_headers(&out, params.method);
    let mut res = out.bytes.into_response();
    res.headers_mut().extend(headers);
    res.headers_mut()
        .insert(header::VARY, HeaderValue::from_static("accept"));
    Ok(res)
}
