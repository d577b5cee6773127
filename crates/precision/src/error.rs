//! The crate's error type.

/// Errors of the precision layer.
#[derive(Debug, thiserror::Error)]
pub enum PrecisionError {
    /// A parameter is out of its domain.
    #[error("invalid precision parameter '{name}': {reason}")]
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
    /// A belief entry the precision reads is not usable.
    #[error("belief entry {index} ({name}) is {value}: {reason}")]
    InvalidBelief {
        /// Entry index.
        index: usize,
        /// What the entry means.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why it was refused.
        reason: &'static str,
    },
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, PrecisionError>;

pub(crate) fn check_len(what: &str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(PrecisionError::DimensionMismatch {
            what: what.into(),
            expected,
            found,
        })
    }
}
