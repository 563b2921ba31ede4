//! `proood-synth`: the project's own synthetic VAA-KITTI-style benchmark, because the real
//! datasets cannot be downloaded here. Procedural street worlds (road, parking, sidewalks,
//! terrain, buildings, fences, trees, poles, signs, parked and oncoming vehicles,
//! two-wheelers, pedestrians and riders at roughly SemanticKITTI's class shares) are
//! voxelised along an ego path, and every frame is written in the exact SemanticKITTI
//! layout: camera-2 images ray cast through the KITTI calibration (and camera 3's, the
//! stereo pair's right image `image_3`, 0.53 m to its right: P3), stereo-like depth maps,
//! voxel ground truth (`.label`, `.invalid`, `.occluded`, `.bin`) and the preprocessed
//! `_1_1` / `_1_2` label grids. OOD sequences get planted anomalies (raw id 2, OOD id 20).
//!
//! Choices (see each module for details):
//! - Deterministic: every random stream is keyed by (seed, sequence name, purpose, index);
//!   the same configuration gives byte-identical files whatever the thread count.
//! - Calibration: KITTI odometry sequence 00 (`Calib::kitti_odometry_00`, real `Tr`),
//!   taken as given for 1226 x 370 images and scaled to other image sizes.
//! - Grid: the descriptor's grid (256 x 256 x 32 of 0.2 m from (0, -25.6, -2)); other
//!   dims keep its extent (voxel = 0.2 m x 256 / dims\[0\]), coarse voxels taking the
//!   majority occupied material of 0.2 m sub-samples.
//! - Ground truth for every frame by default (`gt_every` = 1; SemanticKITTI has every 5th).
//! - `_1_1.npy` and `_1_2.npy` are uint8 (the released `_1_1` are float32; the readers
//!   take both); 255 marks invalid voxels, anomalies are 20.
//! - `.invalid`: not observed from this frame's camera or those of nearby frames (8 to 2
//!   frames before, 2 and 4 after), by depth-buffer tests against ray-cast depth maps;
//!   `.occluded`: inside this frame's view behind the first surface; `.bin`: voxels hit by
//!   a simulated 64-beam LiDAR at the velodyne.
//! - Moving objects are static in the world but carry SemanticKITTI's moving raw ids
//!   (252-259) where they stand in a lane; riders and their bicycles / motorcycles carry the
//!   rider class.
//! - Every sequence shows every class: each rare class is placed once within the first
//!   ~60 m of street, then at a class-specific spacing. Short sequences therefore
//!   over-represent the large tail vehicles (truck / other-vehicle about 1-3 % of occupied
//!   voxels over 10 frames, about 1 % over 100, against 0.16 / 0.20 % in SemanticKITTI).
//! - The camera sees beyond the label grid: the world is voxelised 100 m ahead and 40 m to
//!   each side, and further away rays see the ground plane, a hazy skyline and the sky.

#![deny(missing_docs)]

pub mod anomalies;
pub mod appearance;
pub mod camera;
pub mod clutter;
pub mod depth;
pub mod error;
pub mod frame;
pub mod material;
pub mod math;
pub mod noise;
pub mod objects;
pub mod populate;
pub mod raycast;
pub mod render;
pub mod rng;
pub mod scene;
pub mod sequence;
pub mod shapes;
pub mod sky;
pub mod summary;
pub mod trajectory;
pub mod visibility;
pub mod voxelize;
pub mod world;
pub mod write;

pub use error::SynthError;
pub use summary::{SequenceSummary, SynthSummary};

use proood_formats::calib::Calib;
use proood_formats::dataset::Dataset;
use proood_formats::layout::KittiLayout;
use std::collections::BTreeSet;
use std::path::PathBuf;

/// The progress callback: (sequence, frames done, frames in the sequence).
pub type Progress<'a> = dyn Fn(&str, usize, usize) + Sync + 'a;

/// The image size the KITTI sequence 00 calibration is used at unscaled.
pub const REFERENCE_IMAGE: (u32, u32) = (1226, 370);

/// What to generate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SynthConfig {
    /// Output dataset root.
    pub out: PathBuf,
    /// Sequence names (e.g. "00"); each becomes `sequences/<name>`.
    pub sequences: Vec<String>,
    /// The sequences that get planted anomalies (a subset of `sequences`).
    pub ood_sequences: Vec<String>,
    /// Frames per sequence.
    pub frames: usize,
    /// Random seed: the same seed gives byte-identical files.
    pub seed: u64,
    /// Label grid dims X, Y, Z (each even).
    pub grid: [usize; 3],
    /// Image (width, height).
    pub image: (u32, u32),
    /// Ground truth for every n-th frame (1 = every frame).
    pub gt_every: usize,
    /// Also render camera 3 (P3 of `calib.txt`, KITTI's stereo partner of camera 2) into
    /// `sequences/<seq>/image_3/`, for depth from the stereo pair. Adds one image render a
    /// frame; every other file is the same with or without it.
    pub right_camera: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            out: PathBuf::from("synthetic"),
            sequences: vec!["00".into(), "01".into(), "07".into()],
            ood_sequences: vec!["07".into()],
            frames: 10,
            seed: 0,
            grid: [256, 256, 32],
            image: REFERENCE_IMAGE,
            gt_every: 1,
            right_camera: true,
        }
    }
}

impl SynthConfig {
    /// Checks every field; the error names the field, the value and the fix.
    pub fn validate(&self) -> Result<(), SynthError> {
        if self.sequences.is_empty() {
            return Err(SynthError::config(
                "sequences",
                "[]",
                "give at least one sequence name, e.g. \"00\"",
            ));
        }
        let mut seen = BTreeSet::new();
        for s in &self.sequences {
            let ok = !s.is_empty()
                && s != "."
                && s != ".."
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            if !ok {
                return Err(SynthError::config(
                    "sequences",
                    s,
                    "a sequence name may only hold letters, digits, '_' and '-'",
                ));
            }
            if !seen.insert(s) {
                return Err(SynthError::config(
                    "sequences",
                    s,
                    "this sequence is listed twice",
                ));
            }
        }
        if let Some(s) = self
            .ood_sequences
            .iter()
            .find(|s| !self.sequences.contains(s))
        {
            return Err(SynthError::config(
                "ood_sequences",
                s,
                format!("not one of the sequences {:?}", self.sequences),
            ));
        }
        if self.frames == 0 || self.frames > 100_000 {
            return Err(SynthError::config(
                "frames",
                self.frames,
                "must be in 1..=100000",
            ));
        }
        if self.gt_every == 0 {
            return Err(SynthError::config(
                "gt_every",
                0,
                "must be at least 1 (1 = ground truth for every frame)",
            ));
        }
        if self.grid.iter().any(|&d| d < 2 || d % 2 != 0 || d > 2048) {
            return Err(SynthError::config(
                "grid",
                format!("{:?}", self.grid),
                "every dimension must be even and in 2..=2048 (the 1:2 labels halve it)",
            ));
        }
        if self.grid.iter().product::<usize>() > 1 << 25 {
            return Err(SynthError::config(
                "grid",
                format!("{:?}", self.grid),
                "at most 2^25 voxels (16 x SemanticKITTI's)",
            ));
        }
        let (w, h) = self.image;
        if !(1..=8192).contains(&w) || !(1..=8192).contains(&h) {
            return Err(SynthError::config(
                "image",
                format!("{w}x{h}"),
                "width and height must be in 1..=8192",
            ));
        }
        Ok(())
    }
}

/// The calibration written to `calib.txt` for images of `image` (width, height): KITTI
/// odometry sequence 00, scaled from [`REFERENCE_IMAGE`] when the size differs.
pub fn calibration(image: (u32, u32)) -> Calib {
    let base = Calib::kitti_odometry_00();
    if image == REFERENCE_IMAGE {
        base
    } else {
        base.scaled_to(REFERENCE_IMAGE, image)
    }
}

/// The label grid of `dims` voxels: the descriptor's origin and extent (voxel size
/// `0.2 m * 256 / dims[0]`).
pub fn label_grid(dataset: &Dataset, dims: [usize; 3]) -> raycast::Geom {
    let g = dataset.grid;
    raycast::Geom {
        dims,
        origin: g.origin,
        voxel: g.voxel_size * g.dims[0] as f32 / dims[0].max(1) as f32,
    }
}

/// The in-memory simulation of sequence `seq` of `cfg` (what [`generate`] writes for it).
pub fn simulate(cfg: &SynthConfig, seq: &str) -> Result<sequence::SequenceSim, SynthError> {
    cfg.validate()?;
    let dataset = Dataset::builtin("synthetic").map_err(SynthError::Dataset)?;
    let calib = calibration(cfg.image);
    let cam = camera::Camera::new(&calib.p[2], &calib.tr, cfg.image.0, cfg.image.1)?;
    let ood = cfg.ood_sequences.iter().any(|s| s == seq);
    let mut sim = sequence::SequenceSim::new(
        cfg.seed,
        seq,
        cfg.frames,
        ood,
        cam,
        label_grid(&dataset, cfg.grid),
    );
    sim.right = right_camera(cfg, &calib)?;
    Ok(sim)
}

/// Camera 3 of `calib` when `cfg` renders it.
fn right_camera(cfg: &SynthConfig, calib: &Calib) -> Result<Option<camera::Camera>, SynthError> {
    cfg.right_camera
        .then(|| camera::Camera::new(&calib.p[3], &calib.tr, cfg.image.0, cfg.image.1))
        .transpose()
}

/// Generates the dataset of `cfg` under `cfg.out`, calling `progress` after every frame.
pub fn generate(cfg: &SynthConfig, progress: &Progress<'_>) -> Result<SynthSummary, SynthError> {
    cfg.validate()?;
    let dataset = Dataset::builtin("synthetic").map_err(SynthError::Dataset)?;
    let calib = calibration(cfg.image);
    let cam = camera::Camera::new(&calib.p[2], &calib.tr, cfg.image.0, cfg.image.1)?;
    let right = right_camera(cfg, &calib)?;
    let label = label_grid(&dataset, cfg.grid);
    let mut raw_of = [0u16; 256];
    let mut train_of = [dataset.ignore_id; 256];
    for m in material::MATERIALS {
        raw_of[m as usize] = m.raw_id();
        train_of[m as usize] = dataset.raw_to_train(m.raw_id());
    }
    let shared = sequence::Shared {
        layout: KittiLayout::new(&cfg.out, &dataset),
        dataset: &dataset,
        calib,
        cam,
        right,
        label,
        raw_of,
        train_of,
        seed: cfg.seed,
        frames: cfg.frames,
        gt_every: cfg.gt_every,
    };
    let mut sequences = Vec::new();
    for seq in &cfg.sequences {
        let ood = cfg.ood_sequences.contains(seq);
        sequences.push(sequence::generate_sequence(&shared, seq, ood, progress)?);
    }
    Ok(SynthSummary {
        classes: dataset.classes.clone(),
        sequences,
    })
}
