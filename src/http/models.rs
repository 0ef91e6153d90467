//! `GET /models`: the models this server can run, their status and pool sizes.

use axum::Json;

use super::problem::ApiError;
use axum::extract::State;
use serde::Serialize;

use super::state::AppState;
use crate::engine::ModelInfo as EngineModel;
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
    /// Where it runs: `native` (the built-in prior, on the CPU pool), or the ONNX Runtime
    /// execution provider its pool really got (`cpu`, `cuda`, `tensorrt`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub execution_provider: Option<String>,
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
        status (a model that failed to load says why), pool size, queue capacity and the execution provider its pool runs on.",
    responses(
        (status = 200, description = "The models", body = ModelList),
        (status = 503, description = "Still starting: models are loading", body = super::problem::Problem, content_type = "application/problem+json"),
    )
)]
pub async fn models(State(state): State<AppState>) -> Result<Json<ModelList>, ApiError> {
    let services = state.services()?;
    let cpu = services.cpu();
    let mut models = vec![ModelInfo {
        name: PRIOR.to_owned(),
        backend: "native".to_owned(),
        status: "ready".to_owned(),
        error: None,
        convention: Some(crate::depth::Convention::InverseRelative.name().to_owned()),
        workers: Some(cpu.workers()),
        queue_capacity: Some(cpu.capacity()),
        execution_provider: Some("native".to_owned()),
        manifest: None,
        details: Some(serde_json::json!({
            "pool": cpu.name(),
            "queue_depth": cpu.queue_depth(),
            "value_range": [0.0, crate::depth::prior::VALUE_MAX],
            "stats": cpu.stats(),
        })),
    }];
    models.extend(services.models().list().into_iter().map(onnx_info));
    Ok(Json(ModelList {
        default_model: services.default_model().to_owned(),
        models,
    }))
}

fn onnx_info(m: EngineModel) -> ModelInfo {
    let details = serde_json::json!({
        "source": m.source,
        "required": m.required,
        "pool": m.pool,
    });
    ModelInfo {
        name: m.name,
        backend: "onnx".to_owned(),
        status: m.status.to_owned(),
        error: m.error,
        convention: m
            .manifest
            .as_ref()
            .map(|mf| mf.convention.name().to_owned()),
        workers: m.pool.as_ref().map(|p| p.workers),
        queue_capacity: m.pool.as_ref().map(|p| p.queue_capacity),
        execution_provider: m
            .pool
            .as_ref()
            .map(|p| p.execution_provider.name().to_owned()),
        manifest: m
            .manifest
            .as_ref()
            .and_then(|mf| serde_json::to_value(mf).ok()),
        details: Some(details),
    }
}
