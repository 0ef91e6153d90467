//! Inference engine (SPEC §5): ONNX Runtime loading, model manifests, per-model session pools
//! behind bounded queues, and the bounded CPU pool for work outside ONNX Runtime.
//!
//! # API
//!
//! - [`runtime`]: [`runtime::ensure`] finds and loads the ONNX Runtime shared library once per
//!   process (search order: `$ORT_DYLIB_PATH`, `.ort/lib` of the repository, the system loader)
//!   and returns the [`runtime::Runtime`] or [`EngineError::RuntimeMissing`]. Nothing else in
//!   the crate touches `ort` before this succeeded, so everything that needs no ONNX model works
//!   without the library.
//! - [`Manifest`]: the TOML file beside a `.onnx` ([`Manifest::load`] takes the file or its
//!   folder); [`Manifest::check_graph`] validates it against a graph's real inputs/outputs.
//! - [`CpuPool`]: `CpuPool::new(name, workers, capacity)`, then
//!   `pool.run(deadline, || work()).await` runs a closure on one of the pool's OS threads.
//! - [`SessionPool`]: `SessionPool::new(manifest, source, &PoolConfig)` loads one ort session per
//!   worker thread (each with its own intra-op thread count), validates and warms them up;
//!   `pool.infer(input_chw, deadline).await` (or [`SessionPool::infer_blocking`] outside an async
//!   runtime) returns an [`Inference`]. Requests are batched when the model's batch dimension is
//!   dynamic and `max_batch > 1`. [`ModelSession`] is one session without a pool (benchmarks).
//! - [`Registry`]: every configured model by name, each [`ModelStatus::Ready`] or
//!   [`ModelStatus::Failed`]; `get`, `list` (for `/models`), `ready` (for `/readyz`),
//!   `shutdown`. The embedded `models/prior` is served as `prior-onnx`; the name `prior` is
//!   reserved for the native backend and rejected.
//!
//! - [`priority`]: the nice value the pools' worker threads run at, so the async reactor
//!   preempts them (`aquadepth serve --worker-nice`).
//!
//! # Queue discipline (both pools, [`queue`])
//!
//! Submitting try-pushes into a bounded queue: full ⇒ [`EngineError::QueueFull`] at once, closed
//! ⇒ [`EngineError::ShuttingDown`]. Each job carries a deadline and a oneshot reply. A worker
//! skips a job whose requester has gone (dropped the future) without running it, fails a job
//! past its deadline with [`EngineError::DeadlineExceeded`] without running it, and runs the
//! rest; a panic in a job is caught and answered [`EngineError::Panicked`]. `close()` stops new
//! submissions while workers drain what is queued; `join()`/`shutdown(grace)` wait for them.
//! [`queue::QueueStats`] counts what happened (for tests and `/models`).
//!
//! # Metrics (`metrics` crate; the HTTP layer installs the recorder)
//!
//! gauge `aquadepth_queue_depth{pool}`, histogram `aquadepth_queue_wait_seconds{pool}`,
//! histogram `aquadepth_inference_seconds{model,provider}`, histogram `aquadepth_batch_size{model}`,
//! counter `aquadepth_rejections_total{pool,reason}` with reason one of
//! `queue_full|deadline|cancelled|shutdown`. A session pool's `pool` label is its model name.

pub mod cpu;
pub mod manifest;
pub mod priority;
pub mod providers;
pub mod queue;
pub mod registry;
pub mod runtime;
pub mod session;

use std::time::Duration;

pub use cpu::CpuPool;
pub use manifest::{Manifest, TensorInfo};
pub use queue::QueueStats;
pub use registry::{ModelInfo, ModelStatus, Registry, RegistryOptions};
pub use session::{Inference, ModelSession, ModelSource, PoolConfig, SessionPool};

use crate::ErrorKind;

/// Everything the engine can fail with. [`EngineError::kind`] gives the caller-facing kind.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EngineError {
    /// The pool's queue is full; the caller should retry later (503).
    #[error("the {pool} queue is full ({capacity} jobs waiting); retry later")]
    QueueFull { pool: String, capacity: usize },
    /// The job waited in the queue past its deadline and was not run (504).
    #[error("the job waited {waited:?} in the {pool} queue, past its deadline; it was not run")]
    DeadlineExceeded { pool: String, waited: Duration },
    /// The requester went away before the job ran; nobody receives this but the counters.
    #[error("the requester went away before the job ran")]
    Cancelled,
    /// The pool is draining for shutdown and takes no new jobs (503).
    #[error("the {pool} pool is shutting down")]
    ShuttingDown { pool: String },
    /// The ONNX Runtime shared library could not be found or loaded (503).
    #[error(
        "ONNX Runtime is not available: {detail}. Run scripts/install-ort.sh (it installs the \
         onnxruntime 1.31.1 library into .ort/lib) or set ORT_DYLIB_PATH to libonnxruntime.so"
    )]
    RuntimeMissing { detail: String },
    /// A manifest is malformed or does not match its graph (400: the user pointed at it).
    #[error("model manifest {path}: {detail}")]
    Manifest { path: String, detail: String },
    /// A model could not be loaded by ONNX Runtime (503).
    #[error("model {model} could not be loaded: {detail}")]
    ModelLoad { model: String, detail: String },
    /// No model of that name is configured (404).
    #[error("unknown model {name:?}; available: {available}")]
    UnknownModel { name: String, available: String },
    /// The model is configured but failed to load (503).
    #[error("model {name} is unavailable: {reason}")]
    ModelUnavailable { name: String, reason: String },
    /// The caller handed the engine an input of the wrong size (a bug upstream, 500).
    #[error("invalid input for model {model}: {detail}")]
    InvalidInput { model: String, detail: String },
    /// ONNX Runtime failed while running a model (500).
    #[error("inference with model {model} failed: {detail}")]
    Inference { model: String, detail: String },
    /// The job panicked; the pool caught it and goes on (500).
    #[error("the job panicked in the {pool} pool: {detail}")]
    Panicked { pool: String, detail: String },
    /// A worker ended without answering (500; should not happen).
    #[error("the {pool} pool dropped a job without answering it")]
    WorkerGone { pool: String },
}

impl EngineError {
    /// The caller-facing kind (and so the HTTP status).
    pub fn kind(&self) -> ErrorKind {
        match self {
            EngineError::QueueFull { .. } | EngineError::ShuttingDown { .. } => {
                ErrorKind::Overloaded
            }
            EngineError::DeadlineExceeded { .. } => ErrorKind::Timeout,
            EngineError::RuntimeMissing { .. }
            | EngineError::ModelLoad { .. }
            | EngineError::ModelUnavailable { .. } => ErrorKind::Unavailable,
            EngineError::Manifest { .. } => ErrorKind::BadParameter,
            EngineError::UnknownModel { .. } => ErrorKind::NotFound,
            // Cancelled never reaches a client (it has gone); Internal if it ever leaks.
            EngineError::Cancelled
            | EngineError::InvalidInput { .. }
            | EngineError::Inference { .. }
            | EngineError::Panicked { .. }
            | EngineError::WorkerGone { .. } => ErrorKind::Internal,
        }
    }

    /// The `reason` label of `aquadepth_rejections_total` when this error is a rejection.
    pub fn rejection_reason(&self) -> Option<&'static str> {
        match self {
            EngineError::QueueFull { .. } => Some("queue_full"),
            EngineError::DeadlineExceeded { .. } => Some("deadline"),
            EngineError::Cancelled => Some("cancelled"),
            EngineError::ShuttingDown { .. } => Some("shutdown"),
            _ => None,
        }
    }
}

impl From<EngineError> for crate::error::Error {
    fn from(e: EngineError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

/// Text of a caught panic payload.
pub(crate) fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}
