//! The OpenAPI 3.1 document (utoipa) and the Swagger UI at `/docs` (vendored assets, no CDN).
//!
//! Operations come from the `#[utoipa::path]` attributes on the handlers; `CommonResponses`
//! adds what every operation shares — the problem+json error responses each can return, the
//! `x-request-id` response header, and bearer security — so they are written once.
//! The committed `openapi/openapi.json` is [`document_json`]'s output; regenerate it with
//! `cargo run -- openapi -o openapi/openapi.json` (a test fails when they differ).

use utoipa::openapi::header::HeaderBuilder;
use utoipa::openapi::response::ResponseBuilder;
use utoipa::openapi::schema::{AnyOf, Schema};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme};
use utoipa::openapi::{ContentBuilder, ObjectBuilder, OpenApi as OpenApiDoc, Ref, RefOr, Type};
use utoipa::{Modify, OpenApi};

use super::problem::{PROBLEM_JSON, Problem};

/// Binary content (an image or depth file).
#[derive(utoipa::ToSchema)]
#[schema(value_type = String, format = Binary)]
#[allow(dead_code)]
pub struct Binary(Vec<u8>);

/// multipart/form-data upload of `/evaluate`: one of three shapes, each with only the
/// parts it may carry (another part is a 400). Which shape fits is also tied to the query:
/// the enhancement shape needs `kind=enhance`, the other two `kind=depth` (the default).
#[derive(utoipa::ToSchema, serde::Deserialize)]
#[serde(untagged)]
#[allow(dead_code)]
pub enum EvaluateForm {
    Prediction(EvaluatePredictionForm),
    Image(EvaluateImageForm),
    Enhance(EvaluateEnhanceForm),
}

/// Score an uploaded depth file.
#[derive(utoipa::ToSchema, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct EvaluatePredictionForm {
    /// Ground truth: float32 TIFF, OpenEXR, .npy, or an integer PNG/TIFF/.npy with `gt_scale`.
    #[schema(value_type = String, format = Binary)]
    ground_truth: Vec<u8>,
    /// The depth file to score (the same formats; aquadepth's own outputs describe themselves).
    #[schema(value_type = String, format = Binary)]
    prediction: Vec<u8>,
    /// Validity mask (8-bit, non-zero = valid), the ground truth's size.
    #[schema(value_type = Option<String>, format = Binary)]
    mask: Option<Vec<u8>>,
}

/// Predict the depth of a camera image (with `model`, `enhance` or `compare`), or make a
/// metric map from it and `points`, and score it.
#[derive(utoipa::ToSchema, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct EvaluateImageForm {
    /// Ground truth: float32 TIFF, OpenEXR, .npy, or an integer PNG/TIFF/.npy with `gt_scale`.
    #[schema(value_type = String, format = Binary)]
    ground_truth: Vec<u8>,
    /// The camera image (PNG, JPEG, TIFF or WebP).
    #[schema(value_type = String, format = Binary)]
    image: Vec<u8>,
    /// Validity mask (8-bit, non-zero = valid), the ground truth's size.
    #[schema(value_type = Option<String>, format = Binary)]
    mask: Option<Vec<u8>>,
    /// Range points (as `/depth`'s `points`); the metric map is then scored.
    #[schema(value_type = Option<String>, format = Binary)]
    points: Option<Vec<u8>>,
    /// With `refine=mask`: the guide (as `/depth`'s `mask`: an 8-bit salient-object mask of the frame).
    #[schema(value_type = Option<String>, format = Binary)]
    refine_mask: Option<Vec<u8>>,
}

/// `kind=enhance`: score enhancement of an image.
#[derive(utoipa::ToSchema, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct EvaluateEnhanceForm {
    /// The image to enhance and score (PNG, JPEG, TIFF or WebP).
    #[schema(value_type = String, format = Binary)]
    image: Vec<u8>,
    /// The reference image (same size as `image`) for PSNR and SSIM.
    #[schema(value_type = Option<String>, format = Binary)]
    reference: Option<Vec<u8>>,
}

/// Name of the bearer security scheme.
pub const SECURITY_SCHEME: &str = "bearer";

#[derive(OpenApi)]
#[openapi(
    info(
        title = "aquadepth",
        description = "Underwater image enhancement, UDepth depth estimation on ONNX Runtime, and depth evaluation. \
            Errors are `application/problem+json` (RFC 9457). With `--api-keys-file`, every route except \
            `/healthz` and `/readyz` needs `Authorization: Bearer <token>`.",
        license(name = "Apache-2.0", identifier = "Apache-2.0")
    ),
    paths(
        super::enhance::enhance,
        super::depth::depth,
        super::evaluate::evaluate,
        super::stream::stream,
        super::sources::list,
        super::sources::one,
        super::sources::watch,
        super::health::healthz,
        super::health::readyz,
        super::models::models,
        super::metrics::metrics_handler,
        openapi_json,
        docs,
        super::console::page,
    ),
    components(schemas(
        Problem,
        crate::enhance::Method,
        crate::codec::ImageFormat,
        crate::codec::DepthFormat,
        crate::pipeline::Refine,
        crate::pipeline::OutputSize,
        crate::eval::Align,
        crate::depth::Convention,
        super::depth::PointsMethodName,
        super::evaluate_enhance::KindName,
        super::evaluate_enhance::EnhanceQuality,
        super::sources::SourceList,
        crate::source::SourceStatus,
        crate::source::SourceState,
        crate::source::SourceMode,
    )),
    modifiers(&CommonResponses),
    tags(
        (name = "inference", description = "Enhancement, depth estimation and evaluation"),
        (name = "sources", description = "Live camera feeds the service pulls itself (serve --source), and viewers of them"),
        (name = "operations", description = "Health, readiness, models, metrics and API description"),
    )
)]
pub struct ApiDoc;

/// Error statuses each operation can answer, beyond those in its own attribute.
fn error_statuses(path: &str) -> &'static [u16] {
    match path {
        "/enhance" => &[400, 401, 413, 415, 422, 500, 503, 504],
        "/depth" | "/evaluate" => &[400, 401, 404, 413, 415, 422, 500, 503, 504],
        "/healthz" | "/readyz" | "/" => &[],
        "/stream" => &[400, 401, 404, 503],
        "/sources/{name}" => &[401, 404],
        "/sources/{name}/watch" => &[400, 401, 404, 503],
        _ => &[401],
    }
}

fn error_description(status: u16) -> &'static str {
    match status {
        400 => {
            "Bad parameter (unknown method, format, align…, out-of-range value) or malformed multipart"
        }
        401 => {
            "Missing or invalid API key (only when keys are configured); carries `WWW-Authenticate: Bearer`"
        }
        404 => "Unknown model (or, under `/sources`, unknown source)",
        413 => "Request body over the limit (`--max-body-bytes`)",
        415 => "Not a supported image or depth file (or an unsupported `Content-Type`)",
        422 => {
            "Decodable but unusable: over the pixel limit, mismatched sizes, no valid ground-truth pixel, degenerate fit"
        }
        500 => "Internal fault (the process stays up)",
        503 => {
            "A queue is full or the service is draining (with `Retry-After`), or the model is unavailable"
        }
        504 => "The request waited longer than the queue timeout (`--queue-timeout-ms`)",
        _ => "Error",
    }
}

struct CommonResponses;

impl Modify for CommonResponses {
    fn modify(&self, doc: &mut OpenApiDoc) {
        let string = || ObjectBuilder::new().schema_type(Type::String).build();
        let request_id = || {
            HeaderBuilder::new()
                .schema(string())
                .description(Some("The request id: the client's `x-request-id` when acceptable, else a generated UUID v4"))
                .build()
        };
        let components = doc.components.get_or_insert_with(Default::default);
        // `/evaluate`'s three body shapes refuse each other's parts (additionalProperties:
        // false), so at most one can match and `anyOf` says the same as `oneOf`; generators
        // handle it without validating binary parts against the other branches.
        if let Some(RefOr::T(Schema::OneOf(one))) = components.schemas.get_mut("EvaluateForm") {
            let mut any = AnyOf::new();
            any.items = std::mem::take(&mut one.items);
            any.description = one.description.take();
            components
                .schemas
                .insert("EvaluateForm".into(), RefOr::T(Schema::AnyOf(any)));
        }
        components.security_schemes.insert(
            SECURITY_SCHEME.into(),
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("A token from the server's `--api-keys-file`"))
                    .build(),
            ),
        );
        for status in [400u16, 401, 404, 413, 415, 422, 500, 503, 504] {
            let mut response = ResponseBuilder::new()
                .description(error_description(status))
                .content(
                    PROBLEM_JSON,
                    ContentBuilder::new()
                        .schema(Some(Ref::from_schema_name("Problem")))
                        .build(),
                )
                .header("x-request-id", request_id());
            if status == 503 {
                response = response.header(
                    "Retry-After",
                    HeaderBuilder::new()
                        .schema(ObjectBuilder::new().schema_type(Type::Integer).build())
                        .description(Some(
                            "Seconds to wait before retrying (queue full or draining)",
                        ))
                        .build(),
                );
            }
            if status == 401 {
                response = response.header(
                    "WWW-Authenticate",
                    HeaderBuilder::new()
                        .schema(string())
                        .description(Some("`Bearer realm=\"aquadepth\"`"))
                        .build(),
                );
            }
            components
                .responses
                .insert(format!("E{status}"), RefOr::T(response.build()));
        }
        for (path, item) in doc.paths.paths.iter_mut() {
            let ops = [&mut item.get, &mut item.post];
            for op in ops.into_iter().flatten() {
                for status in error_statuses(path) {
                    op.responses
                        .responses
                        .entry(status.to_string())
                        .or_insert_with(|| {
                            RefOr::Ref(Ref::new(format!("#/components/responses/E{status}")))
                        });
                }
                for response in op.responses.responses.values_mut() {
                    if let RefOr::T(r) = response {
                        r.headers
                            .entry("x-request-id".into())
                            .or_insert_with(request_id);
                    }
                }
                if op.security.is_none() {
                    op.security = Some(vec![SecurityRequirement::new::<_, [&str; 0], &str>(
                        SECURITY_SCHEME,
                        [],
                    )]);
                }
            }
        }
    }
}

/// The document as served at `/openapi.json` and committed as `openapi/openapi.json`:
/// pretty-printed, with a trailing newline.
pub fn document_json() -> String {
    let mut text = ApiDoc::openapi()
        .to_pretty_json()
        .expect("the OpenAPI document serialises");
    text.push('\n');
    text
}

/// `GET /openapi.json`
#[utoipa::path(
    get,
    path = "/openapi.json",
    tag = "operations",
    summary = "This OpenAPI 3.1 document",
    responses((status = 200, description = "The OpenAPI document", content_type = "application/json", body = Object))
)]
pub async fn openapi_json() -> axum::response::Response {
    use axum::response::IntoResponse;
    static DOC: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let body = DOC.get_or_init(document_json).clone();
    (
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        body,
    )
        .into_response()
}

/// `GET /docs` (documentation only: the Swagger UI router serves it).
#[utoipa::path(
    get,
    path = "/docs",
    tag = "operations",
    summary = "Swagger UI",
    description = "Redirects to `/docs/`, the Swagger UI (assets vendored into the binary) for this document.",
    responses(
        (status = 303, description = "Redirect to `/docs/`", headers(("Location" = String, description = "`/docs/`"))),
        (status = 200, description = "The Swagger UI page (at `/docs/`)", content_type = "text/html", body = String),
    )
)]
#[allow(dead_code)]
fn docs() {}

/// The Swagger UI router: `/docs` → `/docs/`, the UI reading `/openapi.json`.
pub fn swagger_ui<S: Clone + Send + Sync + 'static>() -> axum::Router<S> {
    utoipa_swagger_ui::SwaggerUi::new("/docs")
        .config(utoipa_swagger_ui::Config::from("/openapi.json"))
        .into()
}
