//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in this crate. Variants carry the context a
/// caller needs to find the cause (which tensor, which shape, which file).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A buffer passed to a layer or network has the wrong length.
    #[error("shape mismatch in {what}: expected {expected} elements, got {got}")]
    ShapeMismatch {
        /// Which buffer (layer and role).
        what: String,
        /// Expected number of elements.
        expected: usize,
        /// Number of elements received.
        got: usize,
    },
    /// A named tensor has a different shape from the one the model expects.
    #[error("tensor `{name}`: expected shape {expected:?}, found {found:?}")]
    TensorShape {
        /// Tensor name (PyTorch state-dict style).
        name: String,
        /// Shape the model expects.
        expected: Vec<usize>,
        /// Shape found in the file.
        found: Vec<usize>,
    },
    /// A tensor the model needs is absent from a weights file or manifest.
    #[error("tensor `{name}` missing from {source_desc}")]
    MissingTensor {
        /// Tensor name.
        name: String,
        /// What was searched.
        source_desc: String,
    },
    /// A file could not be read or written.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A weights file could not be loaded; `source` says why. Errors that
    /// already name the file ([`Error::Io`]) are not wrapped.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        #[source]
        source: Box<Error>,
    },
    /// A tensor in a weights or checkpoint file holds NaN or an infinity.
    #[error("tensor `{name}` in {source_desc}: non-finite value {value} at index {index}")]
    NonFinite {
        /// Tensor name.
        name: String,
        /// What was read (weights file, checkpoint moments).
        source_desc: String,
        /// Index of the first non-finite value (row-major).
        index: usize,
        /// The value.
        value: f32,
    },
    /// A weights or checkpoint file is malformed (bad magic, truncated, ...).
    #[error("invalid weights file: {0}")]
    Format(String),
    /// The payload checksum of a weights file does not match.
    #[error("weights file checksum mismatch: stored {stored:016x}, computed {computed:016x}")]
    Checksum {
        /// Checksum in the header.
        stored: u64,
        /// Checksum of the payload read.
        computed: u64,
    },
    /// The file was written by a newer (or unknown) format version.
    #[error("unsupported weights format version {found} (this build reads version {supported})")]
    Version {
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The file holds a network of another architecture than requested.
    #[error("architecture mismatch: expected {expected}, file has {found}")]
    ArchitectureMismatch {
        /// Architecture requested by the caller.
        expected: String,
        /// Architecture in the file.
        found: String,
    },
    /// A reference-weights manifest (PyTorch export) is malformed.
    #[error("manifest {path}: {msg}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// An invalid configuration or argument (zero batch, bad widths, ...).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A VJP or backward pass was asked for before a matching forward pass.
    #[error("workspace not ready: {0}")]
    Workspace(String),
    /// The training data source failed or returned malformed data.
    #[error("training data: {0}")]
    Data(String),
    /// Serialisation failed.
    #[error("encoding failed: {0}")]
    Encode(String),
}

/// Crate-level result alias.
pub type Result<T> = std::result::Result<T, Error>;

/// Checks a buffer length, naming the buffer in the error.
pub(crate) fn check_len(what: &str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::ShapeMismatch {
            what: what.to_string(),
            expected,
            got,
        })
    }
}
