//! The error type of the labelling outputs: every variant names the file or input and says
//! what was expected and what was found.

use std::path::PathBuf;

/// An error computing, reading or writing candidates, calibrations or previews.
#[derive(Debug, thiserror::Error)]
pub enum LabellingError {
    /// A dataset file could not be read or written.
    #[error(transparent)]
    Format(#[from] proood_formats::FormatError),
    /// An input slice does not fit the grid.
    #[error(
        "{what}: expected {expected} values (grid {grid}), found {found}; is the grid size right?"
    )]
    Size {
        /// Which input, e.g. "scores of 07/000005".
        what: String,
        /// The grid, e.g. "256x256x32".
        grid: String,
        /// Values expected.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A score is NaN.
    #[error("{what}: score of voxel {voxel} is NaN")]
    NaN {
        /// Which input.
        what: String,
        /// Flat voxel index.
        voxel: usize,
    },
    /// A JSON file does not parse or cannot be encoded.
    #[error("{path}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A requested operating point cannot be reached, or another invalid argument.
    #[error("{0}")]
    Invalid(String),
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, LabellingError>;

/// Checks that `found` values fit a grid of `dims`.
pub fn check_len(what: &str, dims: [usize; 3], found: usize) -> Result<()> {
    let expected = dims[0] * dims[1] * dims[2];
    if expected != found {
        return Err(LabellingError::Size {
            what: what.to_owned(),
            grid: format!("{}x{}x{}", dims[0], dims[1], dims[2]),
            expected,
            found,
        });
    }
    Ok(())
}
