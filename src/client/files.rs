//! The client's files: inputs (files, folders walked recursively for image extensions, `-`
//! for a list of paths on stdin), output names that mirror them (relative path + stem + the
//! output format's extension), and atomic writes (a hidden temporary file in the output
//! folder, renamed into place), so an interrupted run never leaves a half-written output
//! under its final name and a rerun can trust every output it finds.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// Extensions of camera images the server decodes.
pub const IMAGE_EXTENSIONS: &[&str] = &["png", "jpg", "jpeg", "tif", "tiff", "webp"];

/// Extensions of depth files `/evaluate` reads as predictions.
pub const DEPTH_EXTENSIONS: &[&str] = &["png", "tif", "tiff", "exr", "npy"];

/// Prefix of temporary files; the writer's process id follows, so a rerun can tell its own
/// leftovers from files another live run is writing.
const PART_PREFIX: &str = ".aquadepth-";
const PART_SUFFIX: &str = ".part";

/// One input and where its output goes, relative to the output folder (no extension yet).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Input {
    pub path: PathBuf,
    /// The path the output mirrors: the file name for a file argument, the path below the
    /// folder for a folder argument.
    pub rel: PathBuf,
}

impl Input {
    /// The output path in `outdir` with extension `ext`.
    pub fn output(&self, outdir: &Path, ext: &str) -> PathBuf {
        outdir.join(self.rel.with_extension(ext))
    }
}

fn has_ext(p: &Path, exts: &[&str]) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| exts.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

fn walk(root: &Path, dir: &Path, exts: &[&str], out: &mut Vec<Input>) -> Result<(), String> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| format!("cannot list {}: {e}", dir.display()))?;
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for p in paths {
        let hidden = p
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with('.'));
        if hidden {
            continue;
        }
        // Symbolic links are followed: datasets are often linked in rather than copied.
        let Ok(meta) = std::fs::metadata(&p) else {
            continue;
        };
        if meta.is_dir() {
            walk(root, &p, exts, out)?;
        } else if meta.is_file() && has_ext(&p, exts) {
            let rel = p.strip_prefix(root).unwrap_or(&p).to_path_buf();
            out.push(Input { path: p, rel });
        }
    }
    Ok(())
}

fn add(arg: &Path, exts: &[&str], out: &mut Vec<Input>) -> Result<(), String> {
    let meta = std::fs::metadata(arg).map_err(|e| format!("input {}: {e}", arg.display()))?;
    if meta.is_dir() {
        walk(arg, arg, exts, out)
    } else {
        let name = arg
            .file_name()
            .ok_or_else(|| format!("input {} has no file name", arg.display()))?;
        out.push(Input {
            path: arg.to_path_buf(),
            rel: PathBuf::from(name),
        });
        Ok(())
    }
}

/// The inputs the arguments name, in order (folders sorted). `-` reads one path per line
/// from `stdin` (blank lines ignored). Two inputs that would write the same output (`a.png`
/// and `a.jpg`, or the same file twice) are an error, naming both, before anything is sent.
pub fn collect_inputs(
    args: &[PathBuf],
    exts: &[&str],
    out_ext: &str,
    stdin: impl BufRead,
) -> Result<Vec<Input>, String> {
    let mut inputs = Vec::new();
    let mut stdin = Some(stdin);
    for arg in args {
        if arg.as_os_str() == "-" {
            let Some(reader) = stdin.take() else {
                return Err("'-' (read paths from stdin) is given more than once".into());
            };
            for line in reader.lines() {
                let line = line.map_err(|e| format!("reading stdin: {e}"))?;
                let line = line.trim();
                if !line.is_empty() {
                    add(Path::new(line), exts, &mut inputs)?;
                }
            }
        } else {
            add(arg, exts, &mut inputs)?;
        }
    }
    let mut seen: BTreeMap<PathBuf, &Path> = BTreeMap::new();
    for i in &inputs {
        let out = i.rel.with_extension(out_ext);
        if let Some(first) = seen.insert(out.clone(), &i.path) {
            return Err(format!(
                "{} and {} would both be written to {}",
                first.display(),
                i.path.display(),
                out.display()
            ));
        }
    }
    Ok(inputs)
}

/// Write `bytes` to `path` through a temporary file in the same folder and a rename, so the
/// path holds either nothing or the whole output. (No fsync: the risk addressed is a killed
/// client, not a power cut.)
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let prefix = format!("{PART_PREFIX}{}-", std::process::id());
    let mut tmp = tempfile::Builder::new()
        .prefix(&prefix)
        .suffix(PART_SUFFIX)
        .tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// The process id in a temporary file's name, if it is one of ours.
fn part_owner(name: &str) -> Option<i32> {
    let rest = name.strip_prefix(PART_PREFIX)?.strip_suffix(PART_SUFFIX)?;
    rest.split('-').next()?.parse().ok()
}

fn alive(pid: i32) -> bool {
    // SAFETY: kill with signal 0 only checks whether the process exists.
    pid > 0
        && (unsafe { libc::kill(pid, 0) } == 0
            || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH))
}

/// Remove the temporary files a killed run left in `outdir` (recursively); files of runs
/// still alive are left alone. Returns how many were removed.
pub fn remove_stale_parts(outdir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(outdir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let p = e.path();
        let Ok(ft) = e.file_type() else { continue };
        if ft.is_dir() {
            removed += remove_stale_parts(&p);
        } else if let Some(pid) = e.file_name().to_str().and_then(part_owner)
            && !alive(pid)
            && std::fs::remove_file(&p).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_are_mirrored_and_collisions_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("in/sub")).unwrap();
        for f in [
            "in/b.png",
            "in/a.JPG",
            "in/sub/c.tif",
            "in/notes.txt",
            "in/.hidden.png",
        ] {
            std::fs::write(d.join(f), b"x").unwrap();
        }
        let got = collect_inputs(&[d.join("in")], IMAGE_EXTENSIONS, "png", &b""[..]).unwrap();
        let rels: Vec<_> = got.iter().map(|i| i.rel.clone()).collect();
        assert_eq!(
            rels,
            [PathBuf::from("a.JPG"), "b.png".into(), "sub/c.tif".into()]
        );
        assert_eq!(
            got[2].output(Path::new("/o"), "png"),
            Path::new("/o/sub/c.png")
        );

        let list = format!(
            "{}\n\n{}\n",
            d.join("in/b.png").display(),
            d.join("in/sub/c.tif").display()
        );
        let got = collect_inputs(&["-".into()], IMAGE_EXTENSIONS, "png", list.as_bytes()).unwrap();
        assert_eq!(got[1].rel, PathBuf::from("c.tif"));

        std::fs::write(d.join("in/b.jpg"), b"x").unwrap();
        let err = collect_inputs(&[d.join("in")], IMAGE_EXTENSIONS, "png", &b""[..]).unwrap_err();
        assert!(err.contains("b.png") && err.contains("b.jpg"), "{err}");
        assert!(collect_inputs(&[d.join("nope")], IMAGE_EXTENSIONS, "png", &b""[..]).is_err());
    }

    #[test]
    fn atomic_writes_leave_no_temporary_and_stale_ones_are_cleaned() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("x/y.png");
        write_atomic(&out, b"abc").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"abc");
        assert_eq!(std::fs::read_dir(dir.path().join("x")).unwrap().count(), 1);
        // A leftover of a dead process (pid far above any pid_max) and one of ours.
        let dead = dir.path().join("x/.aquadepth-2147483600-abc.part");
        let ours = dir
            .path()
            .join(format!("x/.aquadepth-{}-abc.part", std::process::id()));
        std::fs::write(&dead, b"half").unwrap();
        std::fs::write(&ours, b"half").unwrap();
        assert_eq!(remove_stale_parts(dir.path()), 1);
        assert!(!dead.exists() && ours.exists());
    }
}
