//! Per-frame outputs in the layout the SSC code bases use, written atomically:
//! `OUT/sequences/<seq>/predictions/<frame>.label` (raw ids, uint16) and
//! `OUT/sequences/<seq>/ood/<frame>.npy` (float32 [X, Y, Z]), beside them the OOD candidate
//! objects `OUT/sequences/<seq>/candidates/<frame>.json` (written first) and, when asked, the
//! preview pictures `OUT/previews/<seq>/<frame>.png`. A frame is complete when the prediction
//! and the OOD map exist; `--resume` skips complete frames.

use crate::Result;
use proood_formats::dataset::Dataset;
use proood_formats::layout::frame_name;
use std::path::{Path, PathBuf};

/// Where a run writes its per-frame files.
#[derive(Debug, Clone)]
pub struct OutputLayout {
    root: PathBuf,
}

impl OutputLayout {
    /// Outputs under `root`.
    pub fn new(root: &Path) -> Self {
        OutputLayout { root: root.to_owned() }
    }

    /// The output root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `sequences/<seq>/predictions/<frame>.label`.
    pub fn prediction_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root.join("sequences").join(seq).join("predictions").join(format!("{}.label", frame_name(frame)))
    }

    /// `sequences/<seq>/ood/<frame>.npy`.
    pub fn ood_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root.join("sequences").join(seq).join("ood").join(format!("{}.npy", frame_name(frame)))
    }

    /// `sequences/<seq>/candidates/<frame>.json`.
    pub fn candidates_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root.join("sequences").join(seq).join("candidates").join(format!("{}.json", frame_name(frame)))
    }

    /// `previews/<seq>/`.
    pub fn preview_dir(&self, seq: &str) -> PathBuf {
        self.root.join("previews").join(seq)
    }

    /// `previews/<seq>/<frame>.png`.
    pub fn preview_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.preview_dir(seq).join(format!("{}.png", frame_name(frame)))
    }

    /// `report.json`.
    pub fn report_json(&self) -> PathBuf {
        self.root.join("report.json")
    }

    /// `report.md`.
    pub fn report_md(&self) -> PathBuf {
        self.root.join("report.md")
    }

    /// True when both files of the frame exist (they are only ever renamed into place whole).
    pub fn is_complete(&self, seq: &str, frame: u32) -> bool {
        self.prediction_path(seq, frame).is_file() && self.ood_path(seq, frame).is_file()
    }

    /// Writes a frame's prediction (training ids -> raw ids through the inverse map) and OOD
    /// map; the OOD map is written last, so a frame with an OOD map is complete.
    pub fn write_frame(&self, dataset: &Dataset, seq: &str, frame: u32, pred: &[u8], ood: &[f32]) -> Result<()> {
        let dims = dataset.grid.dims;
        proood_formats::voxels::write_label(&self.prediction_path(seq, frame), &dataset.raw_from_train(pred))?;
        proood_formats::npy::write_npy(&self.ood_path(seq, frame), &dims, ood)?;
        Ok(())
    }
}
