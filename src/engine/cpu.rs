//! The bounded CPU pool: decode, enhancement, the native prior and encoding run here, on the
//! pool's own OS threads, so that no request work runs on the async reactor (SPEC §5).
//!
//! ```no_run
//! # async fn demo() -> Result<(), aquadepth::engine::EngineError> {
//! use std::time::{Duration, Instant};
//! let pool = aquadepth::engine::CpuPool::new("cpu", 2, 32)?;
//! let sum = pool.run(Instant::now() + Duration::from_secs(5), || 2 + 2).await?;
//! assert_eq!(sum, 4);
//! # Ok(()) }
//! ```

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

use super::queue::{self, Queue, QueueStats, Reply};
use super::{EngineError, panic_text};

/// A type-erased closure with its reply channel.
trait Task: Send + 'static {
    fn is_closed(&self) -> bool;
    /// Runs the closure and sends its result; returns whether it panicked.
    fn run(self: Box<Self>, pool: &str) -> bool;
    fn fail(self: Box<Self>, error: EngineError);
}

struct Closure<F, T> {
    f: F,
    reply: oneshot::Sender<Result<T, EngineError>>,
}

impl<F, T> Task for Closure<F, T>
where
    F: FnOnce() -> T + Send + 'static,
    T: Send + 'static,
{
    fn is_closed(&self) -> bool {
        self.reply.is_closed()
    }

    fn run(self: Box<Self>, pool: &str) -> bool {
        let Closure { f, reply } = *self;
        match catch_unwind(AssertUnwindSafe(f)) {
            Ok(value) => {
                let _ = reply.send(Ok(value));
                false
            }
            Err(payload) => {
                let detail = panic_text(payload.as_ref());
                tracing::error!(pool, "job panicked: {detail}");
                let _ = reply.send(Err(EngineError::Panicked {
                    pool: pool.to_string(),
                    detail,
                }));
                true
            }
        }
    }

    fn fail(self: Box<Self>, error: EngineError) {
        let _ = self.reply.send(Err(error));
    }
}

impl Reply for Box<dyn Task> {
    fn is_closed(&self) -> bool {
        (**self).is_closed()
    }
    fn fail(self, error: EngineError) {
        Task::fail(self, error)
    }
}

/// A fixed set of worker threads behind one bounded queue.
pub struct CpuPool {
    queue: Arc<Queue<Box<dyn Task>>>,
    workers: usize,
}

impl std::fmt::Debug for CpuPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CpuPool")
            .field("name", &self.queue.pool())
            .field("workers", &self.workers)
            .field("capacity", &self.queue.capacity())
            .finish()
    }
}

impl CpuPool {
    /// Starts `workers` threads (at least 1) named `{name}-{i}` behind a queue of `capacity`
    /// waiting jobs (at least 1). Fails only if the OS refuses a thread.
    pub fn new(name: &str, workers: usize, capacity: usize) -> Result<CpuPool, EngineError> {
        let workers = workers.max(1);
        let queue: Arc<Queue<Box<dyn Task>>> = Queue::new(name, capacity);
        for i in 0..workers {
            let q = queue.clone();
            queue
                .spawn_worker(format!("{name}-{i}"), move || {
                    while let Some(batch) = q.next_batch(1, Duration::ZERO) {
                        for job in batch {
                            if job.payload.run(q.pool()) {
                                q.note_panic();
                            }
                        }
                    }
                })
                .map_err(|e| {
                    queue.close();
                    EngineError::Panicked {
                        pool: name.to_string(),
                        detail: format!("cannot start worker thread: {e}"),
                    }
                })?;
        }
        Ok(CpuPool { queue, workers })
    }

    /// Queues `f`; the returned receiver gets its result. Fails at once when the queue is full
    /// or closed. Dropping the receiver before the job starts cancels it.
    pub fn submit<T, F>(
        &self,
        deadline: Instant,
        f: F,
    ) -> Result<oneshot::Receiver<Result<T, EngineError>>, EngineError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        let (reply, rx) = oneshot::channel();
        let task: Box<dyn Task> = Box::new(Closure { f, reply });
        self.queue.submit(task, deadline)?;
        Ok(rx)
    }

    /// Runs `f` on a pool thread and returns its value. Errors: `QueueFull`, `ShuttingDown`,
    /// `DeadlineExceeded` (not started by `deadline`), `Panicked`. Dropping the future before
    /// the job starts means it never runs.
    pub async fn run<T, F>(&self, deadline: Instant, f: F) -> Result<T, EngineError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        let rx = self.submit(deadline, f)?;
        queue::await_reply(rx, self.queue.pool()).await
    }

    /// Blocking form of [`CpuPool::run`] for threads outside an async runtime (CLI, benches).
    pub fn run_blocking<T, F>(&self, deadline: Instant, f: F) -> Result<T, EngineError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        let rx = self.submit(deadline, f)?;
        queue::wait_reply(rx, self.queue.pool())
    }

    pub fn name(&self) -> &str {
        self.queue.pool()
    }

    pub fn workers(&self) -> usize {
        self.workers
    }

    pub fn capacity(&self) -> usize {
        self.queue.capacity()
    }

    /// Jobs waiting now.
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

impl Drop for CpuPool {
    fn drop(&mut self) {
        // Workers finish what is queued and exit on their own; nobody waits for them here.
        self.queue.close();
    }
}
