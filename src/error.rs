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
    /// A box is unusable: zero or non-finite size, or wholly outside its frame.
    #[error("box {index} {reason}")]
    BadBox {
        /// Index of the box in its batch or frame.
        index: usize,
        /// What is wrong with it, as it reads after "box N" ("lies wholly outside the frame").
        reason: String,
    },
    /// Two inputs that must agree in size do not (depth and colour, a mask and its crop, a camera and
    /// its frame).
    #[error("{what}: expected {expected}, got {got}")]
    SizeMismatch {
        /// Which input is at fault.
        what: String,
        /// The size it should have.
        expected: String,
        /// The size it has.
        got: String,
    },
    /// A backend or runtime was asked for that this build left out.
    #[error("{what} needs the cargo feature `{feature}`, which this build of citrus-loc was compiled without")]
    FeatureDisabled {
        /// The cargo feature.
        feature: &'static str,
        /// What asked for it (a flag or an option).
        what: String,
    },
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
    /// Shorthand for [`Error::SizeMismatch`].
    pub fn size_mismatch(what: impl Into<String>, expected: impl ToString, got: impl ToString) -> Self {
        Error::SizeMismatch { what: what.into(), expected: expected.to_string(), got: got.to_string() }
    }
    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(message: impl Into<String>) -> Self {
        Error::InvalidInput(message.into())
    }
    /// Whether this is a write that found the disk full or the quota spent (`ENOSPC`, `EDQUOT`):
    /// no later write to the same folder can succeed, so a run stops at the first one.
    ///
    /// ```
    /// use citrus_loc::Error;
    /// let full = std::io::Error::from_raw_os_error(28);
    /// assert!(Error::io("out/f1.json", full).is_disk_full());
    /// let denied = std::io::Error::from(std::io::ErrorKind::PermissionDenied);
    /// assert!(!Error::io("out/f1.json", denied).is_disk_full());
    /// ```
    pub fn is_disk_full(&self) -> bool {
        match self {
            Error::Io { source, .. } => io_is_disk_full(source),
            _ => false,
        }
    }
}

/// Whether `e` says "no space left on device" or "disk quota exceeded" (see [`Error::is_disk_full`]).
pub fn io_is_disk_full(e: &std::io::Error) -> bool {
    use std::io::ErrorKind;
    // The raw codes are Linux's ENOSPC and EDQUOT, for errors that carry only the code.
    matches!(e.kind(), ErrorKind::StorageFull | ErrorKind::QuotaExceeded)
        || (cfg!(target_os = "linux") && matches!(e.raw_os_error(), Some(28 | 122)))
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
