//! Finding and loading the ONNX Runtime shared library, once per process.
//!
//! `ort` is built with `load-dynamic`: nothing links against ONNX Runtime, and the library is
//! opened here on first use. Search order (first hit wins):
//!
//! 1. `$ORT_DYLIB_PATH` when set and non-empty: a library file, or a folder holding
//!    `libonnxruntime.so`. When it is set it is the only candidate, so a wrong value is reported
//!    rather than silently replaced by another library.
//! 2. `.ort/lib/libonnxruntime.so` (what `scripts/install-ort.sh` writes) under the current
//!    directory, under the source tree this binary was built from (`CARGO_MANIFEST_DIR`), and
//!    under the executable's folder.
//! 3. `libonnxruntime.so` through the system loader's default search (`LD_LIBRARY_PATH`,
//!    ld.so cache).
//!
//! Every failure — no file, not a shared library, no `OrtGetApiBase`, a version older than
//! `ort` needs, even a panic inside `ort` — becomes [`EngineError::RuntimeMissing`] with what
//! was tried; the outcome is cached, so later callers get the same answer at no cost.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use super::{EngineError, panic_text};

/// File name of the library on this platform (`libonnxruntime.so` on Linux).
#[cfg(target_os = "windows")]
pub const LIBRARY_NAME: &str = "onnxruntime.dll";
/// File name of the library on this platform (`libonnxruntime.so` on Linux).
#[cfg(target_os = "macos")]
pub const LIBRARY_NAME: &str = "libonnxruntime.dylib";
/// File name of the library on this platform (`libonnxruntime.so` on Linux).
#[cfg(not(any(target_os = "windows", target_os = "macos")))]
pub const LIBRARY_NAME: &str = "libonnxruntime.so";

/// The loaded ONNX Runtime: where it came from and the process-wide `ort` environment that
/// every session is created in.
pub struct Runtime {
    path: PathBuf,
    build_info: String,
    environment: ort::environment::Environment,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("path", &self.path)
            .field("build_info", &self.build_info)
            .finish_non_exhaustive()
    }
}

impl Runtime {
    /// The library file that was loaded (or the bare name when the system loader found it).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// ONNX Runtime's own build description (version, commit).
    pub fn build_info(&self) -> &str {
        &self.build_info
    }

    /// The `ort` environment sessions are built in.
    pub fn environment(&self) -> &ort::environment::Environment {
        &self.environment
    }

    /// Serialisable summary (for `/models` and start-up logs).
    pub fn info(&self) -> RuntimeInfo {
        RuntimeInfo {
            path: self.path.display().to_string(),
            build_info: self.build_info.clone(),
        }
    }
}

/// What `/models` says about the runtime.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RuntimeInfo {
    pub path: String,
    pub build_info: String,
}

/// One place the library may be, and why it is on the list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Candidate {
    pub path: PathBuf,
    pub origin: &'static str,
}

static RUNTIME: OnceLock<Result<Runtime, String>> = OnceLock::new();
// `ort` keeps the first library it opened for the whole process; remember which one, so that a
// later explicit load of another path is refused instead of silently "succeeding".
static LOADED_LIBRARY: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Loads ONNX Runtime on first call (see the module docs for the search order) and returns it.
pub fn ensure() -> Result<&'static Runtime, EngineError> {
    RUNTIME
        .get_or_init(|| load_first(&candidates()))
        .as_ref()
        .map_err(|detail| EngineError::RuntimeMissing {
            detail: detail.clone(),
        })
}

/// Whether the runtime is loaded (or loadable): `Ok(info)` or the reason it is not.
pub fn status() -> Result<RuntimeInfo, EngineError> {
    ensure().map(Runtime::info)
}

/// The candidates, in search order, given the current environment.
pub fn candidates() -> Vec<Candidate> {
    if let Some(value) = std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()) {
        let path = PathBuf::from(value);
        let path = if path.is_dir() {
            path.join(LIBRARY_NAME)
        } else {
            path
        };
        return vec![Candidate {
            path,
            origin: "$ORT_DYLIB_PATH",
        }];
    }
    let mut bases: Vec<(PathBuf, &'static str)> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        bases.push((cwd, "the current directory"));
    }
    bases.push((
        PathBuf::from(env!("CARGO_MANIFEST_DIR")),
        "the source tree of this build",
    ));
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_path_buf))
    {
        bases.push((dir, "the executable's folder"));
    }
    let mut out: Vec<Candidate> = Vec::new();
    for (base, origin) in bases {
        let path = base.join(".ort").join("lib").join(LIBRARY_NAME);
        if path.is_file() && !out.iter().any(|c| c.path == path) {
            out.push(Candidate { path, origin });
        }
    }
    out.push(Candidate {
        path: PathBuf::from(LIBRARY_NAME),
        origin: "the system library search path",
    });
    out
}

/// Tries the candidates in order; the first that loads becomes the process's runtime.
fn load_first(candidates: &[Candidate]) -> Result<Runtime, String> {
    // A library opened earlier by `probe` is the one `ort` uses, whatever the search says.
    let previous = LOADED_LIBRARY
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    if let Some(path) = previous {
        return build_environment(&path);
    }
    let mut tried = Vec::new();
    for candidate in candidates {
        match open_library(&candidate.path) {
            Ok(()) => return build_environment(&candidate.path),
            Err(e) => tried.push(format!(
                "{} (from {}): {e}",
                candidate.path.display(),
                candidate.origin
            )),
        }
    }
    Err(format!("tried {}", tried.join("; ")))
}

/// Opens the library at `path` into `ort` (no environment yet). Errors are plain text.
fn open_library(path: &Path) -> Result<(), String> {
    let mut loaded = LOADED_LIBRARY.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(previous) = loaded.as_ref() {
        return if previous == path {
            Ok(())
        } else {
            Err(format!(
                "this process already loaded ONNX Runtime from {}",
                previous.display()
            ))
        };
    }
    // A path with a folder part must exist; a bare name goes to the system loader.
    if path.components().count() > 1 && !path.exists() {
        return Err("no such file".to_string());
    }
    match catch_unwind(AssertUnwindSafe(|| ort::init_from(path).map(|_| ()))) {
        Ok(Ok(())) => {
            *loaded = Some(path.to_path_buf());
            Ok(())
        }
        Ok(Err(e)) => Err(e.to_string()),
        Err(payload) => Err(format!(
            "ort panicked while loading it: {}",
            panic_text(payload.as_ref())
        )),
    }
}

fn build_environment(path: &Path) -> Result<Runtime, String> {
    let built = catch_unwind(AssertUnwindSafe(|| {
        let environment = ort::init_from(path)
            .map_err(|e| e.to_string())?
            .with_name("aquadepth")
            .with_telemetry(false)
            .build()
            .map_err(|e| e.to_string())?;
        Ok::<_, String>((environment, ort::info().to_string()))
    }));
    match built {
        Ok(Ok((environment, build_info))) => Ok(Runtime {
            path: path.to_path_buf(),
            build_info,
            environment,
        }),
        Ok(Err(e)) => Err(format!(
            "{} loaded, but creating the ONNX Runtime environment failed: {e}",
            path.display()
        )),
        Err(payload) => Err(format!(
            "{} loaded, but ort panicked creating the environment: {}",
            path.display(),
            panic_text(payload.as_ref())
        )),
    }
}

/// Loads the library from exactly `path`, bypassing the search (for diagnostics and tests).
/// Returns what [`ensure`] would say for that single candidate; it does not create the shared
/// environment. After a library was loaded, only that same path succeeds.
pub fn probe(path: &Path) -> Result<(), EngineError> {
    open_library(path).map_err(|e| EngineError::RuntimeMissing {
        detail: format!("{}: {e}", path.display()),
    })
}
