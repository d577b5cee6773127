//! The crate's error type.

/// Errors of the intentions layer.
#[derive(Debug, thiserror::Error)]
pub enum IntentionError {
    /// A parameter is out of its domain.
    #[error("invalid intention parameter '{name}': {reason}")]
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
    /// `flow` was called for a sample that `begin_step` did not freeze.
    #[error("intention targets were frozen for {frozen} samples; sample {sample} requested (call begin_step first)")]
    NotFrozen {
        /// Samples frozen.
        frozen: usize,
        /// Sample requested.
        sample: usize,
    },
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, IntentionError>;
