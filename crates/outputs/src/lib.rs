//! `proood-outputs`: the output folder of a run, written and read in one place. The score
//! stage writes each frame's files through [`write_frame`], the metrics stage the report
//! through [`write_report`]; `proood eval`, `candidates`, `preview` and `calibrate` read the
//! same folder through [`OutputLayout`].
//!
//! - [`layout`]: where every file lives, and when a frame is complete;
//! - [`frame`]: a scored frame's files (candidates, preview, extra maps, prediction, OOD map);
//! - [`report`]: `report.json` and `report.md`.

#![deny(missing_docs)]

pub mod frame;
pub mod layout;
pub mod report;

pub use frame::{
    FrameResults, PreviewInputs, frame_id, write_contact_sheets, write_frame, write_preview,
};
pub use layout::OutputLayout;
pub use report::{RunInfo, write_report};

/// Why an output could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// A file format (npy, label, atomic write).
    #[error(transparent)]
    Format(#[from] proood_formats::FormatError),
    /// Candidates or previews.
    #[error(transparent)]
    Labelling(#[from] proood_labelling::LabellingError),
    /// The report could not be encoded.
    #[error("report: {0}")]
    Report(String),
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, OutputError>;
