//! CPU time of the calling thread, for the benchmarks (`aquadepth bench`, `benches/`): on a
//! shared machine wall time mostly measures waiting for a core, thread CPU time does not.

/// Nanoseconds of CPU time the calling thread has used (`CLOCK_THREAD_CPUTIME_ID`); `None`
/// where that clock is not available (outside Linux, or if the call fails).
pub fn thread_cpu_ns() -> Option<u64> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: timespec is plain integers, so all-zero is a valid value; clock_gettime
        // writes one timespec to a valid, exclusively borrowed location.
        let mut ts: libc::timespec = unsafe { std::mem::zeroed() };
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(target_os = "linux")]
    fn counts_this_threads_work() {
        let start = super::thread_cpu_ns().expect("the thread CPU clock works on Linux");
        let mut x = 0u64;
        while super::thread_cpu_ns().unwrap() < start + 2_000_000 {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        // Sleeping uses no CPU time: far less than the 50 ms slept is counted.
        let before = super::thread_cpu_ns().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert!(super::thread_cpu_ns().unwrap() - before < 25_000_000);
        assert!(x > 0);
    }
}
