//! The crate's error type.

/// Errors of the scene layer.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// A number that must be finite is not.
    #[error("{what} is not finite ({value})")]
    NonFinite {
        /// Which input.
        what: String,
        /// The value.
        value: f64,
    },
    /// A parameter is out of its domain.
    #[error("invalid scene parameter '{name}': {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: String,
        /// Why it was refused.
        reason: String,
    },
    /// A buffer has the wrong length.
    #[error("{what}: expected length {expected}, found {found}")]
    DimensionMismatch {
        /// Which buffer.
        what: String,
        /// Required length.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// An object index does not exist.
    #[error("no object {index} (the scene has {count})")]
    NoSuchObject {
        /// Requested index.
        index: usize,
        /// Objects in the scene.
        count: usize,
    },
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, SceneError>;

pub(crate) fn finite(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !v.is_finite()) {
        None => Ok(()),
        Some(&value) => Err(SceneError::NonFinite {
            what: what.into(),
            value,
        }),
    }
}
