//! The library's [`Error`] as Python exceptions: one small hierarchy under `neural_oc.Error`,
//! each with the CLI's message; an interrupt is Python's own `KeyboardInterrupt`.

use neural_oc::Error as LibError;
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt};
use pyo3::prelude::*;

create_exception!(
    neural_oc,
    Error,
    PyException,
    "Every error of neural_oc (the CLI's message)."
);
create_exception!(
    neural_oc,
    ConfigError,
    Error,
    "A bad config: `.file` names the file (or `<config dict>`), `.key` the key (or None)."
);
create_exception!(
    neural_oc,
    CheckpointError,
    Error,
    "A run directory or checkpoint that cannot be read or written: `.path`."
);
create_exception!(
    neural_oc,
    DeviceError,
    Error,
    "An unknown device, one not compiled in, or one that cannot run here."
);
create_exception!(
    neural_oc,
    DimensionError,
    Error,
    "An array or vector of the wrong length or shape."
);
create_exception!(
    neural_oc,
    InvalidInputError,
    Error,
    "An argument out of range, or a number that is not finite."
);
create_exception!(
    neural_oc,
    LockedError,
    Error,
    "The run directory is in use by another training."
);
create_exception!(
    neural_oc,
    DivergedError,
    Error,
    "Training met a non-finite number (the last good checkpoint is kept)."
);
create_exception!(
    neural_oc,
    TooLargeError,
    Error,
    "A size that would not fit in memory, named by its key."
);
create_exception!(
    neural_oc,
    NonFiniteResultError,
    Error,
    "A result that is not a finite number."
);
create_exception!(
    neural_oc,
    IoError,
    Error,
    "A file that cannot be read or written: `.path`."
);

/// Adds the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("Error", py.get_type::<Error>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("CheckpointError", py.get_type::<CheckpointError>())?;
    m.add("DeviceError", py.get_type::<DeviceError>())?;
    m.add("DimensionError", py.get_type::<DimensionError>())?;
    m.add("InvalidInputError", py.get_type::<InvalidInputError>())?;
    m.add("LockedError", py.get_type::<LockedError>())?;
    m.add("DivergedError", py.get_type::<DivergedError>())?;
    m.add("TooLargeError", py.get_type::<TooLargeError>())?;
    m.add(
        "NonFiniteResultError",
        py.get_type::<NonFiniteResultError>(),
    )?;
    m.add("IoError", py.get_type::<IoError>())?;
    Ok(())
}

/// The Python exception of `error`, its message the CLI's.
pub fn to_py(error: LibError) -> PyErr {
    let message = error.to_string();
    Python::attach(|py| {
        let (err, attrs): (PyErr, Vec<(&str, Option<String>)>) = match &error {
            LibError::Config { path, .. } => (
                ConfigError::new_err(message),
                vec![("file", Some(path.clone())), ("key", None)],
            ),
            LibError::ConfigKey { path, key, .. } => (
                ConfigError::new_err(message),
                vec![("file", Some(path.clone())), ("key", Some(key.clone()))],
            ),
            LibError::UnknownProblem { .. } => (
                ConfigError::new_err(message),
                vec![("file", None), ("key", Some("problem.name".into()))],
            ),
            LibError::UnknownDevice { .. }
            | LibError::DeviceUnavailable { .. }
            | LibError::NoAdapter { .. } => (DeviceError::new_err(message), vec![]),
            LibError::Dimension { .. } => (DimensionError::new_err(message), vec![]),
            LibError::NotFinite { .. } | LibError::Invalid(_) => {
                (InvalidInputError::new_err(message), vec![])
            }
            LibError::Checkpoint { path, .. } => (
                CheckpointError::new_err(message),
                vec![("path", Some(path.display().to_string()))],
            ),
            LibError::Diverged { .. } => (DivergedError::new_err(message), vec![]),
            LibError::Locked { .. } => (LockedError::new_err(message), vec![]),
            LibError::Interrupted { .. } => (PyKeyboardInterrupt::new_err(message), vec![]),
            LibError::TooLarge { .. } => (TooLargeError::new_err(message), vec![]),
            LibError::NonFiniteResult { .. } => (NonFiniteResultError::new_err(message), vec![]),
            LibError::Io { path, .. } => (
                IoError::new_err(message),
                vec![("path", Some(path.display().to_string()))],
            ),
            _ => (Error::new_err(message), vec![]),
        };
        let value = err.value(py);
        for (name, v) in attrs {
            // Setting an attribute on a fresh exception instance cannot fail.
            let _ = value.setattr(name, v);
        }
        err
    })
}

/// A [`DimensionError`] with `message`.
pub fn dimension(message: String) -> PyErr {
    DimensionError::new_err(message)
}
