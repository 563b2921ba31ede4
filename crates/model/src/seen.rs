//! The space the camera saw, from the frame's own depth map (a product addition, not part of
//! the paper's method): a label-grid voxel is *seen* when its centre projects into the image
//! in front of the camera and lies at most `margin` metres behind the depth surface at that
//! pixel. Everything else (outside the image, or deeper behind a surface) is space no input
//! of this frame says anything about.
//!
//! The depth map's holes (0: sky, beyond range, stereo shadows, dropouts) are first filled with
//! the deepest depth of a `HOLE_WINDOW` x `HOLE_WINDOW` neighbourhood, so that a hole inside a
//! surface does not cut a tunnel of "unseen" through it; a pixel still without depth (sky, far
//! road) sees the whole ray. Used by `ScoreOptions::unseen` to keep EchoOOD's claims to voxels
//! the camera could have evidence for.

use tch::{Device, Kind, Tensor};

use crate::error::{Result, input_error, shape_error};
use crate::geometry::{ImageFromVelo, voxel_centres};

/// Side of the window (pixels, odd) whose deepest depth fills a hole.
pub const HOLE_WINDOW: i64 = 5;

/// Default depth margin (metres) behind the surface still counted as seen: 1.2 m is the
/// largest of the benchmark's AuPRC_r ranges, and covers the depth of an object whose front
/// face the camera sees (the planted anomalies are at most about 1.5 m deep).
pub const DEFAULT_MARGIN: f64 = 1.2;

/// The label grid the mask is computed on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenGrid {
    /// Voxels per axis (x, y, z).
    pub dims: [i64; 3],
    /// Voxel side, metres.
    pub voxel: f64,
    /// Velodyne-frame corner of voxel (0, 0, 0), metres.
    pub origin: [f64; 3],
}

/// The seen space of one frame: bool [X, Y, Z] on `depth`'s device. `depth` is [H, W] metres
/// (camera-2 z; 0 or non-finite = no depth), `proj` its frame's P2 @ [Tr; 0 0 0 1].
pub fn seen_space(
    depth: &Tensor,
    proj: &ImageFromVelo,
    grid: SeenGrid,
    margin: f64,
) -> Result<Tensor> {
    let size = depth.size();
    if size.len() != 2 {
        return Err(shape_error("depth", "[H, W]", size));
    }
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(input_error(
            "unseen margin",
            format!("{margin} is not a finite depth >= 0 m"),
        ));
    }
    let (h, w) = (size[0], size[1]);
    let dev: Device = depth.device();
    let d = depth.to_kind(Kind::Float);
    let d = d.where_self(&d.isfinite().logical_and(&d.gt(0.0)), &d.zeros_like());
    let filled = d
        .view([1, 1, h, w])
        .max_pool2d(
            [HOLE_WINDOW, HOLE_WINDOW],
            [1, 1],
            [HOLE_WINDOW / 2; 2],
            [1, 1],
            false,
        )
        .view([h * w]);
    let centres = voxel_centres(grid.dims, [grid.voxel; 3], grid.origin, dev);
    let n = centres.size()[0];
    let homo = Tensor::cat(&[centres, Tensor::ones([n, 1], (Kind::Float, dev))], 1);
    let uvw = homo.matmul(&proj.tensor(dev).tr()); // [N, 3] = (u z, v z, z)
    let z = uvw.select(1, 2);
    let safe = z.clamp_min(1e-6);
    let u = (uvw.select(1, 0) / &safe).round();
    let v = (uvw.select(1, 1) / &safe).round();
    let inside = z
        .gt(1e-6)
        .logical_and(&u.ge(0.0))
        .logical_and(&u.lt(w as f64))
        .logical_and(&v.ge(0.0))
        .logical_and(&v.lt(h as f64));
    let pixel = (v.clamp(0.0, (h - 1) as f64) * w as f64 + u.clamp(0.0, (w - 1) as f64))
        .to_kind(Kind::Int64);
    let surface = filled.index_select(0, &pixel);
    let in_front = surface
        .eq(0.0)
        .logical_or(&z.le_tensor(&(&surface + margin)));
    Ok(inside
        .logical_and(&in_front)
        .view([grid.dims[0], grid.dims[1], grid.dims[2]]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at the velodyne origin looking along +x (z_cam = x), focal 10, centre (8, 4):
    /// pixel u = 8 - 10 y / x, v = 4 - 10 z / x, on a 16 x 8 image.
    fn camera() -> ImageFromVelo {
        ImageFromVelo([
            [8.0, -10.0, 0.0, 0.0],
            [4.0, 0.0, -10.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ])
    }

    /// A 1 m grid 8 deep along x from x = 0, 3 wide (y in [-1.5, 1.5]), 1 tall (z in [-0.5, 0.5]).
    fn grid() -> SeenGrid {
        SeenGrid {
            dims: [8, 3, 1],
            voxel: 1.0,
            origin: [0.0, -1.5, -0.5],
        }
    }

    fn column(seen: &Tensor, y: i64) -> Vec<bool> {
        (0..8).map(|x| seen.int64_value(&[x, y, 0]) != 0).collect()
    }

    #[test]
    fn a_wall_hides_what_lies_deeper_than_the_margin() {
        let depth = Tensor::full([8, 16], 3.0, (Kind::Float, Device::Cpu));
        let seen = seen_space(&depth, &camera(), grid(), 1.0).unwrap();
        // Centres at x = 0.5 .. 7.5 on the optical axis: seen up to 3 + 1 m.
        assert_eq!(
            column(&seen, 1),
            [true, true, true, true, false, false, false, false]
        );
        let seen = seen_space(&depth, &camera(), grid(), 0.0).unwrap();
        assert_eq!(
            column(&seen, 1),
            [true, true, true, false, false, false, false, false]
        );
    }

    #[test]
    fn a_ray_without_depth_sees_its_whole_length_and_a_hole_is_filled() {
        let mut depth = Tensor::zeros([8, 16], (Kind::Float, Device::Cpu));
        let seen = seen_space(&depth, &camera(), grid(), 0.5).unwrap();
        assert!(column(&seen, 1).iter().all(|s| *s));
        // A wall at 2 m with one hole on the optical axis: the hole takes its neighbours' depth.
        let _ = depth.fill_(2.0);
        let _ = depth.get(4).get(8).fill_(0.0);
        let seen = seen_space(&depth, &camera(), grid(), 0.4).unwrap();
        assert_eq!(
            column(&seen, 1),
            [true, true, false, false, false, false, false, false]
        );
    }

    #[test]
    fn voxels_outside_the_image_or_behind_the_camera_are_unseen() {
        let depth = Tensor::full([8, 16], 100.0, (Kind::Float, Device::Cpu));
        let seen = seen_space(&depth, &camera(), grid(), 1.0).unwrap();
        // y = +-1 m at x = 0.5 projects to u = 8 -+ 20: outside; at x >= 1.5 it is inside.
        assert_eq!(
            column(&seen, 0),
            [false, true, true, true, true, true, true, true]
        );
        let behind = SeenGrid {
            origin: [-8.0, -1.5, -0.5],
            ..grid()
        };
        let seen = seen_space(&depth, &camera(), behind, 1.0).unwrap();
        assert_eq!(seen.sum(Kind::Int64).int64_value(&[]), 0);
    }

    #[test]
    fn a_negative_margin_is_refused_by_name() {
        let depth = Tensor::zeros([8, 16], (Kind::Float, Device::Cpu));
        let e = seen_space(&depth, &camera(), grid(), -1.0).unwrap_err();
        assert!(e.to_string().contains("unseen margin"), "{e}");
    }
}
