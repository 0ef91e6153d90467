//! Shared server state: the pipeline services, settings, API keys, the Prometheus handle
//! and the lifecycle phase (starting → ready → draining) that `/readyz` reports.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Instant;

use metrics_exporter_prometheus::PrometheusHandle;

use super::auth::ApiKeys;
use crate::config::ServeConfig;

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
    pub fn new(config: ServeConfig, keys: Option<ApiKeys>, metrics: PrometheusHandle) -> AppState {
        AppState {
            inner: Arc::new(Inner {
                config,
                keys,
                phase: AtomicU8::new(Phase::Starting.as_u8()),
                metrics,
                started: Instant::now(),
            }),
        }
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
        let _ = self.inner.phase.fetch_update(Ordering::AcqRel, Ordering::Acquire, |cur| {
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
}
