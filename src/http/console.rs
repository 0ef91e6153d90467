//! `GET /`: the operator console — one hand-written page (HTML, JavaScript, CSS in
//! `src/http/console/`) embedded in the binary, talking to this server's own API (`/enhance`,
//! `/depth`, `/evaluate`, `/stream`, `/readyz`, `/models`). Nothing is fetched from elsewhere;
//! the Content-Security-Policy says so to the browser too.

use axum::Router;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use super::state::AppState;

/// Where the page's script is served.
pub const SCRIPT_PATH: &str = "/console/console.js";
/// Where the page's style sheet is served.
pub const STYLE_PATH: &str = "/console/console.css";

const PAGE: &str = include_str!("console/index.html");
const SCRIPT: &str = include_str!("console/console.js");
const STYLE: &str = include_str!("console/console.css");

/// Same-origin only: scripts, styles, fetches and the WebSocket go to this server; images
/// are this server's answers (blob URLs) and the local files the operator picked.
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
    img-src 'self' blob: data:; media-src 'self' blob:; connect-src 'self'; \
    form-action 'none'; base-uri 'none'; frame-ancestors 'none'";

fn asset(body: &'static str, content_type: &'static str) -> Response {
    let mut res = body.into_response();
    let h = res.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    // The assets change with the binary; revalidating is cheap on loopback.
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert(
        "x-content-type-options",
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    res
}

/// `GET /`
#[utoipa::path(
    get,
    path = "/",
    tag = "operations",
    summary = "Operator console",
    description = "A web page served by the binary (its script and style sheet at `/console/console.js` and `/console/console.css`): \
        upload images to see original | enhanced | depth side by side with a colour bar, stage timings and, with a ground-truth \
        file, the per-method metrics table; or play a local video (or a folder of frames) through `/stream` live. Never needs \
        an API key itself (it asks for one when the API does).",
    security(()),
    responses((status = 200, description = "The console page", content_type = "text/html", body = String))
)]
pub async fn page() -> Response {
    asset(PAGE, "text/html; charset=utf-8")
}

async fn script() -> Response {
    asset(SCRIPT, "text/javascript; charset=utf-8")
}

async fn style() -> Response {
    asset(STYLE, "text/css; charset=utf-8")
}

/// The console's routes.
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(page))
        .route(SCRIPT_PATH, get(script))
        .route(STYLE_PATH, get(style))
}

/// Total bytes of the page and its assets, as served.
pub fn weight() -> usize {
    PAGE.len() + SCRIPT.len() + STYLE.len()
}
