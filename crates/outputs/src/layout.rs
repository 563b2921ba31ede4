//! The output folder, [`OutputLayout`]: where every file of a run lives, in the layout the SSC
//! code bases use (`sequences/<seq>/predictions/<frame>.label`, raw ids, uint16;
//! `sequences/<seq>/ood/<frame>.npy`, float32 [X, Y, Z]), beside them the OOD candidate objects
//! (`candidates/<frame>.json`), the maps of extra score methods (`ood-<method>/`), the preview
//! pictures (`previews/<seq>/`), the per-frame metric contributions
//! (`metrics/frames/<seq>/<frame>.state` and `.objects.json`) and the run's report.
//!
//! A frame is complete when every file of it exists ([`OutputLayout::is_complete`]): all are
//! renamed into place only when whole, and the metric contribution is written last, so a
//! frame found complete needs no work and `--resume` recomputes every other frame.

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
        OutputLayout {
            root: root.to_owned(),
        }
    }

    /// The output root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `sequences/<seq>/predictions/<frame>.label`.
    pub fn prediction_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join("sequences")
            .join(seq)
            .join("predictions")
            .join(format!("{}.label", frame_name(frame)))
    }

    /// `sequences/<seq>/ood/<frame>.npy`.
    pub fn ood_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join("sequences")
            .join(seq)
            .join("ood")
            .join(format!("{}.npy", frame_name(frame)))
    }

    /// `sequences/<seq>/candidates/<frame>.json`.
    pub fn candidates_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join("sequences")
            .join(seq)
            .join("candidates")
            .join(format!("{}.json", frame_name(frame)))
    }

    /// `previews/<seq>/`.
    pub fn preview_dir(&self, seq: &str) -> PathBuf {
        self.root.join("previews").join(seq)
    }

    /// `previews/<seq>/<frame>.png`.
    pub fn preview_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.preview_dir(seq)
            .join(format!("{}.png", frame_name(frame)))
    }

    /// `report.json`.
    pub fn report_json(&self) -> PathBuf {
        self.root.join("report.json")
    }

    /// `report.md`.
    pub fn report_md(&self) -> PathBuf {
        self.root.join("report.md")
    }

    /// `sequences/<seq>/ood-<method>/<frame>.npy`: the map of an extra score method.
    pub fn extra_ood_path(&self, seq: &str, frame: u32, method: &str) -> PathBuf {
        self.root
            .join("sequences")
            .join(seq)
            .join(format!("ood-{method}"))
            .join(format!("{}.npy", frame_name(frame)))
    }

    /// `metrics/frames/<seq>/<frame>.state`: one frame's metric contribution (kept so a resumed
    /// run's metrics equal an uninterrupted run's).
    pub fn frame_state_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join("metrics")
            .join("frames")
            .join(seq)
            .join(format!("{}.state", frame_name(frame)))
    }

    /// `metrics/frames/<seq>/<frame>.objects.json`: the frame's object-level candidate counts.
    pub fn frame_objects_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.frame_state_path(seq, frame)
            .with_extension("objects.json")
    }

    /// `metrics.state`: the run's metric accumulator (for `proood eval --merge`).
    pub fn metrics_state(&self) -> PathBuf {
        self.root.join("metrics.state")
    }

    /// Whether every file of a frame exists: the prediction, the primary OOD map, the map of
    /// every extra method and, for a frame with ground truth, its metric contribution.
    pub fn is_complete(&self, seq: &str, frame: u32, extra_methods: &[&str], has_gt: bool) -> bool {
        self.prediction_path(seq, frame).is_file()
            && self.ood_path(seq, frame).is_file()
            && extra_methods
                .iter()
                .all(|m| self.extra_ood_path(seq, frame, m).is_file())
            && (!has_gt || self.frame_state_path(seq, frame).is_file())
    }

    /// Writes a frame's prediction (training ids -> raw ids through the inverse map) and OOD
    /// map; the OOD map is written last, so a frame with an OOD map has its prediction.
    pub fn write_prediction_and_map(
        &self,
        dataset: &Dataset,
        seq: &str,
        frame: u32,
        pred: &[u8],
        ood: &[f32],
    ) -> Result<()> {
        let dims = dataset.grid.dims;
        proood_formats::voxels::write_label(
            &self.prediction_path(seq, frame),
            &dataset.raw_from_train(pred),
        )?;
        proood_formats::npy::write_npy(&self.ood_path(seq, frame), &dims, ood)?;
        Ok(())
    }
}
