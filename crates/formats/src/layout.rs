//! Where each file of a KITTI-layout dataset lives, and frame listing in numeric order
//! (never the order of a directory listing).

use crate::dataset::Dataset;
use crate::{FormatError, Result};
use std::path::{Path, PathBuf};

/// Paths of a dataset rooted at `root` with the descriptor's layout.
#[derive(Debug, Clone)]
pub struct KittiLayout {
    root: PathBuf,
    layout: crate::dataset::LayoutSpec,
}

/// A frame id as written in file names: six digits.
pub fn frame_name(frame: u32) -> String {
    format!("{frame:06}")
}

impl KittiLayout {
    /// The layout of `dataset` rooted at `root`.
    pub fn new(root: &Path, dataset: &Dataset) -> Self {
        KittiLayout {
            root: root.to_owned(),
            layout: dataset.layout.clone(),
        }
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `sequences/<seq>`.
    pub fn sequence_dir(&self, seq: &str) -> PathBuf {
        self.root.join(&self.layout.sequences_dir).join(seq)
    }

    /// `sequences/<seq>/image_2/<frame>.png`.
    pub fn image_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.image_dir(seq)
            .join(format!("{}.png", frame_name(frame)))
    }

    /// `sequences/<seq>/image_2`.
    pub fn image_dir(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join(&self.layout.image_dir)
    }

    /// `sequences/<seq>/image_3/<frame>.png`: the right camera of the stereo pair.
    pub fn right_image_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.right_image_dir(seq)
            .join(format!("{}.png", frame_name(frame)))
    }

    /// `sequences/<seq>/image_3`.
    pub fn right_image_dir(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join(&self.layout.right_image_dir)
    }

    /// `sequences/<seq>/voxels/<frame>.<ext>` (ext: bin, label, invalid, occluded).
    pub fn voxels_path(&self, seq: &str, frame: u32, ext: &str) -> PathBuf {
        self.sequence_dir(seq)
            .join(&self.layout.voxels_dir)
            .join(format!("{}.{ext}", frame_name(frame)))
    }

    /// `labels/<seq>/<frame>_<scale>.npy` (scale: "1_1" or "1_2").
    pub fn label_npy_path(&self, seq: &str, frame: u32, scale: &str) -> PathBuf {
        self.labels_dir(seq)
            .join(format!("{}_{scale}.npy", frame_name(frame)))
    }

    /// `labels/<seq>`.
    pub fn labels_dir(&self, seq: &str) -> PathBuf {
        self.root.join(&self.layout.labels_dir).join(seq)
    }

    /// `depth/sequences/<seq>/<frame>.npy`.
    pub fn depth_path(&self, seq: &str, frame: u32) -> PathBuf {
        self.root
            .join(&self.layout.depth_dir)
            .join(seq)
            .join(format!("{}.npy", frame_name(frame)))
    }

    /// `<points_dir>/<seq>/<frame>.bin`, where the descriptor names a points folder.
    pub fn points_path(&self, seq: &str, frame: u32) -> Option<PathBuf> {
        let dir = self.layout.points_dir.as_ref()?;
        Some(
            self.root
                .join(dir)
                .join(seq)
                .join(format!("{}.bin", frame_name(frame))),
        )
    }

    /// `sequences/<seq>/calib.txt`.
    pub fn calib_path(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join("calib.txt")
    }

    /// `sequences/<seq>/poses.txt`.
    pub fn poses_path(&self, seq: &str) -> PathBuf {
        self.sequence_dir(seq).join("poses.txt")
    }

    /// Sequences present under `sequences/`, sorted.
    pub fn list_sequences(&self) -> Result<Vec<String>> {
        let dir = self.root.join(&self.layout.sequences_dir);
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| FormatError::io(&dir, e))? {
            let entry = entry.map_err(|e| FormatError::io(&dir, e))?;
            if entry.path().is_dir() {
                out.push(name_of(&entry.path())?);
            }
        }
        out.sort();
        Ok(out)
    }

    /// Frames with a camera image, in numeric order.
    pub fn list_image_frames(&self, seq: &str) -> Result<Vec<u32>> {
        list_numbered(&self.image_dir(seq), ".png")
    }

    /// Frames with ground truth: `labels/<seq>/*_1_1.npy` when that folder exists, else
    /// `sequences/<seq>/voxels/*.label`; numeric order.
    pub fn list_gt_frames(&self, seq: &str) -> Result<Vec<u32>> {
        let labels = self.labels_dir(seq);
        if labels.is_dir() {
            list_numbered(&labels, "_1_1.npy")
        } else {
            list_numbered(
                &self.sequence_dir(seq).join(&self.layout.voxels_dir),
                ".label",
            )
        }
    }
}

fn name_of(path: &Path) -> Result<String> {
    path.file_name()
        .and_then(|n| n.to_str())
        .map(str::to_owned)
        .ok_or_else(|| FormatError::parse(path, "file name is not valid UTF-8; rename it"))
}

/// Numbers N of files `<N><suffix>` in `dir`, sorted; other files are ignored.
pub fn list_numbered(dir: &Path, suffix: &str) -> Result<Vec<u32>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))? {
        let entry = entry.map_err(|e| FormatError::io(dir, e))?;
        let Some(name) = entry.file_name().to_str().map(str::to_owned) else {
            return Err(FormatError::parse(
                entry.path(),
                "file name is not valid UTF-8; rename or remove it",
            ));
        };
        if let Some(stem) = name.strip_suffix(suffix) {
            if !stem.is_empty() && stem.bytes().all(|b| b.is_ascii_digit()) {
                if let Ok(n) = stem.parse::<u32>() {
                    out.push(n);
                }
            }
        }
    }
    out.sort_unstable();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_and_numeric_order() {
        let dir = tempfile::tempdir().unwrap();
        let d = Dataset::builtin("semantic-kitti").unwrap();
        let l = KittiLayout::new(dir.path(), &d);
        assert!(
            l.image_path("08", 5)
                .ends_with("sequences/08/image_2/000005.png")
        );
        assert!(
            l.right_image_path("08", 5)
                .ends_with("sequences/08/image_3/000005.png")
        );
        assert!(
            l.voxels_path("08", 5, "invalid")
                .ends_with("sequences/08/voxels/000005.invalid")
        );
        assert!(
            l.label_npy_path("08", 5, "1_2")
                .ends_with("labels/08/000005_1_2.npy")
        );
        assert!(
            l.depth_path("08", 5)
                .ends_with("depth/sequences/08/000005.npy")
        );
        let img = l.image_dir("08");
        std::fs::create_dir_all(&img).unwrap();
        for f in [
            "000010.png",
            "000002.png",
            "000100.png",
            "notes.txt",
            ".000003.png.tmp-1",
        ] {
            std::fs::write(img.join(f), b"").unwrap();
        }
        assert_eq!(l.list_image_frames("08").unwrap(), vec![2, 10, 100]);
        assert_eq!(l.list_sequences().unwrap(), vec!["08".to_string()]);
        let vaa = KittiLayout::new(dir.path(), &Dataset::builtin("vaa-kitti").unwrap());
        assert!(
            vaa.image_path("07_VAA", 0)
                .ends_with("sequences/07_VAA/image/000000.png")
        );
    }
}
