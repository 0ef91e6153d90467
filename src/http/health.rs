//! Liveness, readiness and the model list: `/healthz`, `/readyz`, `/models`.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use super::state::{AppState, Phase};

/// `/healthz` body.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: String,
    /// Seconds since the server started.
    pub uptime_s: f64,
}

/// `/readyz` body.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Readiness {
    /// `true` when every configured model is loaded and warmed and the service is not draining.
    pub ready: bool,
    /// `starting`, `ready` or `draining`.
    #[schema(value_type = String, example = "ready")]
    pub phase: Phase,
    /// Why the service is not ready (empty when ready).
    pub reasons: Vec<String>,
}

/// `GET /healthz`
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "operations",
    summary = "Liveness",
    description = "200 while the process runs. Never needs an API key.",
    security(()),
    responses((status = 200, description = "The process is alive", body = Health))
)]
pub async fn healthz(State(state): State<AppState>) -> Json<Health> {
    Json(Health { status: "ok".into(), uptime_s: state.uptime_s() })
}

/// The reasons the service is not ready; empty when it is.
pub fn not_ready_reasons(state: &AppState) -> Vec<String> {
    let mut reasons = Vec::new();
    match state.phase() {
        Phase::Starting => reasons.push("starting: models are loading and warming up".to_owned()),
        Phase::Draining => reasons.push("draining: the service is shutting down".to_owned()),
        Phase::Ready => {}
    }
    reasons.extend(state.model_failures());
    reasons
}

/// `GET /readyz`
#[utoipa::path(
    get,
    path = "/readyz",
    tag = "operations",
    summary = "Readiness",
    description = "200 when every configured model is loaded and warmed and the service is not draining; \
        otherwise 503 with the reasons (loading, draining, or a configured model that failed to load). \
        Never needs an API key.",
    security(()),
    responses(
        (status = 200, description = "Ready to serve", body = Readiness),
        (status = 503, description = "Not ready; `reasons` says why", body = Readiness),
    )
)]
pub async fn readyz(State(state): State<AppState>) -> Response {
    let reasons = not_ready_reasons(&state);
    let ready = reasons.is_empty();
    let body = Readiness { ready, phase: state.phase(), reasons };
    let status = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(body)).into_response()
}
