//! citrus-loc errors as Python exceptions, and the guard every call into the library runs under.

use citrus_loc::Error;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::panic::{AssertUnwindSafe, catch_unwind};

/// The error's text without the "invalid input: " prefix (the caller names the argument instead).
pub fn message(e: &Error) -> String {
    match e {
        Error::InvalidInput(m) => m.clone(),
        e => e.to_string(),
    }
}

/// Bad input and bad file content: `ValueError`; a file that cannot be read: `OSError`
/// (`FileNotFoundError` when missing); model and GPU failures: `RuntimeError`.
pub fn to_py(e: Error) -> PyErr {
    match &e {
        Error::InvalidInput(_) => PyValueError::new_err(message(&e)),
        Error::BadBox { .. } | Error::SizeMismatch { .. } => PyValueError::new_err(e.to_string()),
        Error::FeatureDisabled { .. } => PyRuntimeError::new_err(e.to_string()),
        Error::File { .. } => PyValueError::new_err(e.to_string()),
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        Error::Io { .. } => PyOSError::new_err(e.to_string()),
        Error::NoAdapter(_) | Error::Gpu(_) | Error::DeviceLost(_) | Error::Model { .. } => {
            PyRuntimeError::new_err(e.to_string())
        }
    }
}

/// Runs `f` with the GIL released; its error becomes the matching exception and a panic a
/// `RuntimeError`, so that no panic reaches Python.
pub fn guarded<T, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce() -> citrus_loc::Result<T> + Send,
{
    match py.detach(move || catch_unwind(AssertUnwindSafe(f))) {
        Ok(r) => r.map_err(to_py),
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!("citrus-loc failed internally (panic): {msg}")))
        }
    }
}
