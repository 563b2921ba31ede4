//! File formats of the SemanticKITTI semantic scene completion ecosystem, read and written
//! exactly as the real datasets store them, so real data works unchanged:
//!
//! - [`voxels`]: bit-packed `.bin` / `.invalid` / `.occluded` (MSB first) and `.label` (u16).
//! - [`npy`]: NumPy `.npy` arrays (C order), memory-mapped for reading.
//! - [`calib`], [`poses`]: `calib.txt` (P0..P3, Tr) and `poses.txt`.
//! - [`image`]: camera PNGs; [`depth`]: precomputed depth maps.
//! - [`grid`]: the voxel grid geometry and the 1:2 label downsampling rule.
//! - [`sequence`]: one sequence read frame by frame (image, depth, calibration, GT), from a
//!   folder or from a packed `.mcap` file ([`packed`]).
//! - [`dataset`]: dataset descriptors (`datasets/*.toml`): classes, tail sets, colours,
//!   learning maps, OOD ids, file layout; [`layout`]: where each file of a frame lives.
//!
//! Every writer creates parent directories and writes atomically (temporary name, then
//! rename), so a crash never leaves a half-written file under the final name.

pub mod atomic;
pub mod calib;
pub mod dataset;
pub mod depth;
pub mod error;
pub mod grid;
pub mod image;
pub mod layout;
mod mcap_chunk;
pub mod mcap_summary;
pub mod npy;
pub mod packed;
pub mod points;
pub mod poses;
pub mod sequence;
pub mod voxels;

pub use error::FormatError;

/// Result type of this crate.
pub type Result<T, E = FormatError> = std::result::Result<T, E>;
