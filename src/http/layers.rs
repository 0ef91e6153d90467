//! Cross-cutting middleware: request ids and the per-request tracing span, turning every
//! non-problem error response (axum's rejections, 404/405, body limits, timeouts) into
//! problem+json, the panic handler, and refusing new work while draining.

use std::any::Any;
use std::time::Instant;

use axum::body::{Body, to_bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tracing::Instrument;

use super::problem::{PROBLEM_JSON, Problem, code_for_status};
use super::state::AppState;
use crate::ErrorKind;

/// The request id header, accepted from the client or generated.
pub const REQUEST_ID: &str = "x-request-id";

/// The id of the current request, in the request's extensions.
#[derive(Debug, Clone)]
pub struct RequestId(pub String);

/// A client's id is kept when it is short and made of URL-safe characters (it ends up in logs
/// and headers); anything else is replaced by a fresh UUID v4.
fn acceptable_id(v: &HeaderValue) -> Option<String> {
    let s = v.to_str().ok()?;
    let ok = !s.is_empty()
        && s.len() <= 128
        && s.bytes().all(|b| {
            b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b':' | b'/' | b'+' | b'=')
        });
    ok.then(|| s.to_owned())
}

/// Outermost middleware: assigns the request id, opens the request's span, logs one line per
/// response, and returns the id on every response (errors and panics included).
pub async fn request_id(mut req: Request, next: Next) -> Response {
    let id = req
        .headers()
        .get(REQUEST_ID)
        .and_then(acceptable_id)
        .unwrap_or_else(|| uuid::Uuid::new_v4().to_string());
    let value = HeaderValue::from_str(&id).unwrap_or_else(|_| HeaderValue::from_static("invalid"));
    req.headers_mut().insert(REQUEST_ID, value.clone());
    req.extensions_mut().insert(RequestId(id.clone()));
    let span =
        tracing::info_span!("request", id = %id, method = %req.method(), path = %req.uri().path());
    let start = Instant::now();
    async move {
        let mut res = next.run(req).await;
        let status = res.status().as_u16();
        let ms = start.elapsed().as_secs_f64() * 1e3;
        if status >= 500 {
            tracing::warn!(status, latency_ms = ms, "response");
        } else {
            tracing::info!(status, latency_ms = ms, "response");
        }
        res.headers_mut().insert(REQUEST_ID, value);
        res
    }
    .instrument(span)
    .await
}

/// Largest error body we re-read to build a problem (rejection texts are short).
const MAX_ERROR_BODY: usize = 64 * 1024;

/// Every error response leaves as problem+json with `instance` = the request id. Responses
/// that are already problems get their `instance` filled in; others (axum rejections, the
/// 404 fallback, 405, 413 from the body limit, 408/504 timeouts) are wrapped, keeping their
/// text as `detail` and their headers (`Allow` on 405, for example).
pub async fn problem_errors(req: Request, next: Next) -> Response {
    let id = req.extensions().get::<RequestId>().map(|r| r.0.clone());
    let res = next.run(req).await;
    let status = res.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return res;
    }
    let content_type = res
        .headers()
        .get(header::CONTENT_TYPE)
        .map(|v| v.as_bytes().to_ascii_lowercase());
    let is_problem = content_type
        .as_deref()
        .is_some_and(|v| v.starts_with(PROBLEM_JSON.as_bytes()));
    // Deliberate JSON error bodies (the `/readyz` 503 with its reasons) pass unchanged.
    if content_type
        .as_deref()
        .is_some_and(|v| v.starts_with(b"application/json"))
    {
        return res;
    }
    let (mut parts, body) = res.into_parts();
    let bytes = to_bytes(body, MAX_ERROR_BODY).await.unwrap_or_default();
    let mut problem = if is_problem {
        match serde_json::from_slice::<Problem>(&bytes) {
            Ok(p) => p,
            Err(_) => Problem::new(
                status,
                code_for_status(status),
                String::from_utf8_lossy(&bytes).into_owned(),
            ),
        }
    } else {
        let text = String::from_utf8_lossy(&bytes).trim().to_owned();
        Problem::new(
            status,
            code_for_status(status),
            default_detail(status, text),
        )
    };
    if problem.request_id.is_none() {
        problem.set_request_id(id);
    }
    let fresh = problem.into_response();
    let (fresh_parts, fresh_body) = fresh.into_parts();
    for (name, value) in fresh_parts.headers.iter() {
        if !parts.headers.contains_key(name) || name == header::CONTENT_TYPE {
            parts.headers.insert(name.clone(), value.clone());
        }
    }
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, fresh_body)
}

fn default_detail(status: StatusCode, text: String) -> String {
    if !text.is_empty() {
        return text;
    }
    match status {
        StatusCode::NOT_FOUND => "no such route; see /openapi.json for the API".into(),
        StatusCode::METHOD_NOT_ALLOWED => {
            "this route does not accept that method; see the Allow header".into()
        }
        StatusCode::REQUEST_TIMEOUT => {
            "the request took longer than the server's request time limit".into()
        }
        StatusCode::GATEWAY_TIMEOUT => {
            "the request took longer than the server's request time limit".into()
        }
        StatusCode::PAYLOAD_TOO_LARGE => {
            "the request body is larger than the server's limit (--max-body-bytes)".into()
        }
        other => other.canonical_reason().unwrap_or("error").into(),
    }
}

/// `CatchPanicLayer`'s response: a 500 problem; the panic message is logged, not sent.
pub fn panic_response(err: Box<dyn Any + Send + 'static>) -> Response<Body> {
    let msg = err
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| err.downcast_ref::<&str>().copied())
        .unwrap_or("(non-string panic payload)");
    tracing::error!(
        panic = msg,
        "request handler panicked; the server keeps running"
    );
    Problem::from_kind(
        ErrorKind::Internal,
        "internal error while handling the request",
    )
    .into_response()
}

/// Work endpoints answer 503 + Retry-After at once while draining.
pub async fn refuse_while_draining(
    State(state): State<AppState>,
    req: Request,
    next: Next,
) -> Response {
    if state.is_draining() {
        return Problem::from_kind(
            ErrorKind::Overloaded,
            "the service is shutting down; retry on another instance",
        )
        .into_response();
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_ids_are_kept_only_when_safe() {
        assert_eq!(
            acceptable_id(&HeaderValue::from_static("abc-123_x.y")).as_deref(),
            Some("abc-123_x.y")
        );
        assert_eq!(acceptable_id(&HeaderValue::from_static("has space")), None);
        assert_eq!(acceptable_id(&HeaderValue::from_static("")), None);
        let long = "a".repeat(129);
        assert_eq!(acceptable_id(&HeaderValue::from_str(&long).unwrap()), None);
    }
}
