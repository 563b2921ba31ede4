//! One frame, in memory: its label grid resampled from the world window at the frame's
//! pose, the rendered camera image with exact and stereo-like depth, the right camera's
//! image of the stereo pair when asked for, and (for frames with ground truth) the invalid
//! / occluded / LiDAR masks.

use crate::camera::Camera;
use crate::depth::stereo_depth;
use crate::math::Pose2;
use crate::raycast::Geom;
use crate::render::{Render, render, render_depth};
use crate::rng::key;
use crate::sky::Environment;
use crate::trajectory::Trajectory;
use crate::visibility::{OBSERVER_OFFSETS, Observer, lidar_scan, masks};
use crate::voxelize::{FrameGrid, WorldWindow};
use crate::world::StreetLayout;

/// Everything a frame needs that is shared by the frames of a sequence.
pub struct FrameContext<'a> {
    /// The voxelised world around the frames being processed.
    pub window: &'a WorldWindow,
    /// The street layout (for the ground beyond the window).
    pub layout: &'a StreetLayout,
    /// Lighting.
    pub env: &'a Environment,
    /// Camera 2.
    pub cam: &'a Camera,
    /// Camera 3 (the stereo pair's right camera), when its image is rendered.
    pub right: Option<&'a Camera>,
    /// The ego path.
    pub trajectory: &'a Trajectory,
    /// The label grid in the velodyne frame.
    pub label: Geom,
    /// Pixel stride of the observers' depth maps.
    pub stride: usize,
    /// The sequence's key.
    pub seq_key: u64,
}

/// The ground truth of a frame.
#[derive(Debug, Clone)]
pub struct FrameGt {
    /// Material code per label-grid voxel.
    pub codes: Vec<u8>,
    /// Never observed from nearby camera positions.
    pub invalid: Vec<bool>,
    /// Behind the first surface of this frame's camera rays.
    pub occluded: Vec<bool>,
    /// Hit by this frame's LiDAR scan.
    pub scan: Vec<bool>,
}

/// A computed frame.
#[derive(Debug, Clone)]
pub struct FrameData {
    /// The vehicle pose.
    pub pose: Pose2,
    /// Image, exact depth and hit materials.
    pub render: Render,
    /// The stereo-like depth map written to disk.
    pub depth: Vec<f32>,
    /// Camera 3's image (RGB8, row-major, camera 2's size), when rendered: the same scene
    /// and light, its own sensor noise.
    pub right: Option<Vec<u8>>,
    /// Ground truth, for frames that have it.
    pub gt: Option<FrameGt>,
}

/// Computes frame `t`; `with_gt` adds the label grid and masks.
pub fn compute(ctx: &FrameContext<'_>, t: usize, with_gt: bool) -> FrameData {
    let pose = ctx.trajectory.pose(t as i64);
    let frame_key = key(&[ctx.seq_key, 0xF4A, t as u64]);
    let render = render(ctx.window, ctx.layout, ctx.env, ctx.cam, &pose, frame_key);
    let depth = stereo_depth(&render.depth, render.width, ctx.cam.fx(), frame_key);
    let right = ctx.right.map(|cam| {
        crate::render::render(
            ctx.window,
            ctx.layout,
            ctx.env,
            cam,
            &pose,
            key(&[ctx.seq_key, 0xF4A3, t as u64]),
        )
        .rgb
    });
    let gt = with_gt.then(|| {
        let grid = FrameGrid::sample(ctx.window, &pose, &ctx.label);
        let (w, h) = (render.width, render.height);
        let observers: Vec<Observer> = OBSERVER_OFFSETS
            .iter()
            .map(|&k| {
                if k == 0 {
                    Observer::new(ctx.cam, &Pose2::IDENTITY, render.depth.clone(), w, h, 1)
                } else {
                    let other = ctx.trajectory.pose(t as i64 + k);
                    let (d, cols, rows) = render_depth(ctx.window, ctx.cam, &other, ctx.stride);
                    Observer::new(ctx.cam, &pose.relative(&other), d, cols, rows, ctx.stride)
                }
            })
            .collect();
        let (invalid, occluded) = masks(&ctx.label, &grid.codes, &observers);
        let scan = lidar_scan(&grid);
        FrameGt {
            codes: grid.codes,
            invalid,
            occluded,
            scan,
        }
    });
    FrameData {
        pose,
        render,
        depth,
        right,
        gt,
    }
}
