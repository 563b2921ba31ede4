//! The error type of MCAP writing, packing and inspection: every variant names the file and
//! what went wrong with it.

use std::path::PathBuf;

/// An error writing or reading an MCAP file.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    /// The file could not be created, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The MCAP library refused the file or a record.
    #[error("{path}: {what}: {source}; is the file a complete MCAP file (not truncated)?")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: String,
        /// The library's error.
        source: mcap::McapError,
    },
    /// A dataset file read while packing or recording.
    #[error(transparent)]
    Format(#[from] proood_formats::FormatError),
    /// A value does not fit (a frame's grid against the recording's, a protobuf encoding).
    #[error("{0}")]
    Invalid(String),
}

impl McapError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        McapError::Io {
            path: path.into(),
            source,
        }
    }

    /// A closure turning the MCAP library's errors on `path` while doing `what` into this type.
    pub fn mcap(
        path: &std::path::Path,
        what: impl Into<String>,
    ) -> impl FnOnce(mcap::McapError) -> McapError {
        let (path, what) = (path.to_owned(), what.into());
        move |source| McapError::Mcap { path, what, source }
    }
}

/// Result type of this crate.
pub type Result<T, E = McapError> = std::result::Result<T, E>;
