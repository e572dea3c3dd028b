//! Why a config could not be used: [`ConfigError`], naming the file, key and line.

use std::path::PathBuf;

/// Why a config could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("unable to read the config {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key or a wrong type (the parser names the key
    /// and the line).
    #[error("unable to parse the config{} since {message}", path.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    Parse {
        /// The file, if read from one.
        path: Option<PathBuf>,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value outside its allowed range.
    #[error("config key `{key}` = {value} is out of range: {expected}")]
    OutOfRange {
        /// Dotted key, e.g. `reward.threshold`.
        key: &'static str,
        /// The value as written.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// A key of an older rfsr that was replaced.
    #[error("unable to use the config{} since `{old}` (line {line}) is no longer a key: {instead}", path.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    Replaced {
        /// The file, if read from one.
        path: Option<PathBuf>,
        /// Its 1-based line.
        line: usize,
        /// The old dotted key.
        old: &'static str,
        /// What to write instead.
        instead: &'static str,
    },
}
