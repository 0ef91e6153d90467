//! The one bounded-queue discipline both pools share (SPEC §5).
//!
//! A `Queue` is a bounded multi-consumer channel of `Job`s plus the rules around it:
//!
//! - `Queue::submit` never waits: a full queue is [`EngineError::QueueFull`] at once, a closed
//!   one [`EngineError::ShuttingDown`].
//! - `Queue::next_batch` (called by the pool's worker threads) drops jobs whose requester has
//!   gone without running them, answers jobs past their deadline with
//!   [`EngineError::DeadlineExceeded`] without running them, and hands the rest to the worker —
//!   one job, or up to `max` gathered for at most `wait` when the pool batches.
//! - `Queue::close` stops new submissions; workers drain what was queued and then see `None`.
//!
//! Every outcome is counted ([`QueueStats`]) and reported to the `metrics` facade.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};

use super::{EngineError, panic_text};

/// The reply side of a job: lets the queue see whether anyone still waits, and answer failures.
pub(crate) trait Reply: Send + 'static {
    /// The requester dropped its end (client gone).
    fn is_closed(&self) -> bool;
    /// Answers the job with an error instead of running it.
    fn fail(self, error: EngineError);
}

/// A queued job: its payload (work + reply), when it must have started by, when it was queued.
pub(crate) struct Job<P> {
    pub payload: P,
    pub deadline: Instant,
    pub enqueued: Instant,
}

/// Counters of one queue since it was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct QueueStats {
    /// Jobs accepted into the queue.
    pub submitted: u64,
    /// Jobs handed to a worker to run.
    pub started: u64,
    /// Submissions refused because the queue was full.
    pub rejected_full: u64,
    /// Submissions refused because the pool was closed.
    pub rejected_shutdown: u64,
    /// Jobs dropped unrun because the requester had gone.
    pub cancelled: u64,
    /// Jobs answered `DeadlineExceeded` unrun.
    pub expired: u64,
    /// Jobs whose run panicked (answered `Panicked`).
    pub panicked: u64,
}

#[derive(Default)]
struct Counters {
    submitted: AtomicU64,
    started: AtomicU64,
    rejected_full: AtomicU64,
    rejected_shutdown: AtomicU64,
    cancelled: AtomicU64,
    expired: AtomicU64,
    panicked: AtomicU64,
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// The queue's metric handles, registered once when the queue is made. A `metrics::…!` call
/// with labels builds its key and looks it up in the recorder's registry each time (~0.2 µs
/// with the Prometheus recorder, several per job); a handle records directly. Handles bind to
/// the recorder installed when the pool is created (the server installs it first).
struct Meters {
    depth: metrics::Gauge,
    wait: metrics::Histogram,
    queue_full: metrics::Counter,
    deadline: metrics::Counter,
    cancelled: metrics::Counter,
    shutdown: metrics::Counter,
}

impl Meters {
    fn new(pool: &Arc<str>) -> Meters {
        let rejections = |reason: &'static str| metrics::counter!("aquadepth_rejections_total", "pool" => pool.clone(), "reason" => reason);
        Meters {
            depth: metrics::gauge!("aquadepth_queue_depth", "pool" => pool.clone()),
            wait: metrics::histogram!("aquadepth_queue_wait_seconds", "pool" => pool.clone()),
            queue_full: rejections("queue_full"),
            deadline: rejections("deadline"),
            cancelled: rejections("cancelled"),
            shutdown: rejections("shutdown"),
        }
    }
}

/// A bounded job queue and the worker threads that consume it.
pub(crate) struct Queue<P> {
    pool: Arc<str>,
    capacity: usize,
    tx: Mutex<Option<Sender<Job<P>>>>,
    rx: Receiver<Job<P>>,
    counters: Counters,
    meters: Meters,
    workers: Mutex<Vec<JoinHandle<()>>>,
}

impl<P: Reply> Queue<P> {
    /// A queue holding at most `capacity` waiting jobs (at least 1).
    pub fn new(pool: &str, capacity: usize) -> Arc<Self> {
        let capacity = capacity.max(1);
        let (tx, rx) = crossbeam_channel::bounded(capacity);
        let pool: Arc<str> = Arc::from(pool);
        Arc::new(Queue {
            meters: Meters::new(&pool),
            pool,
            capacity,
            tx: Mutex::new(Some(tx)),
            rx,
            counters: Counters::default(),
            workers: Mutex::new(Vec::new()),
        })
    }

    pub fn pool(&self) -> &str {
        &self.pool
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Jobs waiting now.
    pub fn depth(&self) -> usize {
        self.rx.len()
    }

    pub fn is_closed(&self) -> bool {
        self.tx.lock().unwrap_or_else(|e| e.into_inner()).is_none()
    }

    pub fn stats(&self) -> QueueStats {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        QueueStats {
            submitted: get(&c.submitted),
            started: get(&c.started),
            rejected_full: get(&c.rejected_full),
            rejected_shutdown: get(&c.rejected_shutdown),
            cancelled: get(&c.cancelled),
            expired: get(&c.expired),
            panicked: get(&c.panicked),
        }
    }

    fn report_depth(&self) {
        self.meters.depth.set(self.rx.len() as f64);
    }

    /// Queues a job or refuses it at once.
    pub fn submit(&self, payload: P, deadline: Instant) -> Result<(), EngineError> {
        let guard = self.tx.lock().unwrap_or_else(|e| e.into_inner());
        let Some(tx) = guard.as_ref() else {
            bump(&self.counters.rejected_shutdown);
            self.meters.shutdown.increment(1);
            return Err(EngineError::ShuttingDown {
                pool: self.pool.to_string(),
            });
        };
        let job = Job {
            payload,
            deadline,
            enqueued: Instant::now(),
        };
        match tx.try_send(job) {
            Ok(()) => {
                drop(guard);
                bump(&self.counters.submitted);
                self.report_depth();
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                drop(guard);
                bump(&self.counters.rejected_full);
                self.meters.queue_full.increment(1);
                Err(EngineError::QueueFull {
                    pool: self.pool.to_string(),
                    capacity: self.capacity,
                })
            }
            // The receiver lives in `self`, so this cannot happen; answer as a closed pool.
            Err(TrySendError::Disconnected(_)) => {
                drop(guard);
                bump(&self.counters.rejected_shutdown);
                self.meters.shutdown.increment(1);
                Err(EngineError::ShuttingDown {
                    pool: self.pool.to_string(),
                })
            }
        }
    }

    /// Applies the skip rules: a job whose requester has gone is dropped, one past its deadline
    /// is answered `DeadlineExceeded`; `Some` means it may run.
    fn screen(&self, job: Job<P>) -> Option<Job<P>> {
        if job.payload.is_closed() {
            bump(&self.counters.cancelled);
            self.meters.cancelled.increment(1);
            return None;
        }
        let now = Instant::now();
        if now >= job.deadline {
            bump(&self.counters.expired);
            self.meters.deadline.increment(1);
            let waited = now.saturating_duration_since(job.enqueued);
            job.payload.fail(EngineError::DeadlineExceeded {
                pool: self.pool.to_string(),
                waited,
            });
            return None;
        }
        Some(job)
    }

    /// Blocks for the next live job, then (when `max > 1`) gathers more for at most `wait`,
    /// up to `max`. Every job is screened again just before it is handed out, so one whose
    /// requester left while the batch was being gathered does not run either. `None` once the
    /// queue is closed and drained: the worker should exit.
    pub fn next_batch(&self, max: usize, wait: Duration) -> Option<Vec<Job<P>>> {
        loop {
            let mut batch = Vec::with_capacity(max.max(1));
            while batch.is_empty() {
                let job = self.rx.recv().ok()?;
                // Reported on every take: a job screened out here never reaches the end.
                self.report_depth();
                batch.extend(self.screen(job));
            }
            if max > 1 {
                let until = Instant::now() + wait;
                while batch.len() < max {
                    let job = if wait.is_zero() {
                        match self.rx.try_recv() {
                            Ok(job) => job,
                            Err(_) => break,
                        }
                    } else {
                        match self.rx.recv_deadline(until) {
                            Ok(job) => job,
                            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {
                                break;
                            }
                        }
                    };
                    batch.extend(self.screen(job));
                }
                batch = batch.into_iter().filter_map(|j| self.screen(j)).collect();
                self.report_depth();
            }
            if batch.is_empty() {
                continue;
            }
            let now = Instant::now();
            for job in &batch {
                bump(&self.counters.started);
                self.meters
                    .wait
                    .record(now.saturating_duration_since(job.enqueued).as_secs_f64());
            }
            return Some(batch);
        }
    }

    /// Counts a job whose run panicked (the pool answers it).
    pub fn note_panic(&self) {
        bump(&self.counters.panicked);
    }

    /// Starts a worker thread named `name` running `body` (which should loop on `next_batch`).
    /// A panic that escapes `body` is caught and logged so that it cannot poison the pool's
    /// callers; the jobs it held are answered by their dropped reply senders.
    pub fn spawn_worker(
        self: &Arc<Self>,
        name: String,
        body: impl FnOnce() + Send + 'static,
    ) -> std::io::Result<()> {
        let pool = self.pool.clone();
        let handle = std::thread::Builder::new().name(name).spawn(move || {
            super::priority::apply_to_current_thread();
            if let Err(payload) = catch_unwind(AssertUnwindSafe(body)) {
                tracing::error!(pool = %pool, "worker thread panicked: {}", panic_text(payload.as_ref()));
            }
        })?;
        self.workers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(handle);
        Ok(())
    }

    /// Stops new submissions. Already queued jobs still run (drain).
    pub fn close(&self) {
        self.tx.lock().unwrap_or_else(|e| e.into_inner()).take();
    }

    /// Closes the queue and waits up to `grace` for the workers to finish the queued jobs.
    /// Returns whether they all finished in time (those that did not are left detached).
    pub fn shutdown(&self, grace: Duration) -> bool {
        self.close();
        let until = Instant::now() + grace;
        let handles = std::mem::take(&mut *self.workers.lock().unwrap_or_else(|e| e.into_inner()));
        let mut pending = handles;
        loop {
            let (done, rest): (Vec<_>, Vec<_>) = pending.into_iter().partition(|h| h.is_finished());
            for h in done {
                let _ = h.join();
            }
            pending = rest;
            if pending.is_empty() {
                return true;
            }
            if Instant::now() >= until {
                self.workers
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .extend(pending);
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Closes the queue and waits for the workers without limit.
    pub fn join(&self) {
        self.close();
        let handles = std::mem::take(&mut *self.workers.lock().unwrap_or_else(|e| e.into_inner()));
        for h in handles {
            let _ = h.join();
        }
    }
}

/// Reply through a tokio oneshot channel: the common case for both pools.
impl<T: Send + 'static> Reply for tokio::sync::oneshot::Sender<Result<T, EngineError>> {
    fn is_closed(&self) -> bool {
        tokio::sync::oneshot::Sender::is_closed(self)
    }
    fn fail(self, error: EngineError) {
        let _ = self.send(Err(error));
    }
}

/// Waits for the reply of a submitted job; a dropped sender means the worker died.
pub(crate) async fn await_reply<T>(
    rx: tokio::sync::oneshot::Receiver<Result<T, EngineError>>,
    pool: &str,
) -> Result<T, EngineError> {
    rx.await.unwrap_or_else(|_| {
        Err(EngineError::WorkerGone {
            pool: pool.to_string(),
        })
    })
}

/// Blocking form of [`await_reply`] (must not be called on an async runtime thread).
pub(crate) fn wait_reply<T>(
    rx: tokio::sync::oneshot::Receiver<Result<T, EngineError>>,
    pool: &str,
) -> Result<T, EngineError> {
    rx.blocking_recv().unwrap_or_else(|_| {
        Err(EngineError::WorkerGone {
            pool: pool.to_string(),
        })
    })
}
