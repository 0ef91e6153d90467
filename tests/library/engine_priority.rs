//! Worker threads run at the configured nice value (`aquadepth serve --worker-nice`), so the
//! async reactor preempts them; the default leaves them at the caller's priority.

use std::time::{Duration, Instant};

use aquadepth::engine::CpuPool;
use aquadepth::engine::priority::{current_thread_nice, set_worker_nice};

fn soon() -> Instant {
    Instant::now() + Duration::from_secs(10)
}

#[test]
#[cfg(target_os = "linux")]
fn workers_run_at_the_configured_nice_value_and_callers_are_untouched() {
    let base = current_thread_nice().expect("getpriority works");
    let default_pool = CpuPool::new("nice-default", 1, 2).unwrap();
    let seen = default_pool
        .run_blocking(soon(), current_thread_nice)
        .unwrap();
    assert_eq!(
        seen,
        Some(base),
        "default: workers keep the caller's priority"
    );

    // Relative to the test process's own value, which need not be 0.
    let want = (base + 7).min(19);
    set_worker_nice(want);
    let pool = CpuPool::new("nice-7", 2, 4).unwrap();
    for _ in 0..4 {
        let seen = pool.run_blocking(soon(), current_thread_nice).unwrap();
        assert_eq!(seen, Some(want));
    }
    // The calling thread and workers started earlier are unchanged.
    assert_eq!(current_thread_nice(), Some(base));
    let seen = default_pool
        .run_blocking(soon(), current_thread_nice)
        .unwrap();
    assert_eq!(seen, Some(base));

    // One test only: the setting is process-wide, so it is not split across threads.
    set_worker_nice(42);
    assert_eq!(aquadepth::engine::priority::worker_nice(), 19);
    set_worker_nice(-5);
    assert_eq!(aquadepth::engine::priority::worker_nice(), 0);
}
