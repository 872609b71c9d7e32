//! Output files: written beside their target under a temporary name and renamed into place
//! when complete (ARCHITECTURE.md, "Output files"). Two runs writing the same output each
//! leave a complete file and the last one wins; a crash leaves the partial file under its
//! temporary name, where `mm-replay` verifies what it holds.

use std::fs::File;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// Temporary names in one process differ by this counter (and from other processes by pid).
static NEXT_TEMP: AtomicU64 = AtomicU64::new(0);

/// One output file being written. Write to [`Output::path`] (or the file
/// [`Output::create`] opens), then `Output::commit`. Dropped uncommitted, the temporary file
/// is removed unless it was marked `Output::keep_partial`.
#[derive(Debug)]
pub struct Output {
    target: PathBuf,
    /// Where the bytes go: the temporary file, or the target itself when that is not a
    /// regular file (a device such as `/dev/null`, a FIFO), which cannot be replaced.
    path: PathBuf,
    force: bool,
    flag: String,
    keep_partial: bool,
    settled: bool,
}

impl Output {
    /// Plans an output at `target`, refusing an existing one unless `force`; `flag` is the
    /// option that named it, for the error. Nothing is created yet.
    pub fn new(target: &Path, force: bool, flag: &str) -> Result<Output> {
        let existing = std::fs::metadata(target).ok();
        if existing.is_some() && !force {
            return Err(exists(target, flag));
        }
        let path = match existing {
            Some(m) if !m.is_file() && !m.is_dir() => target.to_path_buf(),
            _ => temp_name(target),
        };
        Ok(Output {
            target: target.to_path_buf(),
            path,
            force,
            flag: flag.to_string(),
            keep_partial: false,
            settled: false,
        })
    }

    /// Keeps the temporary file when writing fails: a recording's closed chunks are worth
    /// verifying.
    pub(crate) fn keep_partial(mut self) -> Self {
        self.keep_partial = true;
        self
    }

    /// The file to write now.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file it becomes.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Opens [`Output::path`] for writing (a fresh temporary file).
    pub fn create(&self) -> Result<File> {
        let mut open = std::fs::OpenOptions::new();
        open.write(true);
        if self.path == self.target {
            open.create(true).truncate(true);
        } else {
            open.create_new(true);
        }
        open.open(&self.path).map_err(|e| {
            // Name the target: the temporary name is ours, the directory is the user's.
            Error::io(&self.target, e)
        })
    }

    /// Moves the complete file into place. Without `force` an output that appeared meanwhile
    /// is not replaced: the error names the temporary file, which is kept.
    pub(crate) fn commit(mut self) -> Result<PathBuf> {
        self.settled = true;
        if self.path == self.target {
            return Ok(self.target.clone());
        }
        let placed = if self.force {
            std::fs::rename(&self.path, &self.target)
        } else {
            // A hard link fails if the target exists, atomically; rename would replace it.
            match std::fs::hard_link(&self.path, &self.target) {
                Ok(()) => std::fs::remove_file(&self.path),
                Err(e) if e.kind() == ErrorKind::AlreadyExists => Err(e),
                // A file system without hard links: check, then rename.
                Err(_) if self.target.exists() => Err(ErrorKind::AlreadyExists.into()),
                Err(_) => std::fs::rename(&self.path, &self.target),
            }
        };
        match placed {
            Ok(()) => Ok(self.target.clone()),
            Err(e) if e.kind() == ErrorKind::AlreadyExists => Err(Error::invalid(
                &self.target,
                &self.flag,
                format!(
                    "appeared while this run wrote it; pass --force to overwrite it (this run is kept in {})",
                    self.path.display()
                ),
            )),
            Err(e) => {
                self.settled = false;
                Err(Error::io(&self.target, e))
            }
        }
    }
}

impl Drop for Output {
    fn drop(&mut self) {
        if !self.settled && !self.keep_partial && self.path != self.target {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn exists(target: &Path, flag: &str) -> Error {
    Error::invalid(target, flag, "exists; pass --force to overwrite it")
}

/// `dir/name.partial-<pid>-<n>.ext`: beside the target (so the rename stays on one file
/// system) and with the target's extension (so a kept recording still opens as `.mcap`, a
/// figure still draws as `.png`).
fn temp_name(target: &Path) -> PathBuf {
    let n = NEXT_TEMP.fetch_add(1, Ordering::Relaxed);
    let pid = std::process::id();
    let stem = target
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let name = match target.extension() {
        Some(ext) => format!("{stem}.partial-{pid}-{n}.{}", ext.to_string_lossy()),
        None => format!("{stem}.partial-{pid}-{n}"),
    };
    target.with_file_name(name)
}

/// Writes `bytes` to `target` through an [`Output`].
pub fn write_output(target: &Path, force: bool, flag: &str, bytes: &[u8]) -> Result<PathBuf> {
    let output = Output::new(target, force, flag)?;
    std::fs::write(output.path(), bytes).map_err(|e| Error::io(target, e))?;
    output.commit()
}

/// Whether `name` may become a file name by itself: `[A-Za-z0-9._-]`, not empty, `.` or
/// `..` — so a scenario's name cannot write outside the working directory.
pub(crate) fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name != "."
        && name != ".."
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// Whether two output paths name the same file, before either exists: compared as absolute
/// paths with `.` and `..` resolved, and through the file system when both exist.
pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    if let (Ok(x), Ok(y)) = (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        return x == y;
    }
    let normal = |p: &Path| -> Option<PathBuf> {
        let abs = std::path::absolute(p).ok()?;
        let mut out = PathBuf::new();
        for c in abs.components() {
            match c {
                std::path::Component::ParentDir => {
                    out.pop();
                }
                std::path::Component::CurDir => {}
                other => out.push(other),
            }
        }
        Some(out)
    };
    normal(a).is_some_and(|x| Some(x) == normal(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mm-fsutil-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn the_target_appears_only_when_committed() {
        let dir = scratch("commit");
        let target = dir.join("run.mcap");
        let out = Output::new(&target, false, "--out").unwrap();
        std::fs::write(out.path(), b"whole").unwrap();
        assert!(!target.exists(), "nothing at the target before the commit");
        assert!(out.path().to_string_lossy().ends_with(".mcap"));
        out.commit().unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"whole");
        assert_eq!(names(&dir), ["run.mcap"]);
    }

    #[test]
    fn an_uncommitted_output_leaves_nothing_unless_kept() {
        let dir = scratch("drop");
        let out = Output::new(&dir.join("a.png"), false, "--png").unwrap();
        std::fs::write(out.path(), b"half").unwrap();
        drop(out);
        assert!(names(&dir).is_empty());
        let out = Output::new(&dir.join("b.mcap"), false, "--out")
            .unwrap()
            .keep_partial();
        std::fs::write(out.path(), b"half").unwrap();
        let kept = out.path().to_path_buf();
        drop(out);
        assert_eq!(std::fs::read(&kept).unwrap(), b"half");
    }

    #[test]
    fn without_force_a_target_that_appears_meanwhile_is_kept_and_so_is_the_run() {
        let dir = scratch("race");
        let target = dir.join("r.mcap");
        let out = Output::new(&target, false, "--out").unwrap();
        std::fs::write(out.path(), b"mine").unwrap();
        std::fs::write(&target, b"theirs").unwrap();
        let temp = out.path().to_path_buf();
        let err = out.commit().unwrap_err().to_string();
        assert!(
            err.contains("pass --force") && err.contains(&*temp.to_string_lossy()),
            "{err}"
        );
        assert_eq!(std::fs::read(&target).unwrap(), b"theirs");
        assert_eq!(std::fs::read(&temp).unwrap(), b"mine");
        // And an existing target is refused before anything is written.
        let err = Output::new(&target, false, "--out").unwrap_err().to_string();
        assert!(
            err.ends_with("--out: exists; pass --force to overwrite it"),
            "{err}"
        );
    }

    #[test]
    fn concurrent_forced_writers_each_leave_a_whole_file() {
        let dir = scratch("concurrent");
        let target = dir.join("same.mcap");
        let writers: Vec<_> = (0..8u8)
            .map(|k| {
                let target = target.clone();
                std::thread::spawn(move || {
                    let out = Output::new(&target, true, "--out").unwrap();
                    std::fs::write(out.path(), vec![k; 1 << 16]).unwrap();
                    out.commit().unwrap();
                })
            })
            .collect();
        for w in writers {
            w.join().unwrap();
        }
        let bytes = std::fs::read(&target).unwrap();
        assert_eq!(bytes.len(), 1 << 16);
        assert!(bytes.iter().all(|&b| b == bytes[0]), "one writer's file, whole");
        assert_eq!(names(&dir), ["same.mcap"]);
    }

    #[test]
    fn the_same_output_under_two_spellings_is_one_file() {
        assert!(same_file(Path::new("x.mcap"), Path::new("./x.mcap")));
        assert!(same_file(Path::new("d/../x.mcap"), Path::new("x.mcap")));
        assert!(!same_file(Path::new("x.mcap"), Path::new("y.mcap")));
    }

    #[test]
    fn only_plain_names_become_file_names() {
        for ok in ["chapter-p1-p2", "a.b_c", "x1"] {
            assert!(is_plain_name(ok), "{ok}");
        }
        for bad in ["", ".", "..", "../../x", "/abs", "a/b", "a b", "é", "a\\b"] {
            assert!(!is_plain_name(bad), "{bad}");
        }
    }

    #[test]
    fn a_device_is_written_in_place() {
        let out = Output::new(Path::new("/dev/null"), true, "--out").unwrap();
        assert_eq!(out.path(), Path::new("/dev/null"));
        drop(out.create().unwrap());
        assert_eq!(out.commit().unwrap(), Path::new("/dev/null"));
    }
}
