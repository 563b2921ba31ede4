//! Writing a sequence in the SemanticKITTI layout with the formats crate's writers (which
//! create parent directories and write atomically): `calib.txt`, `poses.txt`, the camera-2
//! PNG (and camera 3's, `image_3`, when rendered), the depth `.npy` (float32 metres [H, W]), and for ground-truth frames the voxel
//! files (`.label` raw uint16, bit-packed `.invalid` / `.occluded` / `.bin`) and the
//! preprocessed labels (`_1_1.npy` and `_1_2.npy`, both uint8 training ids with 255 for
//! ignored voxels; readers accept float32 `_1_1` too, as the released preprocessing writes).

use crate::SynthError;
use crate::frame::FrameData;
use proood_formats::calib::Calib;
use proood_formats::grid::downsample_1_2;
use proood_formats::image::{RgbImage, write_png};
use proood_formats::layout::{KittiLayout, list_numbered};
use proood_formats::npy::write_npy;
use proood_formats::poses::write_poses;
use proood_formats::voxels::{write_bits, write_label};

/// Writes `calib.txt` and `poses.txt` of a sequence.
pub fn write_sequence_files(
    layout: &KittiLayout,
    seq: &str,
    calib: &Calib,
    poses: &[[f64; 12]],
) -> Result<(), SynthError> {
    calib
        .write(&layout.calib_path(seq))
        .map_err(|e| SynthError::write(format!("sequence {seq} calibration"), e))?;
    write_poses(&layout.poses_path(seq), poses)
        .map_err(|e| SynthError::write(format!("sequence {seq} poses"), e))
}

/// The label arrays of a ground-truth frame.
#[derive(Debug, Clone)]
pub struct Labels {
    /// Raw ids per voxel.
    pub raw: Vec<u16>,
    /// Training ids per voxel, 255 where invalid.
    pub train: Vec<u8>,
}

/// Raw and training labels of material codes: `raw_of` / `train_of` map a code; invalid
/// voxels get training id `ignore`.
pub fn labels(
    codes: &[u8],
    invalid: &[bool],
    raw_of: &[u16; 256],
    train_of: &[u8; 256],
    ignore: u8,
) -> Labels {
    let raw = codes.iter().map(|&c| raw_of[usize::from(c)]).collect();
    let train = codes
        .iter()
        .zip(invalid)
        .map(|(&c, &inv)| {
            if inv {
                ignore
            } else {
                train_of[usize::from(c)]
            }
        })
        .collect();
    Labels { raw, train }
}

/// Writes one frame; `labels` for frames with ground truth.
pub fn write_frame(
    layout: &KittiLayout,
    seq: &str,
    t: usize,
    f: &FrameData,
    labels: Option<&Labels>,
    dims: [usize; 3],
) -> Result<(), SynthError> {
    let frame = u32::try_from(t)
        .map_err(|_| SynthError::config("frames", t, "frame numbers must fit in u32"))?;
    let what = |item: &str| format!("sequence {seq} frame {t} {item}");
    let img = RgbImage {
        width: f.render.width as u32,
        height: f.render.height as u32,
        data: f.render.rgb.clone(),
    };
    write_png(&layout.image_path(seq, frame), &img)
        .map_err(|e| SynthError::write(what("image"), e))?;
    if let Some(rgb) = &f.right {
        let right = RgbImage {
            width: img.width,
            height: img.height,
            data: rgb.clone(),
        };
        write_png(&layout.right_image_path(seq, frame), &right)
            .map_err(|e| SynthError::write(what("right image"), e))?;
    }
    write_npy(
        &layout.depth_path(seq, frame),
        &[f.render.height, f.render.width],
        &f.depth,
    )
    .map_err(|e| SynthError::write(what("depth"), e))?;
    let (Some(gt), Some(l)) = (&f.gt, labels) else {
        return Ok(());
    };
    write_label(&layout.voxels_path(seq, frame, "label"), &l.raw)
        .map_err(|e| SynthError::write(what(".label"), e))?;
    write_bits(&layout.voxels_path(seq, frame, "invalid"), &gt.invalid)
        .map_err(|e| SynthError::write(what(".invalid"), e))?;
    write_bits(&layout.voxels_path(seq, frame, "occluded"), &gt.occluded)
        .map_err(|e| SynthError::write(what(".occluded"), e))?;
    write_bits(&layout.voxels_path(seq, frame, "bin"), &gt.scan)
        .map_err(|e| SynthError::write(what(".bin"), e))?;
    write_npy(&layout.label_npy_path(seq, frame, "1_1"), &dims, &l.train)
        .map_err(|e| SynthError::write(what("labels 1_1"), e))?;
    let half = [dims[0] / 2, dims[1] / 2, dims[2] / 2];
    let down = downsample_1_2(&l.train, dims);
    write_npy(&layout.label_npy_path(seq, frame, "1_2"), &half, &down)
        .map_err(|e| SynthError::write(what("labels 1_2"), e))
}

/// Removes the frame files of `seq` that this run did not write (frames from `frames` on,
/// ground truth of frames that are not multiples of `gt_every`, every right image when
/// `right` is false), left by an earlier run into the same root, so the folders hold exactly
/// this run's dataset. Only files named like the generator's own outputs in the sequence's
/// own folders are touched.
pub fn remove_stale(
    layout: &KittiLayout,
    seq: &str,
    frames: usize,
    gt_every: usize,
    right: bool,
) -> Result<(), SynthError> {
    let voxels = layout
        .voxels_path(seq, 0, "label")
        .parent()
        .map(|p| p.to_owned());
    let depth = layout.depth_path(seq, 0).parent().map(|p| p.to_owned());
    // (folder, file suffix, ground truth only, written by this run at all)
    let mut kinds: Vec<(Option<std::path::PathBuf>, &str, bool, bool)> = vec![
        (Some(layout.image_dir(seq)), ".png", false, true),
        (Some(layout.right_image_dir(seq)), ".png", false, right),
        (depth, ".npy", false, true),
    ];
    for ext in [".label", ".invalid", ".occluded", ".bin"] {
        kinds.push((voxels.clone(), ext, true, true));
    }
    for suffix in ["_1_1.npy", "_1_2.npy"] {
        kinds.push((Some(layout.labels_dir(seq)), suffix, true, true));
    }
    for (dir, suffix, gt, written) in kinds {
        let Some(dir) = dir.filter(|d| d.is_dir()) else {
            continue;
        };
        let found = list_numbered(&dir, suffix)
            .map_err(|e| SynthError::write(format!("sequence {seq}: listing old files"), e))?;
        for n in found {
            let n = n as usize;
            if !written || n >= frames || (gt && !n.is_multiple_of(gt_every)) {
                let path = dir.join(format!("{n:06}{suffix}"));
                std::fs::remove_file(&path).map_err(|e| {
                    SynthError::write(
                        format!("sequence {seq}: removing a stale file"),
                        proood_formats::FormatError::io(&path, e),
                    )
                })?;
            }
        }
    }
    Ok(())
}
