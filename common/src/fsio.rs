//! Durable file replacement, the one way rfsr writes files that a crash must not
//! leave half-written (checkpoints, worker snapshots, the run folder's
//! `config.toml` and `run.json`): write a temporary file beside the target,
//! flush it to disk, rename it over the target, then flush the folder so that
//! the rename itself survives a power loss or an OS crash. At every instant the
//! target holds either its old or its new content, never a mix or nothing;
//! a write that fails (a full disk) removes its temporary file.
//!
//! Reading is bounded: every loader of a file from outside (configs, URDFs,
//! checkpoints and policies, worker snapshots, the metrics history) reads at
//! most its kind's [`Limit`], so a path that names a device that never ends
//! (`/dev/zero`, a link to it) or a file far larger than any of its kind is
//! refused with the limit named, instead of reading until memory runs out.
//! What a parser then allocates is bounded by the text it got.

use std::io::{Read, Write};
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

/// The most a loader reads of one file [bytes].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// A config file (`configs/paper.toml`: 13 kB): 4 MiB.
    Config,
    /// A robot description (`assets/panda.urdf`: 10 kB; meshes are not read):
    /// 64 MiB.
    Urdf,
    /// A checkpoint or shipped policy (JSON; the shipped policies: 0.36-0.47
    /// MB, a run's checkpoint about as much): 256 MiB.
    Checkpoint,
    /// A worker snapshot or a run's metrics history (0.43 MB after 611
    /// updates): 256 MiB.
    RunFile,
}

impl Limit {
    /// The limit [bytes].
    pub const fn bytes(self) -> u64 {
        match self {
            Limit::Config => 4 << 20,
            Limit::Urdf => 64 << 20,
            Limit::Checkpoint | Limit::RunFile => 256 << 20,
        }
    }
}

/// Reads `path` as UTF-8 text of at most `limit` bytes; a longer one (or a
/// device that never ends) is an `InvalidData` error naming the limit.
pub fn read_bounded(path: &Path, limit: Limit) -> std::io::Result<String> {
    let max = limit.bytes();
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(max + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "longer than the {} MiB a {} may have",
                max >> 20,
                match limit {
                    Limit::Config => "config",
                    Limit::Urdf => "robot description",
                    Limit::Checkpoint => "checkpoint",
                    Limit::RunFile => "run file",
                }
            ),
        ));
    }
    Ok(text)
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

/// Where a file's bytes go while it is made anew and after: a buffer until
/// [`Sink::persist`] writes it in one atomic replacement (a failure leaves
/// the old file whole), then the file itself, appended to. The run folder's
/// metrics files and TensorBoard event file are written this way.
#[derive(Debug)]
pub enum Sink {
    /// The new file's content so far.
    Buffer(Vec<u8>),
    /// The file, opened to append.
    File(std::fs::File),
}

impl Default for Sink {
    fn default() -> Sink {
        Sink::Buffer(Vec::new())
    }
}

impl Sink {
    /// Replaces `path` with the buffered bytes (atomically and durably, as
    /// [`write_atomic`]), then appends to it; a no-op once persisted.
    pub fn persist(&mut self, path: &Path) -> Result<(), WriteError> {
        if let Sink::Buffer(bytes) = self {
            write_atomic(path, bytes)?;
            let file = std::fs::OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(|source| WriteError {
                    path: path.to_path_buf(),
                    source,
                })?;
            *self = Sink::File(file);
        }
        Ok(())
    }
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Sink::Buffer(b) => b.write(buf),
            Sink::File(f) => f.write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Sink::Buffer(_) => Ok(()),
            Sink::File(f) => f.flush(),
        }
    }
}
