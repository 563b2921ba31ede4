//! One sequence of a KITTI-layout dataset, frame by frame: the camera image (and the
//! stereo pair's right image, `image_3`), the precomputed depth map, the calibration and, where present, the ground truth in training
//! ids. Used by training, single-process inference and the pipeline's stages.
//!
//! The dataset is either a folder in the KITTI layout or one `.mcap` file packed from such a
//! folder ([`crate::packed`]); both give the same bytes to the same parsers, so every value
//! read is identical.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::calib::Calib;
use crate::dataset::Dataset;
use crate::depth::{DepthMap, depth_from_npy, read_depth};
use crate::image::{RgbImage, decode_png};
use crate::layout::KittiLayout;
use crate::npy::NpyFile;
use crate::packed::{Kind, PackedDataset, is_packed};
use crate::voxels::{parse_bits, parse_label, read_bits, read_label};
use crate::{FormatError, Result};

/// A sequence opened for reading.
#[derive(Debug, Clone)]
pub struct SequenceReader {
    source: Source,
    dataset: Dataset,
    seq: String,
    calib: Calib,
    frames: Vec<u32>,
}

/// Where the sequence's files are.
#[derive(Debug, Clone)]
enum Source {
    /// A folder in the KITTI layout.
    Dir(KittiLayout),
    /// A packed `.mcap` file.
    Packed(Arc<PackedDataset>),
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
    /// Opens `seq` under `root` (a KITTI-layout folder, or a `.mcap` file written by
    /// `proood mcap pack`): reads `calib.txt` and lists the frames with an image.
    pub fn open(root: &Path, dataset: &Dataset, seq: &str) -> Result<Self> {
        if is_packed(root) {
            return Self::open_packed(PackedDataset::open(root)?, dataset, seq);
        }
        let layout = KittiLayout::new(root, dataset);
        let dir = layout.sequence_dir(seq);
        if !dir.is_dir() {
            return Err(FormatError::parse(
                &dir,
                format!("sequence {seq} not found (no such directory)"),
            ));
        }
        let calib = Calib::read(&layout.calib_path(seq))?;
        let image_dir = layout.image_dir(seq);
        if !image_dir.is_dir() {
            return Err(FormatError::parse(
                &image_dir,
                format!("sequence {seq} has no camera images (this folder does not exist)"),
            ));
        }
        let frames = layout.list_image_frames(seq)?;
        if frames.is_empty() {
            return Err(FormatError::parse(
                &image_dir,
                format!("sequence {seq} is empty: no NNNNNN.png images here"),
            ));
        }
        Ok(SequenceReader {
            source: Source::Dir(layout),
            dataset: dataset.clone(),
            seq: seq.to_owned(),
            calib,
            frames,
        })
    }

    /// Opens `seq` of an already opened packed dataset (shares its map and index).
    pub fn open_packed(packed: Arc<PackedDataset>, dataset: &Dataset, seq: &str) -> Result<Self> {
        let Some(all) = packed.frames(seq) else {
            return Err(FormatError::parse(
                packed.path(),
                format!(
                    "sequence {seq} not found; this file packs {}",
                    packed.sequences().join(", ")
                ),
            ));
        };
        let frames: Vec<u32> = all
            .iter()
            .copied()
            .filter(|&f| packed.has(seq, Kind::Image, f))
            .collect();
        if frames.is_empty() {
            return Err(FormatError::parse(
                packed.origin(seq, Kind::Image, 0),
                format!("sequence {seq} is empty: no camera image messages"),
            ));
        }
        let text = packed.require(seq, Kind::Calib, 0)?;
        let origin = packed.origin(seq, Kind::Calib, 0);
        let text = String::from_utf8(text)
            .map_err(|_| FormatError::parse(&origin, "calib.txt is not UTF-8 text"))?;
        let calib = Calib::parse(&text, &origin)?;
        Ok(SequenceReader {
            source: Source::Packed(packed),
            dataset: dataset.clone(),
            seq: seq.to_owned(),
            calib,
            frames,
        })
    }

    /// The sequence name.
    pub fn name(&self) -> &str {
        &self.seq
    }

    /// The calibration.
    pub fn calib(&self) -> &Calib {
        &self.calib
    }

    /// Where the calibration was read from: `calib.txt`'s path (or, packed, the entry's name).
    pub fn calib_origin(&self) -> PathBuf {
        match &self.source {
            Source::Dir(l) => l.calib_path(&self.seq),
            Source::Packed(p) => p.origin(&self.seq, Kind::Calib, 0),
        }
    }

    /// The folder layout (paths), or `None` for a packed `.mcap` dataset.
    pub fn layout(&self) -> Option<&KittiLayout> {
        match &self.source {
            Source::Dir(l) => Some(l),
            Source::Packed(_) => None,
        }
    }

    /// The packed dataset, or `None` for a folder.
    pub fn packed(&self) -> Option<&Arc<PackedDataset>> {
        match &self.source {
            Source::Dir(_) => None,
            Source::Packed(p) => Some(p),
        }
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
        decode_png(&self.image_png(frame)?, &self.image_origin(frame))
    }

    /// The camera-2 image of a frame as its PNG file's bytes, unchanged.
    pub fn image_png(&self, frame: u32) -> Result<Vec<u8>> {
        match &self.source {
            Source::Dir(l) => crate::atomic::read_bytes(&l.image_path(&self.seq, frame)),
            Source::Packed(p) => p.require(&self.seq, Kind::Image, frame),
        }
    }

    /// The image's path (or, packed, the entry's name `FILE.mcap#topic/frame`).
    pub fn image_origin(&self, frame: u32) -> PathBuf {
        match &self.source {
            Source::Dir(l) => l.image_path(&self.seq, frame),
            Source::Packed(p) => p.origin(&self.seq, Kind::Image, frame),
        }
    }

    /// The right camera's image of a frame (the stereo pair's `image_3`).
    pub fn image_right(&self, frame: u32) -> Result<RgbImage> {
        decode_png(
            &self.image_right_png(frame)?,
            &self.image_right_origin(frame),
        )
    }

    /// The right camera's image of a frame as its PNG file's bytes, unchanged.
    pub fn image_right_png(&self, frame: u32) -> Result<Vec<u8>> {
        match &self.source {
            Source::Dir(l) => {
                let p = l.right_image_path(&self.seq, frame);
                if !p.is_file() {
                    return Err(FormatError::parse(
                        &p,
                        "no right camera image (the stereo pair's image_3) for this frame",
                    ));
                }
                crate::atomic::read_bytes(&p)
            }
            Source::Packed(p) => p.require(&self.seq, Kind::ImageRight, frame),
        }
    }

    /// The right image's path (or, packed, the entry's name `FILE.mcap#topic/frame`).
    pub fn image_right_origin(&self, frame: u32) -> PathBuf {
        match &self.source {
            Source::Dir(l) => l.right_image_path(&self.seq, frame),
            Source::Packed(p) => p.origin(&self.seq, Kind::ImageRight, frame),
        }
    }

    /// What is missing when frame `frame` has no right camera image, for an error message:
    /// the image, and the folder when the sequence has no `image_3` folder at all.
    pub fn missing_right_image(&self, frame: u32) -> String {
        let image = self.image_right_origin(frame);
        match &self.source {
            Source::Dir(l) if !l.right_image_dir(&self.seq).is_dir() => format!(
                "sequence {} has no right camera image {} (no folder {})",
                self.seq,
                image.display(),
                l.right_image_dir(&self.seq).display()
            ),
            _ => format!(
                "sequence {} has no right camera image {}",
                self.seq,
                image.display()
            ),
        }
    }

    /// True when the frame has a right camera image.
    pub fn has_image_right(&self, frame: u32) -> bool {
        match &self.source {
            Source::Dir(l) => l.right_image_path(&self.seq, frame).is_file(),
            Source::Packed(p) => p.has(&self.seq, Kind::ImageRight, frame),
        }
    }

    /// Frame timestamps in seconds from `times.txt` (one per line, line i = frame i), or
    /// `None` when the sequence has none. A line that is not a number is an error naming it.
    pub fn times(&self) -> Result<Option<Vec<f64>>> {
        let (text, origin) = match &self.source {
            Source::Dir(l) => {
                let p = l.sequence_dir(&self.seq).join("times.txt");
                if !p.is_file() {
                    return Ok(None);
                }
                (crate::atomic::read_bytes(&p)?, p)
            }
            Source::Packed(p) => match p.read(&self.seq, Kind::Times, 0)? {
                Some(b) => (b, p.origin(&self.seq, Kind::Times, 0)),
                None => return Ok(None),
            },
        };
        let text = String::from_utf8(text)
            .map_err(|_| FormatError::parse(&origin, "times.txt is not UTF-8 text"))?;
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| {
                l.trim().parse::<f64>().map_err(|_| {
                    FormatError::parse(
                        &origin,
                        format!("line {}: {l:?} is not a time in seconds", i + 1),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }

    /// Path of a frame's depth map (or, packed, the entry's name).
    pub fn depth_path(&self, frame: u32) -> PathBuf {
        match &self.source {
            Source::Dir(l) => l.depth_path(&self.seq, frame),
            Source::Packed(p) => p.origin(&self.seq, Kind::Depth, frame),
        }
    }

    /// True when the frame has a precomputed depth map.
    pub fn has_depth(&self, frame: u32) -> bool {
        match &self.source {
            Source::Dir(l) => l.depth_path(&self.seq, frame).is_file(),
            Source::Packed(p) => p.has(&self.seq, Kind::Depth, frame),
        }
    }

    /// The frame's released point file, where the descriptor names a points folder (`None`
    /// for a packed dataset, which holds none).
    pub fn points_path(&self, frame: u32) -> Option<PathBuf> {
        match &self.source {
            Source::Dir(l) => l.points_path(&self.seq, frame),
            Source::Packed(_) => None,
        }
    }

    /// The frame's released pseudo-LiDAR points, velodyne x, y, z flat [N * 3]
    /// ([`crate::points::read_point_file`]).
    pub fn points(&self, frame: u32) -> Result<Vec<f32>> {
        let path = self.points_path(frame).ok_or_else(|| {
            FormatError::Invalid(format!(
                "sequence {}: the dataset names no point files ([layout] points_dir of its descriptor){}",
                self.seq,
                if matches!(self.source, Source::Packed(_)) { "; a packed .mcap holds none" } else { "" }
            ))
        })?;
        crate::points::read_point_file(&path)
    }

    /// The precomputed depth map of a frame, checked against the image size.
    pub fn depth(&self, frame: u32, image_size: (u32, u32)) -> Result<DepthMap> {
        match &self.source {
            Source::Dir(_) => read_depth(&self.depth_path(frame), Some(image_size)),
            Source::Packed(p) => {
                let npy = NpyFile::from_bytes(
                    p.require(&self.seq, Kind::Depth, frame)?,
                    &self.depth_path(frame),
                )?;
                depth_from_npy(&npy, Some(image_size))
            }
        }
    }

    /// Which ground truth exists for a frame, if any.
    pub fn gt_source(&self, frame: u32) -> Option<GtSource> {
        match &self.source {
            Source::Dir(l) => {
                if l.label_npy_path(&self.seq, frame, "1_1").is_file() {
                    Some(GtSource::LabelsNpy)
                } else if l.voxels_path(&self.seq, frame, "label").is_file() {
                    Some(GtSource::VoxelLabel)
                } else {
                    None
                }
            }
            Source::Packed(p) => {
                if p.has(&self.seq, Kind::LabelsNpy, frame) {
                    Some(GtSource::LabelsNpy)
                } else if p.has(&self.seq, Kind::VoxelLabel, frame) {
                    Some(GtSource::VoxelLabel)
                } else {
                    None
                }
            }
        }
    }

    /// Ground truth of a frame in training ids at the dataset grid (255 = ignore), or
    /// `None` when the frame has none.
    pub fn gt(&self, frame: u32) -> Result<Option<Vec<u8>>> {
        match &self.source {
            Source::Dir(l) => read_gt(l, &self.dataset, &self.seq, frame),
            Source::Packed(p) => {
                let n = self.dataset.grid.len();
                let seq = &self.seq;
                if let Some(bytes) = p.read(seq, Kind::LabelsNpy, frame)? {
                    let f = NpyFile::from_bytes(bytes, &p.origin(seq, Kind::LabelsNpy, frame))?;
                    return gt_from_npy(&f, &self.dataset).map(Some);
                }
                let Some(bytes) = p.read(seq, Kind::VoxelLabel, frame)? else {
                    return Ok(None);
                };
                let origin = p.origin(seq, Kind::VoxelLabel, frame);
                let raw = parse_label(&bytes, n, &origin)?;
                let invalid = match p.read(seq, Kind::VoxelInvalid, frame)? {
                    Some(b) => Some(parse_bits(
                        &b,
                        n,
                        &p.origin(seq, Kind::VoxelInvalid, frame),
                    )?),
                    None => None,
                };
                self.dataset
                    .labels_from_raw(&raw, invalid.as_deref(), &origin)
                    .map(Some)
            }
        }
    }
}

/// Ground truth of one frame in training ids: `_1_1.npy` when present, else `.label` with
/// `.invalid` (invalid voxels -> ignore). Validates the grid size and the label ids.
pub fn read_gt(
    layout: &KittiLayout,
    dataset: &Dataset,
    seq: &str,
    frame: u32,
) -> Result<Option<Vec<u8>>> {
    let n = dataset.grid.len();
    let npy = layout.label_npy_path(seq, frame, "1_1");
    if npy.is_file() {
        return gt_from_npy(&NpyFile::open(&npy)?, dataset).map(Some);
    }
    let label = layout.voxels_path(seq, frame, "label");
    if !label.is_file() {
        return Ok(None);
    }
    let raw = read_label(&label, n)?;
    let invalid_path = layout.voxels_path(seq, frame, "invalid");
    let invalid = if invalid_path.is_file() {
        Some(read_bits(&invalid_path, n)?)
    } else {
        None
    };
    dataset
        .labels_from_raw(&raw, invalid.as_deref(), &label)
        .map(Some)
}

/// A `_1_1.npy` label grid (uint8, or any numeric dtype holding integral ids, as the
/// released preprocessing's float32) checked against the grid size and the dataset's
/// ground-truth ids ([`Dataset::check_gt`]). Errors name the file, the voxel (index and x,
/// y, z) and the value.
fn gt_from_npy(f: &NpyFile, dataset: &Dataset) -> Result<Vec<u8>> {
    let n = dataset.grid.len();
    let g = dataset.grid.dims;
    if f.shape() != g.as_slice() && f.shape() != [n] {
        return Err(FormatError::parse(
            f.path(),
            format!(
                "expected a {} label grid, found shape {:?}",
                dataset.grid.dims_string(),
                f.shape()
            ),
        ));
    }
    let labels = f.try_labels_u8().map_err(|(i, v)| {
        FormatError::parse(
            f.path(),
            format!(
                "label {v} at {} is not an integer id in 0..=255",
                dataset.voxel_text(i)
            ),
        )
    })?;
    dataset.check_gt(&labels, f.path())?;
    Ok(labels)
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
        Calib::kitti_odometry_00()
            .write(&l.calib_path("07"))
            .unwrap();
        std::fs::create_dir_all(l.image_dir("07")).unwrap();
        let e = SequenceReader::open(dir.path(), &d, "07")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sequence 07 is empty"), "{e}");
        crate::image::write_png(&l.image_path("07", 0), &crate::image::RgbImage::new(4, 4))
            .unwrap();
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
        // 20 is the synthetic set's one OOD id; SemanticKITTI declares none.
        let mut kitti = Dataset::builtin("semantic-kitti").unwrap();
        kitti.grid.dims = [4, 2, 2];
        let kitti_layout = KittiLayout::new(dir.path(), &kitti);
        let e = read_gt(&kitti_layout, &kitti, "07", 0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000000_1_1.npy") && e.contains("label 20 at voxel 5 (x=1, y=0, z=1)"),
            "{e}"
        );
        assert!(
            e.contains("classes 0..=19 and the ignore id 255 (semantic-kitti declares no OOD ids)"),
            "{e}"
        );
        // 42 lies in the AuROC range 20..=254 but is no id of either dataset.
        let bad: Vec<u8> = (0..16).map(|i| if i == 7 { 42 } else { 0 }).collect();
        write_npy(&l.label_npy_path("07", 0, "1_1"), &[4, 2, 2], &bad).unwrap();
        let e = r.gt(0).unwrap_err().to_string();
        assert!(e.contains("000000_1_1.npy: label 42 at voxel 7 (x=1, y=1, z=1) is not a ground-truth id of dataset synthetic"), "{e}");
        assert!(
            e.contains("classes 0..=19, the ignore id 255 and the OOD id 20"),
            "{e}"
        );
        let e = read_gt(&kitti_layout, &kitti, "07", 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("label 42 at voxel 7"), "{e}");
        // float32: integral values only, within u8.
        for (v, says) in [
            (20.5f32, "label 20.5 at voxel 3 (x=0, y=1, z=1)"),
            (256.0, "label 256 at voxel 3"),
            (-1.0, "label -1 at voxel 3"),
            (f32::NAN, "label NaN at voxel 3"),
        ] {
            let f: Vec<f32> = (0..16).map(|i| if i == 3 { v } else { 0.0 }).collect();
            write_npy(&l.label_npy_path("07", 0, "1_1"), &[4, 2, 2], &f).unwrap();
            let e = r.gt(0).unwrap_err().to_string();
            assert!(
                e.contains(says) && e.contains("is not an integer id in 0..=255"),
                "{v}: {e}"
            );
        }
        write_npy(&l.label_npy_path("07", 0, "1_1"), &[2, 2, 2], &[0u8; 8]).unwrap();
        assert!(
            r.gt(0)
                .unwrap_err()
                .to_string()
                .contains("expected a 4x2x2 label grid")
        );
        // .label: a raw id outside the map names the voxel and the map's ids.
        std::fs::remove_file(l.label_npy_path("07", 0, "1_1")).unwrap();
        let mut raw = raw;
        raw[9] = 77;
        write_label(&l.voxels_path("07", 0, "label"), &raw).unwrap();
        let e = r.gt(0).unwrap_err().to_string();
        assert!(e.contains("000000.label: raw label 77 at voxel 9 (x=2, y=0, z=1) is not in the synthetic learning map, whose raw ids are 0-2, 10, 11, 13"), "{e}");
    }
}
