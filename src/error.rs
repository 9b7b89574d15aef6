//! The crate's error type: every failure a user can cause comes back as a value that names the file,
//! the box or the parameter at fault.

use std::path::PathBuf;

/// Errors of every stage of the chain.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder at fault.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A file was read but its content is not what it should be (corrupt image, bad JSON, wrong shape).
    #[error("{}: {message}", path.display())]
    File {
        /// The file at fault.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// An argument or an input value is out of its domain (box outside the frame, NaN intrinsics, ...).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// No GPU adapter could be found while the GPU backend was required.
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// A wgpu validation or out-of-memory error, caught by an error scope.
    #[error("GPU error: {0}")]
    Gpu(String),
    /// The GPU device was lost.
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    /// The ONNX runtime or the model failed.
    #[error("model {}: {message}", path.display())]
    Model {
        /// The model file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

impl Error {
    /// Shorthand for [`Error::File`].
    pub fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::File { path: path.into(), message: message.into() }
    }
    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(message: impl Into<String>) -> Self {
        Error::InvalidInput(message.into())
    }
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
