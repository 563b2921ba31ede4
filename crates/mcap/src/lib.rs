//! MCAP in and out for proood:
//!
//! - [`record`]: a run's recording, one file per sequence, that Foxglove opens with no
//!   plugin: the camera image (`foxglove.CompressedImage`, the PNG's bytes), the calibration
//!   (`foxglove.CameraCalibration`), the predicted occupancy and the OOD score as
//!   `foxglove.PointCloud`s, the OOD candidates as `foxglove.SceneUpdate` cubes with labels,
//!   per-frame metrics (JSON) and the velodyne -> camera `foxglove.FrameTransform`; zstd
//!   level 1 chunks, the run's `pipeline.toml` attached, model hash and tool version as
//!   metadata. [`background`] runs it on its own thread so the stage feeding it does not wait
//!   for compression.
//! - [`scene`]: the Foxglove messages built from proood's grids and calibration.
//! - [`pack`]: a KITTI-layout sequence packed into MCAP (`proood mcap pack`), read back by
//!   `proood_formats::packed` (re-exported as [`reader`]), so `dataset.path` may be a `.mcap`.
//! - [`info`]: the summary `proood mcap info` prints.
//! - [`hash`]: the SHA-256 of the checkpoint recorded as the model hash.

#![deny(missing_docs)]

pub mod background;
pub mod error;
pub mod hash;
pub mod info;
pub mod pack;
pub mod record;
pub mod scene;

/// Reading packed datasets: lives in `proood-formats` so every dataset reader takes `.mcap`.
pub use proood_formats::packed as reader;

/// The Foxglove SDK (its message types decode a recording's protobuf messages).
pub use foxglove;
/// The MCAP library (to read recordings back).
pub use mcap;

pub use background::BackgroundRecorder;
pub use error::{McapError, Result};
pub use info::{McapInfo, info};
pub use pack::{PackOptions, PackSummary, pack};
pub use record::{CandidateBox, FrameRecord, Recorder, RecordingInfo, channels, frame_metrics};
