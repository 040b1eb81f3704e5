//! Atomic file writes: every file vop writes goes to a temporary file in the same directory, is
//! fsynced, then renamed over the target. A crash or a kill leaves either the old file or the new one.
//! The result has the permissions of a normally created file (0666 less the umask), or those of
//! the file it replaces: a pairs file or report must stay readable by another user's COLMAP or web
//! process, which a private temporary file's 0600 would not be.

use crate::error::{IoError, Result};
use std::io::Write;
use std::path::Path;

/// Writes the bytes produced by `fill` to `path` atomically.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut dyn Write) -> std::io::Result<()>,
{
    let dir = parent_dir(path);
    let mut tmp = temp_file_for(path, dir, ".vop-tmp-", "").map_err(|e| IoError::write(path, e))?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w).map_err(|e| IoError::write(path, e))?;
        w.flush().map_err(|e| IoError::write(path, e))?;
    }
    tmp.as_file()
        .sync_all()
        .map_err(|e| IoError::write(path, e))?;
    tmp.persist(path)
        .map_err(|e| IoError::write(path, e.error))?;
    Ok(())
}

/// The directory `path` lies in (`.` for a bare file name), where its temporary files go: a
/// rename is atomic only within one file system.
pub fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A temporary file in `dir` that will replace `target`: created with the target's permissions
/// if it exists, else with mode 0666 (the umask applies, as for any newly created file).
pub fn temp_file_for(
    target: &Path,
    dir: &Path,
    prefix: &str,
    suffix: &str,
) -> std::io::Result<tempfile::NamedTempFile> {
    let mut b = tempfile::Builder::new();
    b.prefix(prefix).suffix(suffix);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(target).map_or(0o666, |m| m.permissions().mode() & 0o7777);
        b.permissions(std::fs::Permissions::from_mode(mode));
    }
    #[cfg(not(unix))]
    let _ = target;
    b.tempfile_in(dir)
}

/// Writes a string to `path` atomically.
pub fn write_string_atomic(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_and_leaves_no_temp_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_string_atomic(&p, "one").unwrap();
        write_string_atomic(&p, "two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn written_files_get_the_permissions_of_a_created_file() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let created = dir.path().join("created.txt");
        std::fs::write(&created, "x").unwrap();
        let normal = std::fs::metadata(&created).unwrap().permissions().mode() & 0o777;
        let p = dir.path().join("a.txt");
        write_string_atomic(&p, "one").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&p), normal, "new file: 0666 less the umask, not 0600");
        // A replaced file keeps its own mode.
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        write_string_atomic(&p, "two").unwrap();
        assert_eq!(mode(&p), 0o640);
    }

    #[test]
    fn failed_fill_keeps_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_string_atomic(&p, "old").unwrap();
        let r = write_atomic(&p, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("boom"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
