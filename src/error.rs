//! The library's error type: every variant carries the context a user needs to act on it.

use std::path::PathBuf;

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Everything that can go wrong in the library, with context.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {message}")]
    Config { path: String, message: String },

    #[error("{path}: key `{key}`: {message}")]
    ConfigKey {
        path: String,
        key: String,
        message: String,
    },

    #[error("unknown device `{name}`; allowed: {allowed}")]
    UnknownDevice { name: String, allowed: String },

    #[error(
        "device `{name}` is not compiled into this binary (available: {available}); \
         rebuild with `--features {name}`"
    )]
    DeviceUnavailable { name: String, available: String },

    #[error("device `{name}` is compiled in but cannot run here: {missing} ({detail})")]
    NoAdapter {
        name: String,
        missing: String,
        detail: String,
    },

    #[error("unknown problem `{name}`; implemented: {allowed}")]
    UnknownProblem { name: String, allowed: String },

    #[error("{what}: expected {expected} values, got {found}")]
    Dimension {
        what: String,
        expected: usize,
        found: usize,
    },

    #[error("{what}: value `{value}` is not a finite number")]
    NotFinite { what: String, value: String },

    #[error("{path}: {message}")]
    Checkpoint { path: PathBuf, message: String },

    #[error(
        "training stopped at iteration {iteration}: the loss is {value}; \
         the last good checkpoint in {run_dir} is kept"
    )]
    Diverged {
        iteration: usize,
        value: f64,
        run_dir: PathBuf,
    },

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{0}")]
    Invalid(String),
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A checkpoint error on `path`.
    pub fn checkpoint(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        Error::Checkpoint {
            path: path.into(),
            message: message.to_string(),
        }
    }
}
