//! Crash-safe file output: write to a temporary sibling, sync, then rename.
//!
//! A rename within one directory is atomic on POSIX file systems, so readers
//! (and a run restarted after a crash) see either the old file or the complete
//! new one, never a truncated mix.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Writes `path` atomically: `write` fills a buffered writer on `path.tmp-<pid>`, which is synced and renamed over `path`.
///
/// On any error (including one returned by `write`) the temporary file is
/// removed and a previous file at `path` is left untouched. Every error
/// message starts with `path`.
pub fn write_atomic<F>(path: &Path, write: F) -> io::Result<()>
where
    F: FnOnce(&mut dyn Write) -> io::Result<()>,
{
    write_atomic_inner(path, write)
        .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))
}

/// Convenience: write bytes atomically.
///
/// Same guarantees and error messages as [`write_atomic`].
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

fn write_atomic_inner<F>(path: &Path, write: F) -> io::Result<()>
where
    F: FnOnce(&mut dyn Write) -> io::Result<()>,
{
    let tmp = temp_path(path)?;
    // The guard removes the temp file on every early return, and on a panic
    // inside `write`, so no stray `.tmp-*` files accumulate.
    let mut guard = TempGuard {
        path: tmp,
        armed: true,
    };
    let file = File::create(&guard.path)?;
    let mut out = BufWriter::new(file);
    write(&mut out)?;
    let file = out.into_inner().map_err(io::IntoInnerError::into_error)?;
    // Data must be on disk before the rename makes it visible; otherwise a
    // crash could leave a renamed but empty file.
    file.sync_all()?;
    drop(file);
    fs::rename(&guard.path, path)?;
    guard.armed = false;
    sync_parent_dir(path);
    Ok(())
}

/// `dir/name` -> `dir/name.tmp-<pid>`: same directory, so the rename cannot cross file systems.
fn temp_path(path: &Path) -> io::Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    Ok(path.with_file_name(tmp_name))
}

/// Persists the rename itself. Best effort: the file contents are already
/// durable, and some platforms cannot open or sync a directory.
fn sync_parent_dir(path: &Path) {
    #[cfg(unix)]
    {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
    }
    #[cfg(not(unix))]
    let _ = path;
}

struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir_entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .expect("read_dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_new_and_replaces_existing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("out.txt");
        write_bytes_atomic(&p, b"first").expect("write 1");
        assert_eq!(fs::read(&p).expect("read"), b"first");
        write_atomic(&p, |w| {
            w.write_all(b"sec")?;
            w.write_all(b"ond")
        })
        .expect("write 2");
        assert_eq!(fs::read(&p).expect("read"), b"second");
        assert_eq!(dir_entries(dir.path()), vec!["out.txt"]);
    }

    #[test]
    fn failing_writer_keeps_old_file_and_removes_temp() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("state.bin");
        write_bytes_atomic(&p, b"old contents").expect("write old");
        let err = write_atomic(&p, |w| {
            // Enough to overflow BufWriter's buffer, so bytes really reach the temp file.
            w.write_all(&vec![7u8; 64 * 1024])?;
            Err(io::Error::other("simulated failure"))
        })
        .expect_err("must fail");
        assert!(err.to_string().contains("state.bin"), "{err}");
        assert!(err.to_string().contains("simulated failure"), "{err}");
        assert_eq!(fs::read(&p).expect("read"), b"old contents");
        assert_eq!(dir_entries(dir.path()), vec!["state.bin"]);
    }

    #[test]
    fn missing_directory_error_names_path() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("no_such_dir").join("f.txt");
        let err = write_bytes_atomic(&p, b"x").expect_err("must fail");
        assert_eq!(err.kind(), io::ErrorKind::NotFound);
        assert!(err.to_string().contains("no_such_dir"), "{err}");
    }
}
