//! `GET /models`: the models this server can run, their status and pool sizes.

use axum::Json;
use axum::extract::State;
use serde::Serialize;

use super::state::AppState;
use crate::pipeline::PRIOR;

/// One model.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    /// The name requests use (`model=`).
    pub name: String,
    /// `native` (the built-in prior) or `onnx`.
    pub backend: String,
    /// `ready`, or `failed` with `error` saying why.
    pub status: String,
    /// Why the model could not be loaded.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// `inverse-relative` or `metric`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub convention: Option<String>,
    /// Worker threads of the pool that runs it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub workers: Option<usize>,
    /// Capacity of its queue.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub queue_capacity: Option<usize>,
    /// The model's manifest (ONNX models).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub manifest: Option<serde_json::Value>,
    /// Anything else the engine reports (queue depth, intra-op threads, batching…).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub details: Option<serde_json::Value>,
}

/// `/models` body.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ModelList {
    /// The model used when a request names none.
    pub default_model: String,
    pub models: Vec<ModelInfo>,
}

/// `GET /models`
#[utoipa::path(
    get,
    path = "/models",
    tag = "operations",
    summary = "Loaded models",
    description = "Every model: the native `prior` (always ready) and each configured ONNX model with its manifest, \
        status (a model that failed to load says why), pool size and queue capacity.",
    responses((status = 200, description = "The models", body = ModelList))
)]
pub async fn models(State(state): State<AppState>) -> Json<ModelList> {
    let cfg = state.config();
    let sizing = cfg.resolved();
    let mut models = vec![ModelInfo {
        name: PRIOR.to_owned(),
        backend: "native".to_owned(),
        status: "ready".to_owned(),
        error: None,
        convention: Some(crate::depth::Convention::InverseRelative.name().to_owned()),
        workers: Some(sizing.workers),
        queue_capacity: Some(cfg.queue_capacity),
        manifest: None,
        details: Some(
            serde_json::json!({ "pool": state.services().cpu().name(), "value_range": [0.0, crate::depth::prior::VALUE_MAX] }),
        ),
    }];
    models.extend(state.onnx_models());
    Json(ModelList {
        default_model: state.services().default_model().to_owned(),
        models,
    })
}
