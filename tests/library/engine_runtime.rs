//! A missing or wrong ONNX Runtime library is a clear error, never a panic, and work that needs
//! no ONNX model goes on. No test in this binary loads a real library, so every probe here
//! really reaches the loader.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use aquadepth::ErrorKind;
use aquadepth::engine::registry::{EMBEDDED_PRIOR_NAME, embedded_prior_manifest};
use aquadepth::engine::runtime::{self, LIBRARY_NAME};
use aquadepth::engine::{
    CpuPool, EngineError, ModelSource, ModelStatus, PoolConfig, Registry, RegistryOptions,
    SessionPool,
};

const CHILD: &str = "AQUADEPTH_ENGINE_TEST_CHILD";

fn assert_names_the_remedy(err: &EngineError) {
    assert!(matches!(err, EngineError::RuntimeMissing { .. }), "{err:?}");
    assert_eq!(err.kind(), ErrorKind::Unavailable);
    let text = err.to_string();
    assert!(text.contains("scripts/install-ort.sh"), "{text}");
    assert!(text.contains("ORT_DYLIB_PATH"), "{text}");
}

#[test]
fn probing_a_nonexistent_path_is_a_clear_error() {
    let err = runtime::probe(Path::new("/nonexistent/dir/libonnxruntime.so")).unwrap_err();
    assert_names_the_remedy(&err);
    assert!(
        err.to_string()
            .contains("/nonexistent/dir/libonnxruntime.so: no such file"),
        "{err}"
    );
}

#[test]
fn probing_a_file_that_is_not_a_library_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join(LIBRARY_NAME);
    std::fs::write(&fake, b"definitely not an ELF shared object").unwrap();
    let err = runtime::probe(&fake).unwrap_err();
    assert_names_the_remedy(&err);
    assert!(err.to_string().contains("failed to load"), "{err}");
}

/// A real shared library that is not ONNX Runtime: the C library this process runs on.
fn libc_path() -> Option<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|p| {
            Path::new(p)
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("libc.so"))
        })
        .map(PathBuf::from)
}

#[test]
#[cfg(target_os = "linux")]
fn probing_another_shared_library_is_a_clear_error() {
    let libc = libc_path().expect("a Linux process maps its libc");
    let err = runtime::probe(&libc).unwrap_err();
    assert_names_the_remedy(&err);
    assert!(err.to_string().contains("OrtGetApiBase"), "{err}");
}

/// Runs `test` (a test of this module) again in a child process with ORT_DYLIB_PATH set to
/// `dylib`. Tests are named by their module path inside the test binary.
fn in_child(test: &str, dylib: &str) {
    let name = format!(
        "{}::{test}",
        module_path!().split_once("::").map_or("", |(_, m)| m)
    );
    let out = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", &name, "--nocapture", "--test-threads=1"])
        .env(CHILD, "1")
        .env("ORT_DYLIB_PATH", dylib)
        .output()
        .expect("the test binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "child failed:\n{stdout}\n{stderr}"
    );
}

#[test]
fn ort_dylib_path_to_nowhere_fails_clearly_and_cpu_work_goes_on() {
    if std::env::var_os(CHILD).is_none() {
        return in_child(
            "ort_dylib_path_to_nowhere_fails_clearly_and_cpu_work_goes_on",
            "/nonexistent/libonnxruntime.so",
        );
    }
    // Child: ORT_DYLIB_PATH is authoritative, so nothing else is tried.
    let candidates = runtime::candidates();
    assert_eq!(candidates.len(), 1, "{candidates:?}");
    let err = runtime::ensure().unwrap_err();
    assert_names_the_remedy(&err);
    let text = err.to_string();
    assert!(text.contains("/nonexistent/libonnxruntime.so"), "{text}");
    assert!(text.contains("$ORT_DYLIB_PATH"), "{text}");
    // Asked again: the same answer, from the cache.
    assert_eq!(runtime::ensure().unwrap_err(), err);

    // A model pool cannot start, and says why.
    let err = SessionPool::new(
        embedded_prior_manifest(),
        ModelSource::Static(aquadepth::engine::registry::EMBEDDED_PRIOR_ONNX),
        &PoolConfig::default(),
    )
    .unwrap_err();
    assert_names_the_remedy(&err);

    // The registry reports the optional prior as failed but stays ready; a configured model
    // makes it unready with the runtime's reason.
    let registry = Registry::load(&[], &RegistryOptions::default());
    assert!(matches!(
        registry.status(EMBEDDED_PRIOR_NAME),
        Some(ModelStatus::Failed(EngineError::RuntimeMissing { .. }))
    ));
    registry.ready().unwrap();
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/prior");
    let registry = Registry::load(&[models], &RegistryOptions::default());
    let reasons = registry.ready().unwrap_err();
    assert!(reasons[0].contains("scripts/install-ort.sh"), "{reasons:?}");
    assert_eq!(
        registry.get(EMBEDDED_PRIOR_NAME).unwrap_err().kind(),
        ErrorKind::Unavailable
    );
    let listed = serde_json::to_value(registry.list()).unwrap();
    assert_eq!(listed[0]["status"], "failed");
    assert!(
        listed[0]["error"]
            .as_str()
            .unwrap()
            .contains("ORT_DYLIB_PATH")
    );

    // Work that needs no ONNX model is unaffected.
    let pool = CpuPool::new("cpu", 1, 4).unwrap();
    let v = pool
        .run_blocking(Instant::now() + Duration::from_secs(10), || 21 * 2)
        .unwrap();
    assert_eq!(v, 42);
}

#[test]
fn ort_dylib_path_may_name_a_folder() {
    if std::env::var_os(CHILD).is_none() {
        let dir = tempfile::tempdir().unwrap();
        return in_child(
            "ort_dylib_path_may_name_a_folder",
            dir.path().to_str().unwrap(),
        );
    }
    let dir = PathBuf::from(std::env::var_os("ORT_DYLIB_PATH").unwrap());
    let candidates = runtime::candidates();
    assert_eq!(candidates.len(), 1);
    assert_eq!(candidates[0].path, dir.join(LIBRARY_NAME));
    let err = runtime::ensure().unwrap_err();
    assert!(err.to_string().contains("no such file"), "{err}");
}

#[test]
fn search_order_without_ort_dylib_path() {
    if std::env::var_os(CHILD).is_none() {
        return in_child("search_order_without_ort_dylib_path", "");
    }
    // Empty ORT_DYLIB_PATH counts as unset: project folders first, the system loader last.
    let candidates = runtime::candidates();
    let last = candidates.last().unwrap();
    assert_eq!(last.path, PathBuf::from(LIBRARY_NAME));
    assert_eq!(last.origin, "the system library search path");
    for c in &candidates[..candidates.len() - 1] {
        assert!(
            c.path.ends_with(Path::new(".ort/lib").join(LIBRARY_NAME)),
            "{c:?}"
        );
        assert!(c.path.is_file());
    }
}
