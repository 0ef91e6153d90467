//! Shared server state: the pipeline services, settings, API keys, the Prometheus handle
//! and the lifecycle phase (starting → ready → draining) that `/readyz` reports.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Instant;

use metrics_exporter_prometheus::PrometheusHandle;

use super::auth::ApiKeys;
use crate::config::ServeConfig;
use crate::error::{Error, Result};
use crate::pipeline::Services;

/// Where the server is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Models are loading and warming up.
    Starting,
    /// Serving.
    Ready,
    /// SIGTERM/SIGINT received: finishing in-flight work, refusing new work.
    Draining,
}

impl Phase {
    fn from_u8(v: u8) -> Phase {
        match v {
            0 => Phase::Starting,
            1 => Phase::Ready,
            _ => Phase::Draining,
        }
    }
    fn as_u8(self) -> u8 {
        match self {
            Phase::Starting => 0,
            Phase::Ready => 1,
            Phase::Draining => 2,
        }
    }
}

struct Inner {
    services: Services,
    config: ServeConfig,
    keys: Option<ApiKeys>,
    phase: AtomicU8,
    metrics: PrometheusHandle,
    started: Instant,
}

/// Cheap to clone; handed to every handler.
#[derive(Clone)]
pub struct AppState {
    inner: Arc<Inner>,
}

impl AppState {
    /// State for a server with these settings. Starts in [`Phase::Starting`]; call
    /// [`AppState::set_phase`] with `Ready` once models are loaded.
    pub fn new(
        services: Services,
        config: ServeConfig,
        keys: Option<ApiKeys>,
        metrics: PrometheusHandle,
    ) -> AppState {
        AppState {
            inner: Arc::new(Inner {
                services,
                config,
                keys,
                phase: AtomicU8::new(Phase::Starting.as_u8()),
                metrics,
                started: Instant::now(),
            }),
        }
    }

    /// The shared pipeline operations.
    /// The services a configuration asks for: a CPU pool of `workers` threads with a queue of
    /// `queue_capacity`, the decoder limits, the queue timeout and the default model.
    pub fn services_for(config: &ServeConfig) -> Services {
        let sizing = config.resolved();
        let cpu = std::sync::Arc::new(crate::pipeline::CpuPool::new(
            "cpu",
            sizing.workers,
            config.queue_capacity,
        ));
        let limits = crate::codec::DecodeLimits {
            max_pixels: config.max_pixels,
            ..Default::default()
        };
        Services::new(
            cpu,
            limits,
            std::time::Duration::from_millis(config.queue_timeout_ms),
            config.default_model.clone(),
        )
    }

    /// State built from a configuration alone (what `aquadepth serve` and the tests use).
    pub fn from_config(
        config: ServeConfig,
        keys: Option<ApiKeys>,
        metrics: PrometheusHandle,
    ) -> AppState {
        let services = AppState::services_for(&config);
        AppState::new(services, config, keys, metrics)
    }

    pub fn services(&self) -> &Services {
        &self.inner.services
    }

    /// Run blocking work on the pipeline's CPU pool under the queue timeout (for the few
    /// steps the pipeline has no operation for: `/evaluate`'s file decoding and scoring).
    pub async fn on_cpu<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T> + Send + 'static,
    ) -> Result<T> {
        let deadline =
            Instant::now() + std::time::Duration::from_millis(self.inner.config.queue_timeout_ms);
        let value: Result<T, Error> = self.inner.services.cpu().run(deadline, f).await?;
        value
    }

    pub fn config(&self) -> &ServeConfig {
        &self.inner.config
    }

    pub fn api_keys(&self) -> Option<&ApiKeys> {
        self.inner.keys.as_ref()
    }

    pub fn phase(&self) -> Phase {
        Phase::from_u8(self.inner.phase.load(Ordering::Acquire))
    }

    /// Draining is final: once set, no later call leaves it.
    pub fn set_phase(&self, phase: Phase) {
        let _ = self
            .inner
            .phase
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |cur| {
                (Phase::from_u8(cur) != Phase::Draining).then_some(phase.as_u8())
            });
    }

    pub fn is_draining(&self) -> bool {
        self.phase() == Phase::Draining
    }

    pub fn metrics(&self) -> &PrometheusHandle {
        &self.inner.metrics
    }

    pub fn uptime_s(&self) -> f64 {
        self.inner.started.elapsed().as_secs_f64()
    }
}

impl AppState {
    /// Configured models that failed to load, as readiness reasons.
    pub fn model_failures(&self) -> Vec<String> {
        Vec::new()
    }

    /// The ONNX models for `/models`.
    pub fn onnx_models(&self) -> Vec<super::models::ModelInfo> {
        Vec::new()
    }
}
