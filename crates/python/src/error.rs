//! The bindings' error type, its Python exceptions, and the guard that
//! keeps a Rust panic from reaching Python as one.

use pyo3::exceptions::{
    PyFileExistsError, PyFileNotFoundError, PyKeyError, PyOSError, PyRuntimeError, PyTypeError,
    PyValueError,
};
use pyo3::PyErr;

/// What can go wrong in a call from Python. Each variant is one Python
/// exception; the message names the argument or config key at fault.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A value of the right type but out of range, of the wrong shape, or
    /// not finite (`ValueError`).
    #[error("{0}")]
    Value(String),
    /// A value of the wrong type or dtype (`TypeError`).
    #[error("{0}")]
    Type(String),
    /// A config key that does not exist (`KeyError`).
    #[error("{0}")]
    Key(String),
    /// A file that is not there (`FileNotFoundError`).
    #[error("{0}")]
    NotFound(String),
    /// An output that is already there (`FileExistsError`).
    #[error("{0}")]
    Exists(String),
    /// Reading or writing a file failed (`OSError`).
    #[error("{0}")]
    Io(String),
    /// A call in the wrong state, or a failure inside the model
    /// (`RuntimeError`).
    #[error("{0}")]
    Runtime(String),
    /// A panic caught by [`guarded`]: a bug (`RuntimeError`).
    #[error("{0}")]
    Internal(String),
}

/// Results of the bindings.
pub type Result<T> = std::result::Result<T, Error>;

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        match e {
            Error::Value(m) => PyValueError::new_err(m),
            Error::Type(m) => PyTypeError::new_err(m),
            Error::Key(m) => PyKeyError::new_err(m),
            Error::NotFound(m) => PyFileNotFoundError::new_err(m),
            Error::Exists(m) => PyFileExistsError::new_err(m),
            Error::Io(m) => PyOSError::new_err(m),
            Error::Runtime(m) | Error::Internal(m) => PyRuntimeError::new_err(m),
        }
    }
}

impl From<aif_agent::AgentError> for Error {
    fn from(e: aif_agent::AgentError) -> Self {
        use aif_agent::AgentError as A;
        match e {
            A::Config { .. } | A::Parse(_) | A::DimensionMismatch { .. } | A::NonFinite { .. } => {
                Error::Value(e.to_string())
            }
            _ => Error::Runtime(e.to_string()),
        }
    }
}

impl From<aif_scene::SceneError> for Error {
    fn from(e: aif_scene::SceneError) -> Self {
        Error::Value(e.to_string())
    }
}

impl From<aif_experiments::ExperimentError> for Error {
    fn from(e: aif_experiments::ExperimentError) -> Self {
        use aif_experiments::ExperimentError as X;
        match e {
            X::Invalid { .. } => Error::Value(e.to_string()),
            X::Agent(a) => a.into(),
            X::Scene(s) => s.into(),
            X::Io { .. } | X::Output { .. } => Error::Io(e.to_string()),
        }
    }
}

/// The message of a caught panic payload.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}

/// Runs `f`, turning a panic inside it into [`Error::Internal`], so that no
/// panic unwinds into PyO3 (which would raise `PanicException`, a
/// `BaseException` that `except Exception` does not catch).
pub fn guarded<T>(what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => Err(Error::Internal(format!(
            "internal error in {what} (a bug in aif_attention, please report it): {}",
            panic_message(payload.as_ref())
        ))),
    }
}

/// Panics inside [`guarded`] with `message`: what the tests check a panic
/// becomes (`aif_attention._native._panic_inside_guard`).
#[pyo3::pyfunction]
pub fn _panic_inside_guard(message: &str) -> pyo3::PyResult<()> {
    Ok(guarded("_panic_inside_guard", || -> Result<()> {
        panic!("{message}")
    })?)
}
