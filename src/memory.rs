//! Process-wide memory allocator settings.
//!
//! Every frame allocates a few MiB of short-lived buffers (decoded pixels, the enhancement's
//! tables and intermediate image, encoded bytes). glibc's allocator serves blocks above its
//! mmap threshold (128 KiB at start) with fresh mappings and trims the top of its heaps when
//! they are freed, so the next frame touches brand-new pages: about 850 page faults, each
//! zeroing a page in the kernel, per 640×480 `fusion` frame — 0.6 ms, ~14 % of the
//! enhancement's time on this machine (`aquadepth bench enhance`, measured with and without
//! the equivalent `GLIBC_TUNABLES`). [`retain_freed_memory`] keeps those pages mapped and
//! reuses them instead.
//!
//! The cost is that the process's resident memory stays at its high-water mark rather than
//! shrinking between bursts. The server bounds that mark already (workers × queue capacity ×
//! request size), so that is the better trade for a service whose latency is the point.

/// Largest block still served from the heap (glibc's own upper bound for the setting is
/// 32 MiB on 64-bit; a 4K RGB frame is 24.9 MB). Larger blocks keep their own mappings.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;

/// Free memory at the top of a heap kept before it is handed back to the kernel.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD: libc::c_int = 256 << 20;

/// Ask the allocator to keep freed memory for reuse (glibc: `mallopt`); a no-op elsewhere.
/// Call once, early, before threads start allocating. Returns whether the settings applied.
pub fn retain_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes allocator parameters; it is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn settings_are_accepted_by_glibc() {
        // mallopt returns 0 for a value outside its range (e.g. a threshold above 32 MiB).
        assert!(super::retain_freed_memory());
    }
}
