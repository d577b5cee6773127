//! The crate's error type.

use std::error::Error as StdError;

/// Boxed error returned by implementations of the boundary traits
/// ([`SensoryChannel`](crate::SensoryChannel), [`Precision`](crate::Precision),
/// [`Dynamics`](crate::Dynamics)).
/// Layers above keep their own `thiserror` types and box them here.
pub type ComponentError = Box<dyn StdError + Send + Sync + 'static>;

/// Errors of the generalized-filtering layer.
#[derive(Debug, thiserror::Error)]
pub enum FilteringError {
    /// A buffer or vector has the wrong length.
    #[error("{what}: expected length {expected}, found {found}")]
    DimensionMismatch {
        /// Which quantity was mis-sized.
        what: String,
        /// Length the model requires.
        expected: usize,
        /// Length that was passed.
        found: usize,
    },
    /// An input contains NaN or an infinity.
    #[error("{what} is not finite at index {index} (value {value})")]
    NonFinite {
        /// Which input.
        what: String,
        /// First offending index (flattened).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A precision model produced a non-positive or non-finite precision.
    #[error("precision of channel '{channel}' is {value} at cell {cell}: precisions must be finite and > 0")]
    InvalidPrecision {
        /// Channel name.
        channel: String,
        /// Cell index.
        cell: usize,
        /// The offending value.
        value: f64,
    },
    /// A configuration value is out of its domain.
    #[error("invalid parameter '{name}': {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: String,
        /// Why it was refused.
        reason: String,
    },
    /// A component (channel, precision, dynamics, world Jacobian) failed.
    #[error("{component} '{name}' failed: {source}")]
    Component {
        /// Kind of component ("channel", "precision", "dynamics", "sense Jacobian").
        component: &'static str,
        /// Name of the component as registered in the model.
        name: String,
        /// Underlying error.
        #[source]
        source: ComponentError,
    },
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, FilteringError>;

pub(crate) fn check_len(what: &str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(FilteringError::DimensionMismatch {
            what: what.to_string(),
            expected,
            found,
        })
    }
}

pub(crate) fn check_finite(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(FilteringError::NonFinite {
            what: what.to_string(),
            index,
            value: values[index],
        }),
    }
}
