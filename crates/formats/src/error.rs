//! The one error type of the format readers and writers: every variant names the file and
//! says what was expected and what was found.

use std::path::PathBuf;

/// An error reading, parsing or writing one of the dataset files.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file has the wrong number of bytes for the grid it should hold.
    #[error("{path}: expected {expected} bytes ({what}), found {found}; is the grid size right?")]
    Size {
        /// The file.
        path: PathBuf,
        /// What the bytes should hold, e.g. "256x256x32 voxels, bit-packed".
        what: String,
        /// The byte count expected.
        expected: u64,
        /// The byte count found.
        found: u64,
    },
    /// The file's content does not parse.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the line or field and the fix.
        message: String,
    },
    /// An in-memory argument does not fit (e.g. data length vs shape).
    #[error("{0}")]
    Invalid(String),
}

impl FormatError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        FormatError::Io {
            path: path.into(),
            source,
        }
    }

    /// A parse error on `path`.
    pub fn parse(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        FormatError::Parse {
            path: path.into(),
            message: message.into(),
        }
    }
}
