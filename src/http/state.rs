//! Shared server state: the pipeline services (installed once models have loaded), settings,
//! API keys, the Prometheus handle and the lifecycle phase (starting → ready → draining) that
//! `/readyz` reports.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use metrics_exporter_prometheus::PrometheusHandle;

use super::auth::ApiKeys;
use super::budget::ByteBudget;
use super::problem::ApiError;
use crate::ErrorKind;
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
    services: OnceLock<Services>,
    config: ServeConfig,
    keys: Option<ApiKeys>,
    phase: AtomicU8,
    metrics: PrometheusHandle,
    budget: Arc<ByteBudget>,
    /// Connection deadlines and cap (`http::conn`), fixed at start-up.
    conn_limits: super::conn::Limits,
    started: Instant,
    /// Cancelled when draining starts: open `/stream` connections finish their frame in work
    /// and close (axum's graceful shutdown does not follow upgraded connections).
    draining: tokio_util::sync::CancellationToken,
    /// How many `/stream` connections are open; the server waits for zero before it returns.
    streams: tokio::sync::watch::Sender<usize>,
    /// The live camera sources (`--source`), run by [`super::serve_router`].
    sources: Arc<crate::source::SourceHub>,
}

/// Cheap to clone; handed to every handler.
#[derive(Clone)]
pub struct AppState {
    inner: Arc<Inner>,
}

impl AppState {
    /// State for a server with these settings, in [`Phase::Starting`] with no services yet:
    /// the server can listen (and answer `/healthz`, and `/readyz` with 503) while models
    /// load; [`AppState::install`] then makes it ready. A connection limit that cannot be
    /// used (a zero or non-finite timeout, no connections) is a [`ErrorKind::BadParameter`]
    /// error naming its flag.
    pub fn new(
        config: ServeConfig,
        keys: Option<ApiKeys>,
        metrics: PrometheusHandle,
    ) -> Result<AppState> {
        let conn_limits = super::conn::Limits::of(&config)
            .map_err(|detail| Error::new(ErrorKind::BadParameter, detail))?;
        let sources = Arc::new(crate::source::SourceHub::new(
            &config.sources,
            crate::source::HubSettings {
                ffmpeg: config.ffmpeg.clone(),
                stall_after: Duration::from_secs_f64(config.source_stall_s.clamp(0.05, 1e6)),
                max_pixels: config.max_pixels,
            },
        ));
        Ok(AppState {
            inner: Arc::new(Inner {
                services: OnceLock::new(),
                budget: ByteBudget::new(config.max_queued_bytes),
                conn_limits,
                config,
                keys,
                phase: AtomicU8::new(Phase::Starting.as_u8()),
                metrics,
                started: Instant::now(),
                draining: tokio_util::sync::CancellationToken::new(),
                streams: tokio::sync::watch::Sender::new(0),
                sources,
            }),
        })
    }

    /// State with its services built from the configuration now (blocking while models load)
    /// and installed: what tests and embedders use.
    pub fn from_config(
        config: ServeConfig,
        keys: Option<ApiKeys>,
        metrics: PrometheusHandle,
    ) -> Result<AppState> {
        let services = Services::from_config(&config)?;
        let state = AppState::new(config, keys, metrics)?;
        state.install(services);
        Ok(state)
    }

    /// Install the loaded services and turn ready (unless already draining).
    pub fn install(&self, services: Services) {
        if self.inner.services.set(services).is_err() {
            tracing::warn!("services were already installed; keeping the first");
        }
        self.set_phase(Phase::Ready);
    }

    /// The shared pipeline operations; 503 while models are still loading.
    pub fn services(&self) -> Result<&Services, ApiError> {
        self.inner.services.get().ok_or_else(|| {
            ApiError::kind(
                ErrorKind::Unavailable,
                "the service is starting: models are loading; retry shortly",
            )
        })
    }

    /// The services, if installed.
    pub fn loaded(&self) -> Option<&Services> {
        self.inner.services.get()
    }

    /// Run blocking work on the pipeline's CPU pool under the queue timeout (for the steps
    /// the pipeline has no operation for: `/evaluate`'s file decoding and scoring).
    pub async fn on_cpu<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T> + Send + 'static,
    ) -> Result<T, ApiError> {
        let services = self.services()?;
        let deadline = Instant::now() + services.queue_timeout();
        let value: Result<T, Error> = services.cpu().run(deadline, f).await.map_err(Error::from)?;
        Ok(value?)
    }

    pub fn config(&self) -> &ServeConfig {
        &self.inner.config
    }

    /// The connection deadlines and cap.
    pub fn conn_limits(&self) -> &super::conn::Limits {
        &self.inner.conn_limits
    }

    /// The memory budget over admitted request bodies (`--max-queued-bytes`).
    pub fn budget(&self) -> &Arc<ByteBudget> {
        &self.inner.budget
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
        if self.is_draining() {
            self.inner.draining.cancel();
        }
    }

    /// Resolves once draining has started.
    pub fn draining(&self) -> tokio_util::sync::WaitForCancellationFutureOwned {
        self.inner.draining.clone().cancelled_owned()
    }

    /// Count an open `/stream` connection until the returned guard drops.
    pub fn open_stream(&self) -> StreamGuard {
        self.inner.streams.send_modify(|n| *n += 1);
        StreamGuard {
            state: self.clone(),
        }
    }

    /// `/stream` connections open now.
    pub fn open_streams(&self) -> usize {
        *self.inner.streams.borrow()
    }

    /// Resolves when no `/stream` connection is open.
    pub async fn streams_closed(&self) {
        let mut rx = self.inner.streams.subscribe();
        let _ = rx.wait_for(|n| *n == 0).await;
    }

    pub fn is_draining(&self) -> bool {
        self.phase() == Phase::Draining
    }

    /// The live camera sources.
    pub fn sources(&self) -> &Arc<crate::source::SourceHub> {
        &self.inner.sources
    }

    /// Resolves with the services once they are installed (`None` if draining starts first).
    pub async fn services_installed(&self) -> Option<Services> {
        loop {
            if let Some(s) = self.loaded() {
                return Some(s.clone());
            }
            if self.is_draining() {
                return None;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    pub fn metrics(&self) -> &PrometheusHandle {
        &self.inner.metrics
    }

    pub fn uptime_s(&self) -> f64 {
        self.inner.started.elapsed().as_secs_f64()
    }

    /// Configured models that failed to load (or are shutting down), as readiness reasons.
    pub fn model_failures(&self) -> Vec<String> {
        match self.loaded() {
            Some(s) => s.models().ready().err().unwrap_or_default(),
            None => Vec::new(),
        }
    }

    /// Close every pool to new work and wait, at most `grace` in total, for queued and running
    /// jobs. `true` when everything finished. Blocking: call from a blocking thread.
    pub fn drain_pools(&self, grace: Duration) -> bool {
        let Some(s) = self.loaded() else { return true };
        let until = Instant::now() + grace;
        let cpu = s.cpu().shutdown(grace);
        let models = s
            .models()
            .shutdown(until.saturating_duration_since(Instant::now()));
        cpu && models
    }
}

/// An open `/stream` connection, counted in [`AppState::open_streams`] while it lives.
pub struct StreamGuard {
    state: AppState,
}

impl Drop for StreamGuard {
    fn drop(&mut self) {
        self.state
            .inner
            .streams
            .send_modify(|n| *n = n.saturating_sub(1));
    }
}
