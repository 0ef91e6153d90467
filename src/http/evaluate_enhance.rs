//! `POST /evaluate?kind=enhance`: enhancement quality of one image (SPEC §3 "Enhancement
//! quality"). Multipart parts `image` and optional `reference`; each method of `compare` (or
//! the one `enhance` method; default `none`, the upload as it is) is run and scored with
//! [`crate::eval::quality`]: PSNR and SSIM against the reference when one is sent, UIQM and
//! UCIQE always. Decoding, enhancement and scoring run on the CPU pool.

use axum::Json;
use axum::extract::Request;
use serde::Serialize;
use serde::ser::SerializeMap;

use super::evaluate::{EvaluateQuery, EvaluateResponse};
use super::input::{multipart_parts, require_multipart};
use super::problem::ApiError;
use super::state::AppState;
use crate::codec;
use crate::enhance::{EnhanceParams, Method};
use crate::error::Error;
use crate::eval::quality::{self, QualityScores};

/// What `/evaluate` scores (`kind`).
#[derive(utoipa::ToSchema)]
#[schema(rename_all = "lowercase")]
#[allow(dead_code)]
pub enum KindName {
    Depth,
    Enhance,
}

/// Scores per method, in the order asked for (a JSON object keyed by method).
#[derive(Debug)]
pub struct MethodScores(pub Vec<(Method, QualityScores)>);

impl Serialize for MethodScores {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (method, q) in &self.0 {
            m.serialize_entry(method.name(), q)?;
        }
        m.end()
    }
}

/// The answer of `/evaluate?kind=enhance`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[schema(example = json!({
    "kind": "enhance", "width": 640, "height": 480, "reference": true,
    "results": {
        "none": {"psnr": 14.41, "ssim": 0.8475, "uiqm": 1.92, "uciqe": 21.3},
        "ancuti": {"psnr": 23.99, "ssim": 0.959, "uiqm": 0.654, "uciqe": 30.3}
    }
}))]
pub struct EnhanceQuality {
    /// Always `enhance`.
    pub kind: &'static str,
    pub width: u32,
    pub height: u32,
    /// Whether a `reference` part was sent (then every result has `psnr` and `ssim`).
    pub reference: bool,
    /// `{"<method>": {"psnr", "ssim", "uiqm", "uciqe"}}` in the order asked for; `psnr` is
    /// `null` when the result equals the reference (infinite PSNR).
    #[schema(value_type = Object)]
    pub results: MethodScores,
}

/// The query parameters that only apply to depth scoring.
fn depth_only(q: &EvaluateQuery) -> Option<&'static str> {
    [
        ("align", q.align.is_some()),
        ("min_depth", q.min_depth.is_some()),
        ("max_depth", q.max_depth.is_some()),
        ("pred_convention", q.pred_convention.is_some()),
        ("model", q.model.is_some()),
        ("gt_scale", q.gt_scale.is_some()),
        ("pred_scale", q.pred_scale.is_some()),
    ]
    .into_iter()
    .find_map(|(name, given)| given.then_some(name))
}

/// `POST /evaluate` with `kind=enhance` (see [`super::evaluate::evaluate`]).
pub async fn evaluate_enhance(
    state: AppState,
    q: EvaluateQuery,
    req: Request,
) -> Result<Json<EvaluateResponse>, ApiError> {
    if let Some(name) = depth_only(&q) {
        return Err(ApiError::bad_parameter(format!(
            "{name} applies only to kind=depth"
        )));
    }
    let methods = match (&q.compare, &q.enhance) {
        (Some(list), _) => super::evaluate::methods_of(list)?,
        (None, Some(m)) => vec![m.parse::<Method>().map_err(Error::from)?],
        (None, None) => vec![Method::None],
    };
    require_multipart(req.headers())?;
    let mut parts = multipart_parts(req, &["image", "reference"]).await?;
    let Some(image) = parts.remove("image") else {
        return Err(ApiError::bad_parameter(
            "kind=enhance needs an 'image' part (and optionally a 'reference')",
        ));
    };
    let reference = parts.remove("reference");
    let limits = *state.services()?.limits();
    let out = state
        .on_cpu(move || {
            let labelled = |what: &'static str| {
                move |e: codec::CodecError| -> Error {
                    let e = Error::from(e);
                    Error::new(e.kind, format!("{what}: {}", e.detail))
                }
            };
            let img = codec::decode_rgb8(&image, &limits).map_err(labelled("image"))?;
            let reference = reference
                .map(|b| codec::decode_rgb8(&b, &limits))
                .transpose()
                .map_err(labelled("reference"))?;
            let mut results = Vec::with_capacity(methods.len());
            for method in methods {
                let params = EnhanceParams {
                    method,
                    ..EnhanceParams::default()
                };
                let enhanced = crate::enhance::enhance(&img, &params)?;
                let scores = quality::score(&enhanced, reference.as_ref())?;
                results.push((method, scores));
            }
            Ok(EnhanceQuality {
                kind: "enhance",
                width: img.width(),
                height: img.height(),
                reference: reference.is_some(),
                results: MethodScores(results),
            })
        })
        .await?;
    Ok(Json(EvaluateResponse::Enhance(out)))
}
