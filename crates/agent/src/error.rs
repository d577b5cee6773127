//! The crate's error type.

/// Errors of the agent layer.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A configuration value is out of range (the key names the field).
    #[error("invalid configuration value '{key}': {reason}")]
    Config {
        /// Dotted key, e.g. `agent.dt`.
        key: String,
        /// Why it was refused.
        reason: String,
    },
    /// The configuration file could not be parsed.
    #[error("could not parse the configuration: {0}")]
    Parse(String),
    /// The networks do not fit the model.
    #[error("the networks do not fit the agent: {0}")]
    Network(String),
    /// A buffer or batch has the wrong size.
    #[error("{what}: expected {expected}, found {found}")]
    DimensionMismatch {
        /// Which input.
        what: String,
        /// Required size.
        expected: usize,
        /// Given size.
        found: usize,
    },
    /// An input is not finite.
    #[error("{what} is not finite")]
    NonFinite {
        /// Which input.
        what: String,
    },
    /// The filtering layer failed.
    #[error(transparent)]
    Filtering(#[from] aif_filtering::FilteringError),
    /// The precision layer failed.
    #[error(transparent)]
    Precision(#[from] aif_precision::PrecisionError),
    /// The intentions layer failed.
    #[error(transparent)]
    Intentions(#[from] aif_intentions::IntentionError),
    /// The neural networks failed.
    #[error(transparent)]
    Decoder(#[from] aif_decoder::Error),
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, AgentError>;
