//! The command line's errors as Python exceptions.

use echolock_cli::error::CliError;
use pyo3::PyErr;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use std::path::Path;

/// Bad input (the command line's exit code 2) → `ValueError` with its one-line message;
/// anything else → `RuntimeError`.
pub fn cli(e: CliError) -> PyErr {
    if e.code() == 2 {
        PyValueError::new_err(e.to_string())
    } else {
        PyRuntimeError::new_err(e.to_string())
    }
}

/// Bad input found here (an argument of the wrong kind) → `ValueError`.
pub fn input(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// `OSError` (its subclass by errno: `FileNotFoundError`, `PermissionError`, …) unless
/// `path` can be opened for reading: the command line reports an unreadable file as bad
/// input, Python as what it is.
pub fn readable(path: &Path) -> Result<(), PyErr> {
    match std::fs::File::open(path) {
        Ok(_) => Ok(()),
        Err(e) => {
            let errno = e.raw_os_error().unwrap_or(0);
            Err(PyOSError::new_err((
                errno,
                e.to_string(),
                path.display().to_string(),
            )))
        }
    }
}
