//! RFC 9457 problem details: the one place that maps [`ErrorKind`]s to HTTP statuses and
//! turns every failure — the service's own errors and axum's rejections alike — into an
//! `application/problem+json` body.

use axum::body::Body;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::ErrorKind;
use crate::error::Error;

/// Media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Seconds a client is told to wait after a full queue or while the service drains.
pub const RETRY_AFTER_S: u64 = 1;

/// An RFC 9457 problem document. `type` is `about:blank` (so `title` is the status phrase);
/// the machine-readable cause is the extension member `code`.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[schema(example = json!({
    "type": "about:blank",
    "title": "Unsupported Media Type",
    "status": 415,
    "detail": "not a PNG/JPEG/TIFF/WebP image",
    "code": "unsupported-media",
    "instance": "urn:uuid:2f1c0a4e-8b1d-4f57-9a43-3c1f7f9e2b10",
    "request_id": "2f1c0a4e-8b1d-4f57-9a43-3c1f7f9e2b10"
}))]
pub struct Problem {
    /// Always `about:blank`: the status code says what kind of problem this is.
    #[serde(rename = "type")]
    pub type_: String,
    /// The status code's reason phrase.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong, for a person.
    pub detail: String,
    /// Machine-readable cause: an `ErrorKind` in kebab-case (`bad-parameter`, `overloaded`, …)
    /// or, for protocol-level failures, `method-not-allowed`, `not-acceptable`, `request-timeout`.
    pub code: String,
    /// `urn:uuid:<request id>` when the request id is a UUID (the server generates UUIDs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    /// The request's `x-request-id`, as sent back in that header.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
}

/// The status code for a kind (SPEC §4). Everything else in the HTTP layer calls this.
pub fn status_of(kind: ErrorKind) -> StatusCode {
    StatusCode::from_u16(kind.status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
}

/// Kebab-case name of a kind, as serde writes it.
pub fn code_of(kind: ErrorKind) -> String {
    serde_json::to_value(kind)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_else(|| "internal".to_owned())
}

/// The `code` for a status that did not come from an [`ErrorKind`] (axum's own rejections).
pub fn code_for_status(status: StatusCode) -> String {
    match status.as_u16() {
        400 => "bad-parameter".into(),
        401 => "unauthorized".into(),
        404 => "not-found".into(),
        405 => "method-not-allowed".into(),
        406 => "not-acceptable".into(),
        408 => "request-timeout".into(),
        413 => "payload-too-large".into(),
        415 => "unsupported-media".into(),
        422 => "unprocessable".into(),
        503 => "overloaded".into(),
        504 => "timeout".into(),
        _ => "internal".into(),
    }
}

impl Problem {
    pub fn new(status: StatusCode, code: impl Into<String>, detail: impl Into<String>) -> Self {
        Problem {
            type_: "about:blank".into(),
            title: status.canonical_reason().unwrap_or("Error").into(),
            status: status.as_u16(),
            detail: detail.into(),
            code: code.into(),
            instance: None,
            request_id: None,
        }
    }

    /// Record the request id (and, when it is a UUID, `instance` as its URN).
    pub fn set_request_id(&mut self, id: Option<String>) {
        if let Some(id) = id {
            if uuid::Uuid::try_parse(&id).is_ok() {
                self.instance = Some(format!("urn:uuid:{id}"));
            }
            self.request_id = Some(id);
        }
    }

    pub fn from_kind(kind: ErrorKind, detail: impl Into<String>) -> Self {
        Problem::new(status_of(kind), code_of(kind), detail)
    }

    pub fn status_code(&self) -> StatusCode {
        StatusCode::from_u16(self.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
    }

    /// The response: problem+json body, plus `Retry-After` for 503s caused by load.
    pub fn into_response_with(self) -> Response {
        let status = self.status_code();
        let retry = self.code == "overloaded";
        let body = serde_json::to_vec(&self).unwrap_or_else(|_| b"{}".to_vec());
        let mut res = Response::new(Body::from(body));
        *res.status_mut() = status;
        res.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if retry {
            res.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_S));
        }
        if status == StatusCode::UNAUTHORIZED {
            res.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"aquadepth\""));
        }
        res
    }
}

impl IntoResponse for Problem {
    fn into_response(self) -> Response {
        self.into_response_with()
    }
}

/// Handlers return `Result<_, ApiError>`: any crate error becomes a problem response.
#[derive(Debug)]
pub struct ApiError(pub Problem);

impl From<Error> for ApiError {
    fn from(e: Error) -> Self {
        ApiError(Problem::from_kind(e.kind, e.detail))
    }
}

impl From<Problem> for ApiError {
    fn from(p: Problem) -> Self {
        ApiError(p)
    }
}

impl ApiError {
    pub fn bad_parameter(detail: impl Into<String>) -> Self {
        ApiError(Problem::from_kind(ErrorKind::BadParameter, detail))
    }
    pub fn unsupported_media(detail: impl Into<String>) -> Self {
        ApiError(Problem::from_kind(ErrorKind::UnsupportedMedia, detail))
    }
    pub fn kind(kind: ErrorKind, detail: impl Into<String>) -> Self {
        ApiError(Problem::from_kind(kind, detail))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        self.0.into_response()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_maps_to_its_spec_status_and_code() {
        let cases = [
            (ErrorKind::BadParameter, 400, "bad-parameter"),
            (ErrorKind::Unauthorized, 401, "unauthorized"),
            (ErrorKind::NotFound, 404, "not-found"),
            (ErrorKind::PayloadTooLarge, 413, "payload-too-large"),
            (ErrorKind::UnsupportedMedia, 415, "unsupported-media"),
            (ErrorKind::Unprocessable, 422, "unprocessable"),
            (ErrorKind::Overloaded, 503, "overloaded"),
            (ErrorKind::Timeout, 504, "timeout"),
            (ErrorKind::Unavailable, 503, "unavailable"),
            (ErrorKind::Internal, 500, "internal"),
        ];
        for (kind, status, code) in cases {
            assert_eq!(status_of(kind).as_u16(), status, "{kind:?}");
            assert_eq!(code_of(kind), code);
            assert_eq!(code_for_status(status_of(kind)), if kind == ErrorKind::Unavailable { "overloaded" } else { code });
        }
    }

    #[test]
    fn overloaded_carries_retry_after_and_unavailable_does_not() {
        let res = Problem::from_kind(ErrorKind::Overloaded, "queue full").into_response();
        assert_eq!(res.status(), 503);
        assert_eq!(res.headers()[header::RETRY_AFTER], "1");
        assert_eq!(res.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
        let res = Problem::from_kind(ErrorKind::Unavailable, "model failed").into_response();
        assert!(res.headers().get(header::RETRY_AFTER).is_none());
    }
}
