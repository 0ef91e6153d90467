//! Scheduling priority of the pools' worker threads.
//!
//! A worker keeps its core busy for milliseconds per job (decode, enhance, inference, encode),
//! while the async reactor's work per request — accept, read the body, answer a full queue
//! with 503, write a response — takes microseconds. At equal priority the kernel lets a
//! waking reactor thread wait behind a running worker for up to a scheduler slice (several
//! ms), which is what a rejected or finished request then waits. Running the workers at a
//! higher nice value than the reactor lets the reactor preempt them at once, and costs the
//! workers nothing while the reactor is idle — but when the reactor is never idle (clients
//! retrying every 503 at once) it also starves the workers, which is why `aquadepth serve`
//! defaults to 0 (docs/http.md, "Priorities"). [`set_worker_nice`] is set once by
//! `aquadepth serve` (`--worker-nice`); library users keep the default 0 (no change).
//!
//! Linux only (nice is per thread there); elsewhere it is a no-op. Raising a thread's nice
//! value needs no privilege, so this works in an unprivileged container.

use std::sync::atomic::{AtomicI32, Ordering};

/// Nice value for worker threads started from now on (0 = inherit, the default).
static WORKER_NICE: AtomicI32 = AtomicI32::new(0);

/// Sets the nice value (0..=19) that pool worker threads started afterwards apply to
/// themselves. Values outside 0..=19 are clamped (lowering priority below the process's
/// own would need a privilege).
pub fn set_worker_nice(nice: i32) {
    WORKER_NICE.store(nice.clamp(0, 19), Ordering::Relaxed);
}

/// The configured worker nice value.
pub fn worker_nice() -> i32 {
    WORKER_NICE.load(Ordering::Relaxed)
}

/// Applies the configured nice value to the calling thread (called by each worker at start).
pub(crate) fn apply_to_current_thread() {
    let nice = worker_nice();
    if nice == 0 {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid and setpriority have no memory-safety preconditions.
        let rc = unsafe {
            let tid = libc::gettid();
            libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice)
        };
        if rc != 0 {
            tracing::warn!(
                nice,
                error = %std::io::Error::last_os_error(),
                "cannot lower the worker thread's priority"
            );
        }
    }
}

/// The calling thread's nice value (Linux; `None` elsewhere or on error).
pub fn current_thread_nice() -> Option<i32> {
    #[cfg(target_os = "linux")]
    {
        // getpriority may legitimately return -1, so errors are told apart through errno.
        // SAFETY: as above; errno is thread-local.
        unsafe {
            *libc::__errno_location() = 0;
            let tid = libc::gettid();
            let v = libc::getpriority(libc::PRIO_PROCESS, tid as libc::id_t);
            (*libc::__errno_location() == 0).then_some(v)
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}
