//! Generating one sequence: its world (street, objects, anomalies for OOD sequences), the
//! ego path and lighting ([`SequenceSim`], also usable in memory); then blocks of frames,
//! each block over one voxelised window of the world, its frames computed and written in
//! parallel; finally the sequence's summary.

use crate::camera::Camera;
use crate::frame::{FrameContext, FrameData, compute};
use crate::math::Pose2;
use crate::raycast::Geom;
use crate::rng::{hash_str, key};
use crate::scene::World;
use crate::sky::Environment;
use crate::summary::SequenceSummary;
use crate::trajectory::Trajectory;
use crate::visibility::{OBSERVER_OFFSETS, ray_stride};
use crate::voxelize::WorldWindow;
use crate::write::{Labels, labels, remove_stale, write_frame, write_sequence_files};
use crate::{Progress, SynthError};
use proood_formats::calib::Calib;
use proood_formats::dataset::Dataset;
use proood_formats::layout::KittiLayout;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Frames per voxelised world window.
const BLOCK: usize = 16;
/// How far ahead of a block's last pose its window reaches (what the camera resolves).
const RENDER_AHEAD: f32 = 100.0;

/// The key of a sequence's random streams.
pub fn sequence_key(seed: u64, seq: &str) -> u64 {
    key(&[seed, hash_str(seq)])
}

/// A sequence's world, path and lighting, with the camera and label grid: everything
/// needed to compute its frames in memory exactly as [`crate::generate`] writes them.
pub struct SequenceSim {
    /// The key of its random streams.
    pub seq_key: u64,
    /// The ego path.
    pub trajectory: Trajectory,
    /// The world.
    pub world: World,
    /// The lighting.
    pub env: Environment,
    /// Camera 2.
    pub cam: Camera,
    /// Camera 3, when the right image of the stereo pair is rendered (set after
    /// [`SequenceSim::new`], which leaves it `None`).
    pub right: Option<Camera>,
    /// The label grid (velodyne frame).
    pub label: Geom,
    /// Pixel stride of the nearby observers' depth maps.
    pub stride: usize,
}

impl SequenceSim {
    /// The sequence `seq` of `seed` with `frames` frames; `ood` plants anomalies.
    pub fn new(
        seed: u64,
        seq: &str,
        frames: usize,
        ood: bool,
        cam: Camera,
        label: Geom,
    ) -> SequenceSim {
        let seq_key = sequence_key(seed, seq);
        let trajectory = Trajectory::new(key(&[seq_key, 0x7AA]));
        let last = frames.max(1) as i64 - 1;
        let world = World::generate(
            seq_key,
            trajectory.pose(0).x as f32,
            trajectory.pose(last).x as f32,
            label_reach(&label),
            ood,
        );
        let env = Environment::new(seq_key);
        let half_y = label.dims[1] as f32 * label.voxel / 2.0;
        let stride = ray_stride(
            &cam,
            label.voxel,
            (label_reach(&label).powi(2) + half_y * half_y).sqrt(),
        );
        SequenceSim {
            seq_key,
            trajectory,
            world,
            env,
            cam,
            right: None,
            label,
            stride,
        }
    }

    /// The voxelised world that frames `first..=last` need.
    pub fn window(&self, first: usize, last: usize) -> WorldWindow {
        let first_past = OBSERVER_OFFSETS.iter().copied().min().unwrap_or(0);
        // The earliest observer camera must see its surroundings too.
        let x0 = self.trajectory.pose(first as i64 + first_past).x as f32 - 4.0;
        let x1 = self.trajectory.pose(last as i64).x as f32
            + RENDER_AHEAD.max(label_reach(&self.label) + 10.0);
        WorldWindow::build(&self.world, x0, x1)
    }

    /// Computes frame `t` over `window` (which must come from [`SequenceSim::window`] for
    /// a range holding `t`).
    pub fn frame(&self, window: &WorldWindow, t: usize, with_gt: bool) -> FrameData {
        let ctx = FrameContext {
            window,
            layout: &self.world.layout,
            env: &self.env,
            cam: &self.cam,
            right: self.right.as_ref(),
            trajectory: &self.trajectory,
            label: self.label,
            stride: self.stride,
            seq_key: self.seq_key,
        };
        compute(&ctx, t, with_gt)
    }
}

/// How far ahead of the velodyne the label grid reaches.
fn label_reach(label: &Geom) -> f32 {
    label.origin[0] + label.dims[0] as f32 * label.voxel
}

/// What all sequences of a run share.
pub struct Shared<'a> {
    /// Output layout.
    pub layout: KittiLayout,
    /// The descriptor.
    pub dataset: &'a Dataset,
    /// The calibration written and used.
    pub calib: Calib,
    /// Camera 2 of that calibration.
    pub cam: Camera,
    /// Its camera 3, when the stereo pair's right image is rendered.
    pub right: Option<Camera>,
    /// The label grid.
    pub label: Geom,
    /// Raw id of each material code.
    pub raw_of: [u16; 256],
    /// Training id of each material code.
    pub train_of: [u8; 256],
    /// The seed.
    pub seed: u64,
    /// Frames per sequence.
    pub frames: usize,
    /// Ground truth every n-th frame.
    pub gt_every: usize,
}

/// Per-frame statistics of a ground-truth frame.
struct FrameStats {
    counts: Vec<u64>,
    invalid: u64,
    pose: Pose2,
}

/// Generates and writes sequence `seq`.
pub fn generate_sequence(
    sh: &Shared<'_>,
    seq: &str,
    ood: bool,
    progress: &Progress<'_>,
) -> Result<SequenceSummary, SynthError> {
    let n = sh.frames;
    let mut sim = SequenceSim::new(sh.seed, seq, n, ood, sh.cam.clone(), sh.label);
    sim.right = sh.right.clone();
    write_sequence_files(
        &sh.layout,
        seq,
        &sh.calib,
        &sim.trajectory.kitti_poses(n, &sh.calib.tr),
    )?;
    remove_stale(&sh.layout, seq, n, sh.gt_every, sh.right.is_some())?;
    let dims = sh.label.dims;
    let mut class_voxels = vec![0u64; 256];
    let mut invalid_voxels = 0u64;
    let mut gt_poses: Vec<Pose2> = Vec::new();
    let done = AtomicUsize::new(0);
    progress(seq, 0, n);
    for block in (0..n).collect::<Vec<_>>().chunks(BLOCK) {
        let window = sim.window(block[0], block[block.len() - 1]);
        let results: Vec<Result<Option<FrameStats>, SynthError>> = block
            .par_iter()
            .map(|&t| {
                let f = sim.frame(&window, t, t % sh.gt_every == 0);
                let l: Option<Labels> = f.gt.as_ref().map(|gt| {
                    labels(
                        &gt.codes,
                        &gt.invalid,
                        &sh.raw_of,
                        &sh.train_of,
                        sh.dataset.ignore_id,
                    )
                });
                write_frame(&sh.layout, seq, t, &f, l.as_ref(), dims)?;
                let stats = l.map(|l| {
                    let mut counts = vec![0u64; 256];
                    for &v in &l.train {
                        counts[usize::from(v)] += 1;
                    }
                    let invalid =
                        f.gt.as_ref()
                            .map_or(0, |g| g.invalid.iter().filter(|b| **b).count() as u64);
                    FrameStats {
                        counts,
                        invalid,
                        pose: f.pose,
                    }
                });
                progress(seq, done.fetch_add(1, Ordering::SeqCst) + 1, n);
                Ok(stats)
            })
            .collect();
        for r in results {
            if let Some(s) = r? {
                for (a, b) in class_voxels.iter_mut().zip(&s.counts) {
                    *a += b;
                }
                invalid_voxels += s.invalid;
                gt_poses.push(s.pose);
            }
        }
    }
    let ignore = usize::from(sh.dataset.ignore_id);
    let k = sh.dataset.num_classes();
    let ood_voxels: u64 = (k..256)
        .filter(|&i| i != ignore)
        .map(|i| class_voxels[i])
        .sum();
    let g = &sh.label;
    let anomalies = sim
        .world
        .anomalies()
        .filter(|a| {
            let (lo, hi) = a.world_bounds();
            let c = [
                f64::from((lo.x + hi.x) / 2.0),
                f64::from((lo.y + hi.y) / 2.0),
                0.0,
            ];
            gt_poses.iter().any(|p| {
                let q = p.inverse_apply(c);
                let (x, y) = (q[0] as f32, q[1] as f32);
                x >= g.origin[0]
                    && x < label_reach(g)
                    && y >= g.origin[1]
                    && y < g.origin[1] + g.dims[1] as f32 * g.voxel
            })
        })
        .count();
    class_voxels.truncate(k);
    Ok(SequenceSummary {
        name: seq.to_owned(),
        ood,
        frames: n,
        gt_frames: gt_poses.len(),
        class_voxels,
        ood_voxels,
        invalid_voxels,
        anomalies,
    })
}
