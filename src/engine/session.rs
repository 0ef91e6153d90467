//! ONNX Runtime sessions: [`ModelSession`] (one validated session) and [`SessionPool`] (one
//! session per OS thread behind a bounded queue, with optional dynamic batching).
//!
//! Each worker thread owns its session outright, so runs never contend for a lock, and each
//! session has an explicit intra-op thread count: `workers × intra_threads` is what the pool
//! asks of the machine (the defaults give `cores × 1`).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ort::session::Session;
use ort::value::{Outlet, TensorRef};
use tokio::sync::oneshot;

use super::manifest::{Manifest, TensorInfo};
use super::providers::{self, Provider};
use super::queue::{self, Queue, QueueStats, Reply};
use super::{EngineError, panic_text, runtime};

/// Where a model's bytes come from.
#[derive(Debug, Clone)]
pub enum ModelSource {
    /// The `.onnx` file named by the manifest ([`Manifest::model_path`]).
    ManifestFile,
    /// A file elsewhere.
    File(PathBuf),
    /// Bytes compiled into the binary (the embedded prior).
    Static(&'static [u8]),
    /// Bytes in memory.
    Memory(Arc<[u8]>),
}

impl ModelSource {
    /// Human-readable origin (for `/models` and messages).
    pub fn describe(&self, manifest: &Manifest) -> String {
        match self {
            ModelSource::ManifestFile => manifest.model_path().display().to_string(),
            ModelSource::File(p) => p.display().to_string(),
            ModelSource::Static(_) => "embedded in the binary".to_string(),
            ModelSource::Memory(_) => "in memory".to_string(),
        }
    }

    fn bytes(&self, manifest: &Manifest) -> Result<Arc<[u8]>, EngineError> {
        let path = match self {
            ModelSource::ManifestFile => manifest.model_path(),
            ModelSource::File(p) => p.clone(),
            ModelSource::Static(b) => return Ok(Arc::from(*b)),
            ModelSource::Memory(b) => return Ok(b.clone()),
        };
        std::fs::read(&path)
            .map(Arc::from)
            .map_err(|e| EngineError::ModelLoad {
                model: manifest.name.clone(),
                detail: format!("cannot read the model file {}: {e}", path.display()),
            })
    }
}

/// Pool settings before a manifest's overrides; see [`PoolConfig::resolve`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PoolConfig {
    /// Sessions (= worker threads) per model; `None`: cores ÷ intra-op threads.
    pub workers: Option<usize>,
    /// Intra-op threads per session; `None`: 1.
    pub intra_threads: Option<usize>,
    /// Jobs that may wait in the queue beyond the running ones.
    pub queue_capacity: usize,
    /// Largest batch gathered into one run (only for models with a dynamic batch dimension).
    pub max_batch: usize,
    /// How long a worker that holds one job waits for more to fill a batch.
    pub batch_wait: Duration,
    /// Run each session once on zeros at load, so the first request does not pay for it.
    pub warmup: bool,
    /// Execution providers to try in order (a manifest's own list wins); see
    /// [`super::providers`].
    pub providers: Vec<Provider>,
    /// GPU device of the `cuda`/`tensorrt` providers (a manifest's `device_id` wins).
    pub device_id: i32,
}

impl Default for PoolConfig {
    fn default() -> Self {
        PoolConfig {
            workers: None,
            intra_threads: None,
            queue_capacity: 32,
            max_batch: 1,
            batch_wait: Duration::from_millis(2),
            warmup: true,
            providers: vec![Provider::Cpu],
            device_id: 0,
        }
    }
}

/// Pool settings after defaults and manifest overrides.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ResolvedPool {
    pub workers: usize,
    pub intra_threads: usize,
    pub queue_capacity: usize,
    pub max_batch: usize,
    /// Microseconds.
    pub batch_wait_us: u64,
}

impl PoolConfig {
    /// From the server's flags.
    pub fn from_serve(cfg: &crate::config::ServeConfig) -> PoolConfig {
        PoolConfig {
            workers: cfg.workers,
            intra_threads: cfg.intra_threads,
            queue_capacity: cfg.queue_capacity,
            max_batch: cfg.max_batch,
            batch_wait: Duration::from_micros(cfg.batch_wait_us),
            warmup: true,
            providers: cfg.execution_providers.0.clone(),
            device_id: cfg.device_id,
        }
    }

    /// The providers and device a model tries: its manifest's, else this config's.
    pub fn providers_for(&self, manifest: &Manifest) -> (Vec<Provider>, i32) {
        (
            manifest
                .execution_providers
                .clone()
                .unwrap_or_else(|| self.providers.clone()),
            manifest.device_id.unwrap_or(self.device_id),
        )
    }

    /// Manifest overrides win over this config, which wins over the defaults
    /// (intra-op threads 1, workers = cores ÷ intra-op threads). Batching only applies to models
    /// whose batch dimension is dynamic.
    pub fn resolve(&self, manifest: &Manifest) -> ResolvedPool {
        let intra_threads = manifest
            .intra_threads
            .or(self.intra_threads)
            .unwrap_or(1)
            .max(1);
        let workers = manifest
            .workers
            .or(self.workers)
            .unwrap_or_else(|| (crate::config::available_cores() / intra_threads).max(1))
            .max(1);
        let max_batch = if manifest.dynamic_batch {
            manifest.max_batch.unwrap_or(self.max_batch).max(1)
        } else {
            1
        };
        ResolvedPool {
            workers,
            intra_threads,
            queue_capacity: manifest
                .queue_capacity
                .unwrap_or(self.queue_capacity)
                .max(1),
            max_batch,
            batch_wait_us: u64::try_from(self.batch_wait.as_micros()).unwrap_or(u64::MAX),
        }
    }
}

fn tensor_info(outlet: &Outlet) -> TensorInfo {
    let dtype = outlet.dtype();
    TensorInfo {
        name: outlet.name().to_string(),
        element: dtype.tensor_type().map(|t| t.to_string()),
        dims: dtype
            .tensor_shape()
            .map(|s| s.iter().copied().collect())
            .unwrap_or_default(),
    }
}

/// One loaded, validated ONNX Runtime session for a manifest.
pub struct ModelSession {
    manifest: Arc<Manifest>,
    session: Session,
    provider: Provider,
}

impl std::fmt::Debug for ModelSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelSession")
            .field("model", &self.manifest.name)
            .finish_non_exhaustive()
    }
}

impl ModelSession {
    /// Loads the model from `source` with `intra_threads` intra-op threads and validates the
    /// manifest against the graph. Needs ONNX Runtime ([`EngineError::RuntimeMissing`]).
    pub fn load(
        manifest: &Manifest,
        source: &ModelSource,
        intra_threads: usize,
    ) -> Result<ModelSession, EngineError> {
        let bytes = source.bytes(manifest)?;
        Self::from_bytes(
            Arc::new(manifest.clone()),
            &bytes,
            intra_threads,
            &[Provider::Cpu],
            0,
        )
    }

    /// A session on the first of `providers` that works (module [`super::providers`]): each
    /// one skipped is logged with its reason when a later one exists; when none works the
    /// error lists every reason.
    fn from_bytes(
        manifest: Arc<Manifest>,
        bytes: &[u8],
        intra_threads: usize,
        providers: &[Provider],
        device_id: i32,
    ) -> Result<ModelSession, EngineError> {
        let runtime = runtime::ensure()?;
        let load_err = |detail: String| EngineError::ModelLoad {
            model: manifest.name.clone(),
            detail,
        };
        let mut reasons = Vec::new();
        let mut chosen = None;
        for (k, &provider) in providers.iter().enumerate() {
            let attempt = catch_unwind(AssertUnwindSafe(|| {
                let builder = Session::builder(runtime.environment())
                    .map_err(|e| e.to_string())?
                    .with_intra_threads(intra_threads.max(1))
                    .map_err(|e| e.to_string())?
                    .with_inter_threads(1)
                    .map_err(|e| e.to_string())?;
                let mut builder = providers::register(provider, device_id, builder)?;
                builder.commit_from_memory(bytes).map_err(|e| e.to_string())
            }))
            .unwrap_or_else(|p| Err(format!("ort panicked: {}", panic_text(p.as_ref()))));
            match attempt {
                Ok(session) => {
                    chosen = Some((session, provider));
                    break;
                }
                Err(why) => {
                    if let Some(next) = providers.get(k + 1) {
                        tracing::warn!(
                            model = %manifest.name,
                            provider = %provider,
                            next = %next,
                            "execution provider {provider} skipped: {why}"
                        );
                    }
                    reasons.push(format!("{provider}: {why}"));
                }
            }
        }
        let Some((session, provider)) = chosen else {
            return Err(load_err(format!(
                "no execution provider of [{}] could run it: {}",
                providers
                    .iter()
                    .map(|p| p.name())
                    .collect::<Vec<_>>()
                    .join(", "),
                reasons.join("; ")
            )));
        };
        let inputs: Vec<TensorInfo> = session.inputs().iter().map(tensor_info).collect();
        let outputs: Vec<TensorInfo> = session.outputs().iter().map(tensor_info).collect();
        manifest
            .check_graph(&inputs, &outputs)
            .map_err(|detail| EngineError::Manifest {
                path: format!("of {} in {}", manifest.name, manifest.base_dir.display()),
                detail: format!("does not match the graph {}: {detail}", manifest.file),
            })?;
        Ok(ModelSession {
            manifest,
            session,
            provider,
        })
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The execution provider this session runs on.
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// Runs `n` images (`n × 3 × H × W` values, CHW each) and returns `n × h × w` values.
    pub fn run(&mut self, data: &[f32], n: usize) -> Result<Vec<f32>, EngineError> {
        let m = &*self.manifest;
        let model = || m.name.clone();
        if n == 0 || data.len() != n * m.input_len() {
            return Err(EngineError::InvalidInput {
                model: model(),
                detail: format!(
                    "{} values for a batch of {n}; expected {} per image ({:?} = [C, H, W] \
                     after the batch)",
                    data.len(),
                    m.input_len(),
                    &m.input_shape(1)[1..]
                ),
            });
        }
        let infer_err = |e: ort::Error| EngineError::Inference {
            model: model(),
            detail: e.to_string(),
        };
        let shape = m.input_shape(n).map(|d| d as i64);
        let tensor = TensorRef::from_array_view((shape, data)).map_err(infer_err)?;
        let outputs = self.session.run(ort::inputs![tensor]).map_err(infer_err)?;
        let value = outputs
            .get(&m.output)
            .ok_or_else(|| EngineError::Inference {
                model: model(),
                detail: format!("the run produced no output {:?}", m.output),
            })?;
        let (out_shape, out) = value.try_extract_tensor::<f32>().map_err(infer_err)?;
        let expected = [
            n as i64,
            1,
            m.output_size[1] as i64,
            m.output_size[0] as i64,
        ];
        if **out_shape != expected {
            return Err(EngineError::Inference {
                model: model(),
                detail: format!(
                    "output {:?} has shape {:?}, but the manifest implies {expected:?}",
                    m.output, &**out_shape
                ),
            });
        }
        Ok(out.to_vec())
    }
}

/// The answer to one [`SessionPool::infer`].
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    /// The output map, `h × w` values row-major (`output_size` of the manifest).
    pub output: Vec<f32>,
    /// From submission until the run started (queueing plus batch gathering).
    pub queue_wait: Duration,
    /// The session run (shared by the whole batch).
    pub run_time: Duration,
    /// How many requests shared the run.
    pub batch: usize,
}

struct InferJob {
    input: Vec<f32>,
    reply: oneshot::Sender<Result<Inference, EngineError>>,
}

impl Reply for InferJob {
    fn is_closed(&self) -> bool {
        self.reply.is_closed()
    }
    fn fail(self, error: EngineError) {
        let _ = self.reply.send(Err(error));
    }
}

/// A model's sessions, one per worker thread, behind one bounded queue.
pub struct SessionPool {
    manifest: Arc<Manifest>,
    settings: ResolvedPool,
    provider: Provider,
    queue: Arc<Queue<InferJob>>,
}

impl std::fmt::Debug for SessionPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SessionPool")
            .field("model", &self.manifest.name)
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

impl SessionPool {
    /// Loads `workers` sessions (validating the first against the manifest), warms each up,
    /// and starts their threads. Any failure is returned and no thread is left running.
    pub fn new(
        manifest: Manifest,
        source: ModelSource,
        config: &PoolConfig,
    ) -> Result<SessionPool, EngineError> {
        let settings = config.resolve(&manifest);
        let (mut providers, device_id) = config.providers_for(&manifest);
        let bytes = source.bytes(&manifest)?;
        let manifest = Arc::new(manifest);
        let mut sessions = Vec::with_capacity(settings.workers);
        for i in 0..settings.workers {
            let mut session = ModelSession::from_bytes(
                manifest.clone(),
                &bytes,
                settings.intra_threads,
                &providers,
                device_id,
            )?;
            // The other sessions go straight to the provider the first one found.
            providers = vec![session.provider()];
            if config.warmup {
                // The first session also proves that a full batch runs when batching is on.
                let n = if i == 0 { settings.max_batch } else { 1 };
                let zeros = vec![0.0f32; n * manifest.input_len()];
                session.run(&zeros, n).map_err(|e| EngineError::ModelLoad {
                    model: manifest.name.clone(),
                    detail: format!("warm-up run failed: {e}"),
                })?;
            }
            sessions.push(session);
        }
        let provider = sessions
            .first()
            .map_or(Provider::Cpu, ModelSession::provider);
        let queue: Arc<Queue<InferJob>> = Queue::new(&manifest.name, settings.queue_capacity);
        for (i, session) in sessions.into_iter().enumerate() {
            let q = queue.clone();
            let spawned = queue.spawn_worker(format!("ort-{}-{i}", manifest.name), move || {
                worker(q, session, settings)
            });
            if let Err(e) = spawned {
                queue.close();
                return Err(EngineError::ModelLoad {
                    model: manifest.name.clone(),
                    detail: format!("cannot start a worker thread: {e}"),
                });
            }
        }
        tracing::info!(
            model = %manifest.name,
            workers = settings.workers,
            intra_threads = settings.intra_threads,
            queue_capacity = settings.queue_capacity,
            max_batch = settings.max_batch,
            execution_provider = %provider,
            "model loaded"
        );
        Ok(SessionPool {
            manifest,
            settings,
            provider,
            queue,
        })
    }

    fn check_input(&self, input: &[f32]) -> Result<(), EngineError> {
        if input.len() == self.manifest.input_len() {
            return Ok(());
        }
        Err(EngineError::InvalidInput {
            model: self.manifest.name.clone(),
            detail: format!(
                "{} values; expected {} (3 × {} × {}, CHW)",
                input.len(),
                self.manifest.input_len(),
                self.manifest.input_size[1],
                self.manifest.input_size[0]
            ),
        })
    }

    /// Queues one image (`3 × H × W` f32, CHW, in the manifest's input space). Fails at once
    /// when the queue is full or closed; dropping the receiver before the run cancels the job.
    pub fn submit(
        &self,
        input: Vec<f32>,
        deadline: Instant,
    ) -> Result<oneshot::Receiver<Result<Inference, EngineError>>, EngineError> {
        self.check_input(&input)?;
        let (reply, rx) = oneshot::channel();
        self.queue.submit(InferJob { input, reply }, deadline)?;
        Ok(rx)
    }

    /// Runs one image through the model. Errors: `QueueFull`, `ShuttingDown`,
    /// `DeadlineExceeded` (not started by `deadline`), `InvalidInput`, `Inference`, `Panicked`.
    pub async fn infer(
        &self,
        input: Vec<f32>,
        deadline: Instant,
    ) -> Result<Inference, EngineError> {
        let rx = self.submit(input, deadline)?;
        queue::await_reply(rx, self.queue.pool()).await
    }

    /// Blocking form of [`SessionPool::infer`], for threads outside an async runtime.
    pub fn infer_blocking(
        &self,
        input: Vec<f32>,
        deadline: Instant,
    ) -> Result<Inference, EngineError> {
        let rx = self.submit(input, deadline)?;
        queue::wait_reply(rx, self.queue.pool())
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn name(&self) -> &str {
        &self.manifest.name
    }

    /// The execution provider every session of the pool runs on.
    pub fn provider(&self) -> Provider {
        self.provider
    }

    pub fn settings(&self) -> ResolvedPool {
        self.settings
    }

    pub fn queue_depth(&self) -> usize {
        self.queue.depth()
    }

    pub fn stats(&self) -> QueueStats {
        self.queue.stats()
    }

    pub fn is_closed(&self) -> bool {
        self.queue.is_closed()
    }

    /// Stops new submissions; queued jobs still run.
    pub fn close(&self) {
        self.queue.close();
    }

    /// Closes and waits up to `grace` for queued and running jobs; `true` when all finished.
    pub fn shutdown(&self, grace: Duration) -> bool {
        self.queue.shutdown(grace)
    }

    /// Closes and waits for queued and running jobs without limit.
    pub fn join(&self) {
        self.queue.join();
    }
}

impl Drop for SessionPool {
    fn drop(&mut self) {
        // Workers drain the queue, drop their sessions and exit on their own.
        self.queue.close();
    }
}

fn worker(queue: Arc<Queue<InferJob>>, mut session: ModelSession, settings: ResolvedPool) {
    let model: Arc<str> = Arc::from(session.manifest.name.as_str());
    let out_len = session.manifest.output_len();
    let wait = Duration::from_micros(settings.batch_wait_us);
    // Registered once per worker, not looked up per run (see `queue::Meters`).
    let inference_seconds = metrics::histogram!(
        "aquadepth_inference_seconds",
        "model" => model.clone(),
        "provider" => session.provider().name()
    );
    let batch_size = metrics::histogram!("aquadepth_batch_size", "model" => model.clone());
    while let Some(batch) = queue.next_batch(settings.max_batch, wait) {
        let n = batch.len();
        let started = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| {
            if n == 1 {
                session.run(&batch[0].payload.input, 1)
            } else {
                let mut data = Vec::with_capacity(n * session.manifest.input_len());
                for job in &batch {
                    data.extend_from_slice(&job.payload.input);
                }
                session.run(&data, n)
            }
        }));
        let run_time = started.elapsed();
        inference_seconds.record(run_time.as_secs_f64());
        batch_size.record(n as f64);
        match result {
            Ok(Ok(mut output)) => {
                // The first request keeps the run's vector (truncated to its own map), so a
                // single request is answered without copying; the others get copies.
                let rest: Vec<Vec<f32>> = output
                    .get(out_len..)
                    .unwrap_or_default()
                    .chunks_exact(out_len)
                    .map(<[f32]>::to_vec)
                    .collect();
                output.truncate(out_len);
                let outputs = std::iter::once(output).chain(rest);
                for (job, output) in batch.into_iter().zip(outputs) {
                    let _ = job.payload.reply.send(Ok(Inference {
                        output,
                        queue_wait: started.saturating_duration_since(job.enqueued),
                        run_time,
                        batch: n,
                    }));
                }
            }
            Ok(Err(e)) => {
                tracing::warn!(model = %model, "inference failed: {e}");
                for job in batch {
                    let _ = job.payload.reply.send(Err(e.clone()));
                }
            }
            Err(payload) => {
                let detail = panic_text(payload.as_ref());
                tracing::error!(model = %model, "inference panicked: {detail}");
                for job in batch {
                    queue.note_panic();
                    let _ = job.payload.reply.send(Err(EngineError::Panicked {
                        pool: model.to_string(),
                        detail: detail.clone(),
                    }));
                }
            }
        }
    }
}
