//! Durable file replacement, the one way rfsr writes files that a crash must not
//! leave half-written (checkpoints, worker snapshots, the run folder's
//! `config.toml` and `run.json`): write a temporary file beside the target,
//! flush it to disk, rename it over the target, then flush the folder so that
//! the rename itself survives a power loss or an OS crash. At every instant the
//! target holds either its old or its new content, never a mix or nothing;
//! a write that fails (a full disk) removes its temporary file.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Why a file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("unable to write {path}")]
pub struct WriteError {
    /// The file (or the temporary file or folder) that failed.
    pub path: PathBuf,
    /// The reason.
    pub source: std::io::Error,
}

/// Replaces `path` with `bytes` atomically and durably (see the module doc).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| WriteError { path: p, source }
    };
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    let tmp = path.with_file_name(name);
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()
    })();
    if let Err(source) = written {
        // A full disk or a failing device: the target keeps its old content,
        // and no half-written temporary file is left beside it.
        let _ = std::fs::remove_file(&tmp);
        return Err(WriteError { path: tmp, source });
    }
    std::fs::rename(&tmp, path).map_err(err(path))?;
    sync_folder(path).map_err(err(path))
}

/// Flushes the folder holding `path` (its entries: a rename or a new link).
/// A no-op where folders cannot be opened for syncing (not on Linux).
pub fn sync_folder(path: &Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    match std::fs::File::open(dir) {
        Ok(d) => d.sync_all().or_else(|e| {
            // Some file systems refuse fsync on folders; the rename stands.
            if e.kind() == std::io::ErrorKind::InvalidInput {
                Ok(())
            } else {
                Err(e)
            }
        }),
        Err(_) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The target ends with the new bytes, no temporary file is left, and the
    /// error of an impossible write names the file.
    #[test]
    fn replaces_the_file_and_names_failures() {
        let dir = std::env::temp_dir().join(format!("rfsr-fsio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.json");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert!(!dir.join("a.json.tmp").exists());
        let e = write_atomic(&dir.join("no/such/b.json"), b"x").unwrap_err();
        assert!(e.to_string().contains("b.json"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
