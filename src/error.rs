//! The library's error type: every variant carries the context a user needs to act on it.

use std::path::PathBuf;

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Everything that can go wrong in the library, with context. Non-exhaustive, so that a new kind
/// of failure is a new variant without breaking a caller's `match`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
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

    /// Training met a non-finite number; nothing was written from the bad parameters.
    #[error("training stopped at iteration {iteration}: {what} is {value}; {kept}")]
    Diverged {
        iteration: usize,
        /// What turned non-finite (`the training loss`, `the validation loss`, …).
        what: String,
        value: f64,
        /// Which checkpoint is kept (or that none was committed), as a sentence.
        kept: String,
    },

    /// Another process holds the run directory.
    #[error(
        "{dir} is in use by another training ({holder}); wait for it to end, stop it, \
         or train into another directory"
    )]
    Locked { dir: PathBuf, holder: String },

    /// SIGINT or SIGTERM: training stopped after a committed checkpoint.
    #[error("interrupted after iteration {iteration}; {message}")]
    Interrupted { iteration: usize, message: String },

    /// A size that would not fit in memory, named by the key that makes it so.
    #[error("{origin}: `{key}` {detail}; reduce it")]
    TooLarge {
        origin: String,
        key: String,
        /// `= VALUE needs about … of memory, more than the … allowed (why)`.
        detail: String,
    },

    /// A result that is not a finite number.
    #[error("{what} is not finite ({value}): {advice}")]
    NonFiniteResult {
        what: String,
        value: String,
        advice: String,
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

    /// A config error raised where only "config" was known (building a trainer from a parsed
    /// config), with `origin` (the file) in its place; any other error unchanged.
    pub fn in_config(self, origin: &str) -> Self {
        match self {
            Error::Config { path, message } if path == "config" => Error::Config {
                path: origin.to_string(),
                message,
            },
            Error::ConfigKey { path, key, message } if path == "config" => Error::ConfigKey {
                path: origin.to_string(),
                key,
                message,
            },
            other => other,
        }
    }
}
