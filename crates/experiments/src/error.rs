//! The crate's error type.

/// Errors of the experiments layer.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A protocol or run parameter is out of range.
    #[error("invalid experiment parameter '{key}': {reason}")]
    Invalid {
        /// The parameter.
        key: String,
        /// Why it was refused.
        reason: String,
    },
    /// The agent failed.
    #[error(transparent)]
    Agent(#[from] aif_agent::AgentError),
    /// The scene failed.
    #[error(transparent)]
    Scene(#[from] aif_scene::SceneError),
    /// Writing outputs failed.
    #[error("could not write {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Encoding or drawing an output failed.
    #[error("could not write {path}: {reason}")]
    Output {
        /// The file.
        path: String,
        /// The cause.
        reason: String,
    },
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, ExperimentError>;
