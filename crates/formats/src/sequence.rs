//! One sequence of a KITTI-layout dataset, frame by frame: the camera image, the
//! precomputed depth map, the calibration and, where present, the ground truth in training
//! ids. Used by training, single-process inference and the pipeline's decode stage.

use crate::calib::Calib;
use crate::dataset::Dataset;
use crate::depth::{DepthMap, read_depth};
use crate::image::{RgbImage, read_png};
use crate::layout::KittiLayout;
use crate::npy::NpyFile;
use crate::voxels::{read_bits, read_label};
use crate::{FormatError, Result};
use std::path::{Path, PathBuf};

/// A sequence opened for reading.
#[derive(Debug, Clone)]
pub struct SequenceReader {
    layout: KittiLayout,
    dataset: Dataset,
    seq: String,
    calib: Calib,
    frames: Vec<u32>,
}

/// Where a frame's ground truth comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GtSource {
    /// `labels/<seq>/<frame>_1_1.npy` (training ids).
    LabelsNpy,
    /// `sequences/<seq>/voxels/<frame>.label` + `.invalid` (raw ids).
    VoxelLabel,
}

impl SequenceReader {
    /// Opens `seq` under `root`: reads `calib.txt` and lists the frames with an image.
    pub fn open(root: &Path, dataset: &Dataset, seq: &str) -> Result<Self> {
        let layout = KittiLayout::new(root, dataset);
        let dir = layout.sequence_dir(seq);
        if !dir.is_dir() {
            return Err(FormatError::parse(&dir, format!("sequence {seq} not found (no such directory)")));
        }
        let calib = Calib::read(&layout.calib_path(seq))?;
        let image_dir = layout.image_dir(seq);
        if !image_dir.is_dir() {
            return Err(FormatError::parse(&image_dir, format!("sequence {seq} has no camera images (this folder does not exist)")));
        }
        let frames = layout.list_image_frames(seq)?;
        if frames.is_empty() {
            return Err(FormatError::parse(&image_dir, format!("sequence {seq} is empty: no NNNNNN.png images here")));
        }
        Ok(SequenceReader { layout, dataset: dataset.clone(), seq: seq.to_owned(), calib, frames })
    }

    /// The sequence name.
    pub fn name(&self) -> &str {
        &self.seq
    }

    /// The calibration.
    pub fn calib(&self) -> &Calib {
        &self.calib
    }

    /// The layout (paths).
    pub fn layout(&self) -> &KittiLayout {
        &self.layout
    }

    /// The dataset descriptor.
    pub fn dataset(&self) -> &Dataset {
        &self.dataset
    }

    /// Frames with a camera image, in numeric order.
    pub fn frames(&self) -> &[u32] {
        &self.frames
    }

    /// The camera-2 image of a frame.
    pub fn image(&self, frame: u32) -> Result<RgbImage> {
        read_png(&self.layout.image_path(&self.seq, frame))
    }

    /// Path of a frame's depth map.
    pub fn depth_path(&self, frame: u32) -> PathBuf {
        self.layout.depth_path(&self.seq, frame)
    }

    /// The precomputed depth map of a frame, checked against the image size.
    pub fn depth(&self, frame: u32, image_size: (u32, u32)) -> Result<DepthMap> {
        read_depth(&self.depth_path(frame), Some(image_size))
    }

    /// Which ground truth exists for a frame, if any.
    pub fn gt_source(&self, frame: u32) -> Option<GtSource> {
        if self.layout.label_npy_path(&self.seq, frame, "1_1").is_file() {
            Some(GtSource::LabelsNpy)
        } else if self.layout.voxels_path(&self.seq, frame, "label").is_file() {
            Some(GtSource::VoxelLabel)
        } else {
            None
        }
    }

    /// Ground truth of a frame in training ids at the dataset grid (255 = ignore), or
    /// `None` when the frame has none.
    pub fn gt(&self, frame: u32) -> Result<Option<Vec<u8>>> {
        read_gt(&self.layout, &self.dataset, &self.seq, frame)
    }
}

/// Ground truth of one frame in training ids: `_1_1.npy` when present, else `.label` with
/// `.invalid` (invalid voxels -> ignore). Validates the grid size and the label ids.
pub fn read_gt(layout: &KittiLayout, dataset: &Dataset, seq: &str, frame: u32) -> Result<Option<Vec<u8>>> {
    let n = dataset.grid.len();
    let npy = layout.label_npy_path(seq, frame, "1_1");
    if npy.is_file() {
        let f = NpyFile::open(&npy)?;
        let g = dataset.grid.dims;
        if f.shape() != g.as_slice() && f.shape() != [n] {
            return Err(FormatError::parse(&npy, format!("expected a {} label grid, found shape {:?}", dataset.grid.dims_string(), f.shape())));
        }
        let labels = f.to_labels_u8()?;
        let k = dataset.num_classes() as u8;
        if let Some(i) = labels.iter().position(|&l| l >= k && l != dataset.ignore_id && !dataset.is_ood_id(l)) {
            return Err(FormatError::parse(
                &npy,
                format!("label {} at voxel {i} is neither a class (0..{}), the ignore id {} nor an OOD id of {}", labels[i], k - 1, dataset.ignore_id, dataset.name),
            ));
        }
        return Ok(Some(labels));
    }
    let label = layout.voxels_path(seq, frame, "label");
    if !label.is_file() {
        return Ok(None);
    }
    let raw = read_label(&label, n)?;
    let invalid_path = layout.voxels_path(seq, frame, "invalid");
    let invalid = if invalid_path.is_file() { Some(read_bits(&invalid_path, n)?) } else { None };
    dataset.labels_from_raw(&raw, invalid.as_deref(), &label).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::write_npy;
    use crate::voxels::{write_bits, write_label};

    #[test]
    fn gt_from_npy_or_label_and_bad_ids() {
        let dir = tempfile::tempdir().unwrap();
        let mut d = Dataset::builtin("synthetic").unwrap();
        d.grid.dims = [4, 2, 2];
        let l = KittiLayout::new(dir.path(), &d);
        std::fs::create_dir_all(l.sequence_dir("07")).unwrap();
        Calib::kitti_odometry_00().write(&l.calib_path("07")).unwrap();
        std::fs::create_dir_all(l.image_dir("07")).unwrap();
        let e = SequenceReader::open(dir.path(), &d, "07").unwrap_err().to_string();
        assert!(e.contains("sequence 07 is empty"), "{e}");
        crate::image::write_png(&l.image_path("07", 0), &crate::image::RgbImage::new(4, 4)).unwrap();
        let r = SequenceReader::open(dir.path(), &d, "07").unwrap();
        assert_eq!(r.frames(), &[0]);
        assert_eq!(r.gt(0).unwrap(), None);
        // .label + .invalid
        let raw: Vec<u16> = vec![0, 10, 2, 40, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 81];
        write_label(&l.voxels_path("07", 0, "label"), &raw).unwrap();
        let mut inv = vec![false; 16];
        inv[3] = true;
        write_bits(&l.voxels_path("07", 0, "invalid"), &inv).unwrap();
        let gt = r.gt(0).unwrap().unwrap();
        assert_eq!(&gt[..4], &[0, 1, 20, 255]);
        assert_eq!(gt[15], 19);
        assert_eq!(r.gt_source(0), Some(GtSource::VoxelLabel));
        // _1_1.npy wins, float32 accepted
        let f: Vec<f32> = (0..16).map(|i| if i == 5 { 20.0 } else { 9.0 }).collect();
        write_npy(&l.label_npy_path("07", 0, "1_1"), &[4, 2, 2], &f).unwrap();
        assert_eq!(r.gt(0).unwrap().unwrap()[5], 20);
        let bad: Vec<u8> = (0..16).map(|i| if i == 7 { 42 } else { 0 }).collect();
        write_npy(&l.label_npy_path("07", 0, "1_1"), &[4, 2, 2], &bad).unwrap();
        assert_eq!(r.gt(0).unwrap().unwrap()[7], 42, "20..=254 are OOD ids in the synthetic set");
        let mut kitti = Dataset::builtin("semantic-kitti").unwrap();
        kitti.grid.dims = [4, 2, 2];
        let e = read_gt(&KittiLayout::new(dir.path(), &kitti), &kitti, "07", 0).unwrap_err().to_string();
        assert!(e.contains("label 42 at voxel 7"), "{e}");
        write_npy(&l.label_npy_path("07", 0, "1_1"), &[2, 2, 2], &[0u8; 8]).unwrap();
        assert!(r.gt(0).unwrap_err().to_string().contains("expected a 4x2x2 label grid"));
    }
}
