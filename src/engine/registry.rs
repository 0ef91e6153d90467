//! The models the service knows, by name, each loaded into a [`SessionPool`] or failed with a
//! reason. A model that fails never stops the others, and the reasons are what `/readyz` and
//! `/models` report.
//!
//! The repository's `models/prior` is compiled into the binary (so it works from any directory
//! and in containers) and served as [`EMBEDDED_PRIOR_NAME`] (`prior-onnx`). The name `prior`
//! ([`NATIVE_PRIOR_NAME`]) belongs to the native Rust backend, so a manifest claiming it is
//! rejected.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use super::EngineError;
use super::manifest::Manifest;
use super::queue::QueueStats;
use super::runtime::{self, RuntimeInfo};
use super::session::{ModelSource, PoolConfig, SessionPool};

/// The native prior backend's name (not an ONNX model; implemented in `depth`).
pub const NATIVE_PRIOR_NAME: &str = "prior";
/// The embedded ONNX prior's name.
pub const EMBEDDED_PRIOR_NAME: &str = "prior-onnx";
/// `models/prior/manifest.toml`, compiled in.
pub const EMBEDDED_PRIOR_MANIFEST: &str = include_str!("../../models/prior/manifest.toml");
/// `models/prior/model.onnx`, compiled in.
pub const EMBEDDED_PRIOR_ONNX: &[u8] = include_bytes!("../../models/prior/model.onnx");

/// The embedded prior's manifest (its `base_dir` is the repository folder it came from, for
/// display only: the bytes are embedded).
pub fn embedded_prior_manifest() -> Manifest {
    Manifest::parse(EMBEDDED_PRIOR_MANIFEST, Path::new("models/prior"))
        .expect("models/prior/manifest.toml is valid (checked by tests)")
}

/// How the registry builds its pools.
#[derive(Debug, Clone, PartialEq)]
pub struct RegistryOptions {
    pub pool: PoolConfig,
    /// Also load the embedded `prior-onnx` (skipped when a configured model has that name).
    pub embedded_prior: bool,
}

impl Default for RegistryOptions {
    fn default() -> Self {
        RegistryOptions {
            pool: PoolConfig::default(),
            embedded_prior: true,
        }
    }
}

/// Whether a model can serve.
#[derive(Debug, Clone)]
pub enum ModelStatus {
    Ready(Arc<SessionPool>),
    Failed(EngineError),
}

struct Entry {
    name: String,
    source: String,
    manifest: Option<Manifest>,
    /// Configured by the user (counts for readiness); the embedded prior is optional.
    required: bool,
    status: ModelStatus,
}

/// What `/models` shows for one model.
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    pub name: String,
    /// Manifest path, or "embedded in the binary".
    pub source: String,
    /// `ready` or `failed`.
    #[schema(value_type = String, example = "ready")]
    pub status: &'static str,
    /// Why it failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Whether its failure makes the service unready.
    pub required: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub manifest: Option<Manifest>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pool: Option<PoolInfo>,
}

/// A ready model's pool.
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct PoolInfo {
    /// The execution provider the pool really runs on (`cpu`, `cuda`, `tensorrt`).
    #[schema(value_type = String, example = "cpu")]
    pub execution_provider: super::providers::Provider,
    pub workers: usize,
    pub intra_threads: usize,
    pub queue_capacity: usize,
    pub queue_depth: usize,
    pub max_batch: usize,
    pub batch_wait_us: u64,
    pub stats: QueueStats,
}

/// Every configured model by name.
pub struct Registry {
    entries: Vec<Entry>,
}

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list()
            .entries(self.entries.iter().map(|e| (&e.name, &e.status)))
            .finish()
    }
}

impl Registry {
    /// A registry with no ONNX models (the native prior still works elsewhere).
    pub fn empty() -> Registry {
        Registry {
            entries: Vec::new(),
        }
    }

    /// Loads every manifest in `paths` (files or folders), then the embedded prior when asked
    /// for. Never fails as a whole: each model is Ready or Failed with its reason.
    pub fn load(paths: &[PathBuf], options: &RegistryOptions) -> Registry {
        let mut registry = Registry::empty();
        for path in paths {
            let source = path.display().to_string();
            let manifest = match Manifest::load(path) {
                Ok(m) => m,
                Err(e) => {
                    tracing::error!(model = %source, "model not loaded: {e}");
                    registry.entries.push(Entry {
                        name: source.clone(),
                        source,
                        manifest: None,
                        required: true,
                        status: ModelStatus::Failed(e),
                    });
                    continue;
                }
            };
            let status = match registry.name_conflict(&manifest.name, &source) {
                Some(e) => ModelStatus::Failed(e),
                None => Self::start(&manifest, ModelSource::ManifestFile, &options.pool),
            };
            registry.push(manifest, source, true, status);
        }
        if options.embedded_prior
            && !registry
                .entries
                .iter()
                .any(|e| e.name == EMBEDDED_PRIOR_NAME)
        {
            let manifest = embedded_prior_manifest();
            let status = Self::start(
                &manifest,
                ModelSource::Static(EMBEDDED_PRIOR_ONNX),
                &options.pool,
            );
            registry.push(manifest, "embedded in the binary".into(), false, status);
        }
        registry
    }

    fn name_conflict(&self, name: &str, source: &str) -> Option<EngineError> {
        let detail = if name == NATIVE_PRIOR_NAME {
            format!(
                "the name {NATIVE_PRIOR_NAME:?} is reserved for the native prior backend; \
                 name the model something else (the ONNX prior is {EMBEDDED_PRIOR_NAME:?})"
            )
        } else if let Some(other) = self.entries.iter().find(|e| e.name == name) {
            format!(
                "the name {name:?} is already taken by the model from {}",
                other.source
            )
        } else {
            return None;
        };
        Some(EngineError::Manifest {
            path: source.to_string(),
            detail,
        })
    }

    fn start(manifest: &Manifest, source: ModelSource, pool: &PoolConfig) -> ModelStatus {
        match SessionPool::new(manifest.clone(), source, pool) {
            Ok(p) => ModelStatus::Ready(Arc::new(p)),
            Err(e) => {
                tracing::error!(model = %manifest.name, "model not loaded: {e}");
                ModelStatus::Failed(e)
            }
        }
    }

    fn push(&mut self, manifest: Manifest, source: String, required: bool, status: ModelStatus) {
        self.entries.push(Entry {
            name: manifest.name.clone(),
            source,
            manifest: Some(manifest),
            required,
            status,
        });
    }

    /// Opens one model outside a registry, as the CLI's `--model` names it: `prior-onnx` (the
    /// embedded prior) or a manifest file / model folder. `prior` is the native backend, not an
    /// ONNX model, and is refused here.
    pub fn open(spec: &str, pool: &PoolConfig) -> Result<SessionPool, EngineError> {
        if spec == EMBEDDED_PRIOR_NAME {
            return SessionPool::new(
                embedded_prior_manifest(),
                ModelSource::Static(EMBEDDED_PRIOR_ONNX),
                pool,
            );
        }
        let path = Path::new(spec);
        if spec == NATIVE_PRIOR_NAME || !path.exists() {
            return Err(EngineError::UnknownModel {
                name: spec.to_string(),
                available: format!(
                    "{EMBEDDED_PRIOR_NAME}, or a model folder / manifest file path \
                     ({NATIVE_PRIOR_NAME} is the native backend, not an ONNX model)"
                ),
            });
        }
        let manifest = Manifest::load(path)?;
        if manifest.name == NATIVE_PRIOR_NAME {
            return Err(Registry::empty()
                .name_conflict(&manifest.name, spec)
                .expect("the reserved name conflicts"));
        }
        SessionPool::new(manifest, ModelSource::ManifestFile, pool)
    }

    /// The pool serving `name`: `UnknownModel` (404) or `ModelUnavailable` (503) otherwise.
    pub fn get(&self, name: &str) -> Result<Arc<SessionPool>, EngineError> {
        match self.entries.iter().find(|e| e.name == name) {
            Some(Entry {
                status: ModelStatus::Ready(pool),
                ..
            }) => Ok(pool.clone()),
            Some(Entry {
                status: ModelStatus::Failed(e),
                ..
            }) => Err(EngineError::ModelUnavailable {
                name: name.to_string(),
                reason: e.to_string(),
            }),
            None => Err(EngineError::UnknownModel {
                name: name.to_string(),
                available: std::iter::once(NATIVE_PRIOR_NAME.to_string())
                    .chain(self.names())
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// Names of all entries (ready or not), in load order.
    pub fn names(&self) -> Vec<String> {
        self.entries.iter().map(|e| e.name.clone()).collect()
    }

    /// Every entry's status.
    pub fn status(&self, name: &str) -> Option<&ModelStatus> {
        self.entries
            .iter()
            .find(|e| e.name == name)
            .map(|e| &e.status)
    }

    /// For `/models`.
    pub fn list(&self) -> Vec<ModelInfo> {
        self.entries
            .iter()
            .map(|e| {
                let (status, error, pool) = match &e.status {
                    ModelStatus::Ready(p) => {
                        let s = p.settings();
                        let pool = PoolInfo {
                            execution_provider: p.provider(),
                            workers: s.workers,
                            intra_threads: s.intra_threads,
                            queue_capacity: s.queue_capacity,
                            queue_depth: p.queue_depth(),
                            max_batch: s.max_batch,
                            batch_wait_us: s.batch_wait_us,
                            stats: p.stats(),
                        };
                        ("ready", None, Some(pool))
                    }
                    ModelStatus::Failed(err) => ("failed", Some(err.to_string()), None),
                };
                ModelInfo {
                    name: e.name.clone(),
                    source: e.source.clone(),
                    status,
                    error,
                    required: e.required,
                    manifest: e.manifest.clone(),
                    pool,
                }
            })
            .collect()
    }

    /// `Ok` when every configured (required) model is ready and none is draining; otherwise the
    /// reasons, one per model.
    pub fn ready(&self) -> Result<(), Vec<String>> {
        let reasons: Vec<String> = self
            .entries
            .iter()
            .filter(|e| e.required)
            .filter_map(|e| match &e.status {
                ModelStatus::Ready(p) if p.is_closed() => {
                    Some(format!("model {}: shutting down", e.name))
                }
                ModelStatus::Ready(_) => None,
                ModelStatus::Failed(err) => Some(format!("model {}: {err}", e.name)),
            })
            .collect();
        if reasons.is_empty() {
            Ok(())
        } else {
            Err(reasons)
        }
    }

    /// ONNX Runtime's state (loading it if nobody has yet).
    pub fn runtime(&self) -> Result<RuntimeInfo, EngineError> {
        runtime::status()
    }

    /// Stops new submissions to every pool; queued jobs still run.
    pub fn close(&self) {
        for e in &self.entries {
            if let ModelStatus::Ready(p) = &e.status {
                p.close();
            }
        }
    }

    /// Closes every pool and waits, in total at most `grace`, for their queued and running
    /// jobs. `true` when all finished.
    pub fn shutdown(&self, grace: Duration) -> bool {
        self.close();
        let until = std::time::Instant::now() + grace;
        let mut all = true;
        for e in &self.entries {
            if let ModelStatus::Ready(p) = &e.status {
                let left = until.saturating_duration_since(std::time::Instant::now());
                all &= p.shutdown(left);
            }
        }
        all
    }
}
