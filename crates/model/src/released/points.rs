//! The depth branch's point side as released: the pseudo-LiDAR of the released preprocessing
//! (docs/released-sgn.md sec. 4), the voxelisation on the point grid with its 9 point
//! features (quirk 4) and the point MLP `pts_bbox_head.pts_header.voxelize.PPmodel` averaged
//! per voxel.
//!
//! The back-projection runs in plain float64 on the CPU; the voxelisation runs with libtorch's
//! float32 CPU kernels in the released order of operations, so both are bit-equal to the
//! released code on the CPU whatever device the part runs on.

use tch::nn;
use tch::{Device, Kind, Tensor};

use super::camera::{ReleasedCamera, dot};
use super::config::ReleasedConfig;
use crate::error::{Result, input_error, shape_error};

/// Points higher than this (velodyne z, metres) are dropped by the released preprocessing.
pub const MAX_HEIGHT: f64 = 80.0;
/// Margin inside the point range that a point must keep on every axis (strict).
pub const RANGE_MARGIN: f64 = 1e-4;
/// Fewer surviving points than this trigger the released substitution.
pub const MIN_POINTS: i64 = 10;
/// Channels of the point MLP's output (and of the voxel features).
pub const POINT_FEATURE_CHANNELS: i64 = 16;

/// Back-projects a full depth map [H, W] (metres; float32 as released, float64 accepted) to
/// velodyne points, float32 [M, 3] on the CPU, with the released arithmetic: every pixel
/// (zero depth included), row-major (v outer, u inner); P0's intrinsics `x = (u - cu) d / fu
/// + bx`, `y = (v - cv) d / fv + by`, `z = d` with `bx = P0[0,3] / -fu`, `by = P0[1,3] / -fv`;
/// the camera-to-velodyne matrix applied in float64 (summed as numpy does); kept where `x >= 0` and `z < 80`.
///
/// RELEASED QUIRKS: the depth belongs to image 2 but P0's intrinsics are used; zero-depth
/// pixels are not dropped and all land on the camera centre.
pub fn pseudo_lidar(depth: &Tensor, camera: &ReleasedCamera) -> Result<Tensor> {
    check_depth(depth)?;
    let size = depth.size();
    let (rows, cols) = (size[0], size[1]);
    let d = Vec::<f64>::try_from(
        depth
            .to_device(Device::Cpu)
            .to_kind(Kind::Double)
            .reshape([-1]),
    )?;
    let p0 = camera.p0;
    let (fu, fv, cu, cv) = (p0[0][0], p0[1][1], p0[0][2], p0[1][2]);
    if !(fu.is_finite() && fv.is_finite() && fu != 0.0 && fv != 0.0) {
        return Err(input_error(
            "calibration P0",
            format!("focal lengths must be finite and non-zero, found fu {fu}, fv {fv}"),
        ));
    }
    let (bx, by) = (p0[0][3] / -fu, p0[1][3] / -fv);
    let m = camera.cam_to_velo;
    let mut out: Vec<f32> = Vec::with_capacity(3 * d.len());
    for v in 0..rows {
        for u in 0..cols {
            let z = d[(v * cols + u) as usize];
            let x = ((u as f64 - cu) * z) / fu + bx;
            let y = ((v as f64 - cv) * z) / fv + by;
            let velo: [f64; 3] = std::array::from_fn(|r| dot(&m[r], &[x, y, z, 1.0]));
            if velo[0] >= 0.0 && velo[2] < MAX_HEIGHT {
                out.extend(velo.map(|c| c as f32));
            }
        }
    }
    let n = (out.len() / 3) as i64;
    Ok(Tensor::from_slice(&out).view([n, 3]))
}

/// A depth map must be float [H, W].
pub(crate) fn check_depth(depth: &Tensor) -> Result<()> {
    let size = depth.size();
    if size.len() != 2 {
        return Err(shape_error("depth", "[H, W] (metres)", size));
    }
    if !matches!(depth.kind(), Kind::Float | Kind::Double) {
        return Err(input_error(
            "depth",
            format!("must be float32 metres, found {:?}", depth.kind()),
        ));
    }
    Ok(())
}

/// Points must be float [N, >= 3].
pub(crate) fn check_points(points: &Tensor) -> Result<()> {
    let size = points.size();
    if size.len() != 2 || size[1] < 3 {
        return Err(shape_error("points", "[N, 3] (velodyne x, y, z)", size));
    }
    if !matches!(points.kind(), Kind::Float | Kind::Double) {
        return Err(input_error(
            "points",
            format!("must be float32, found {:?}", points.kind()),
        ));
    }
    Ok(())
}

/// The points voxelised on the point grid (= the label grid), all on the CPU.
#[derive(Debug)]
pub struct Voxelised {
    /// The points used, float32 [M, 3]: those strictly inside the range, or the substitute.
    pub points: Tensor,
    /// Voxel (x, y, z) of each point, int64 [M, 3].
    pub point_voxel: Tensor,
    /// The occupied voxels, int64 [V, 3] (x, y, z), sorted lexicographically.
    pub voxels: Tensor,
    /// Row of `voxels` of each point, int64 [M].
    pub inverse: Tensor,
    /// True when fewer than 10 points survived and the substitute points are used.
    pub substituted: bool,
}

/// Released voxelisation of float32 velodyne points [N, >=3] (only x, y, z are read): keep
/// points with `lo + 1e-4 < p < hi - 1e-4` on every axis; voxel `trunc(n * (p - lo) / (hi -
/// lo))` in float32, in that order (on CUDA the released division by a scalar goes through
/// its reciprocal, so a point on a voxel boundary can land differently there; this runs on
/// the CPU like the reference); the unique voxels in lexicographic order.
///
/// Fewer than 10 surviving points: the released code substitutes 10 *unseeded random* points
/// in [0, 1)^3, so its output for such a frame is not reproducible. This port substitutes a
/// fixed set instead, the 10 points `(k + 0.5) / 10 * (1, 1, 1)`, k = 0..9, in the same cube:
/// deterministic, and different from any released run (which differ from each other).
pub fn voxelise(cfg: &ReleasedConfig, points: &Tensor) -> Result<Voxelised> {
    check_points(points)?;
    let size = points.size();
    let pts = points
        .to_device(Device::Cpu)
        .narrow(1, 0, 3)
        .to_kind(Kind::Float)
        .contiguous();
    let r = cfg.point_range;
    let mut keep = Tensor::ones([size[0]], (Kind::Bool, Device::Cpu));
    for a in 0..3 {
        let col = pts.select(1, a as i64);
        keep = keep
            .logical_and(&col.gt(r[a] + RANGE_MARGIN))
            .logical_and(&col.lt(r[a + 3] - RANGE_MARGIN));
    }
    let mut pts = pts.index_select(0, &keep.nonzero().squeeze_dim(1));
    let substituted = pts.size()[0] < MIN_POINTS;
    if substituted {
        let s: Vec<f32> = (0..MIN_POINTS)
            .flat_map(|k| [(k as f32 + 0.5) / MIN_POINTS as f32; 3])
            .collect();
        pts = Tensor::from_slice(&s).view([MIN_POINTS, 3]);
    }
    let cols: Vec<Tensor> = (0..3)
        .map(|a| {
            ((pts.select(1, a as i64) - r[a]) * cfg.label_grid[a] as f64 / (r[a + 3] - r[a]))
                .to_kind(Kind::Int64)
        })
        .collect();
    let point_voxel = Tensor::stack(&cols, 1);
    let [gx, gy, gz] = cfg.label_grid;
    // a float32 value just below the bound can still round up to n: clamp to the grid (the
    // 1e-4 margin keeps this from happening at the released sizes)
    let point_voxel = Tensor::stack(
        &[
            point_voxel.select(1, 0).clamp(0, gx - 1),
            point_voxel.select(1, 1).clamp(0, gy - 1),
            point_voxel.select(1, 2).clamp(0, gz - 1),
        ],
        1,
    );
    // lexicographic (x, y, z) order = ascending flat index in the grid
    let key =
        (point_voxel.select(1, 0) * gy + point_voxel.select(1, 1)) * gz + point_voxel.select(1, 2);
    let (uniq, inverse, _) = key.internal_unique2(true, true, false);
    let voxels = Tensor::stack(
        &[
            uniq.divide_scalar_mode(gy * gz, "floor"),
            uniq.divide_scalar_mode(gz, "floor").remainder(gy),
            uniq.remainder(gz),
        ],
        1,
    );
    Ok(Voxelised {
        points: pts,
        point_voxel,
        voxels,
        inverse: inverse.reshape([-1]),
        substituted,
    })
}

/// Mean of `x` [M, C] per segment `inverse` [M] into [n, C] (empty segments 0), the released
/// `index_add` then divide by the count.
pub(crate) fn segment_mean(x: &Tensor, inverse: &Tensor, n: i64) -> Tensor {
    let sum = Tensor::zeros([n, x.size()[1]], (x.kind(), x.device())).index_add(0, inverse, x);
    let count = inverse
        .bincount(None::<Tensor>, n)
        .to_kind(x.kind())
        .clamp_min(1.0);
    sum / count.unsqueeze(1)
}

/// The 9 released point features [M, 9] (float32, CPU): `[p, p - mean of its voxel's points,
/// p - voxel corner]`.
///
/// RELEASED QUIRK: the last three are named a centre offset in the released code but use the
/// voxel's corner `index * cell + lo`, with `cell = (hi - lo) / n` in float32.
pub fn point_features(cfg: &ReleasedConfig, v: &Voxelised) -> Tensor {
    let n_vox = v.voxels.size()[0];
    let mean = segment_mean(&v.points, &v.inverse, n_vox).index_select(0, &v.inverse);
    let r = cfg.point_range;
    let lo = Tensor::from_slice(&[r[0] as f32, r[1] as f32, r[2] as f32]);
    let hi = Tensor::from_slice(&[r[3] as f32, r[4] as f32, r[5] as f32]);
    let n = Tensor::from_slice(&cfg.label_grid.map(|g| g as f32));
    let cell = (&hi - &lo) / n;
    let corner = v.point_voxel.to_kind(Kind::Float) * cell + lo;
    Tensor::cat(
        &[
            v.points.shallow_clone(),
            &v.points - mean,
            &v.points - corner,
        ],
        1,
    )
}

/// `pts_bbox_head.pts_header.voxelize.PPmodel`: Linear 9 -> 16, LayerNorm, ReLU,
/// Linear 16 -> 16 per point, then the mean per voxel.
#[derive(Debug)]
pub(crate) struct PointMlp {
    fc0: nn::Linear,
    norm: nn::LayerNorm,
    fc3: nn::Linear,
}

impl PointMlp {
    pub(crate) fn new(p: &nn::Path) -> PointMlp {
        let c = POINT_FEATURE_CHANNELS;
        PointMlp {
            fc0: nn::linear(p / "0", 9, c, Default::default()),
            norm: nn::layer_norm(p / "1", vec![c], Default::default()),
            fc3: nn::linear(p / "3", c, c, Default::default()),
        }
    }

    /// Point features [M, 9] -> voxel features [V, 16] on `device`, in the weights' kind.
    pub(crate) fn forward(
        &self,
        features: &Tensor,
        inverse: &Tensor,
        n_voxels: i64,
        device: Device,
    ) -> Tensor {
        let h = features
            .to_device(device)
            .to_kind(self.fc0.ws.kind())
            .apply(&self.fc0)
            .apply(&self.norm)
            .relu()
            .apply(&self.fc3);
        segment_mean(&h, &inverse.to_device(device), n_voxels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> ReleasedConfig {
        ReleasedConfig::preset("proood-sgn-small").unwrap()
    }

    #[test]
    fn voxelise_sorts_keeps_strictly_inside_and_substitutes() {
        let cfg = small();
        // range x 0..12.8, y -6.4..6.4, z -2..4.4 at 0.2 m
        let pts = Tensor::from_slice(&[
            1.0f32, 0.0, 0.0, // voxel (5, 32, 10)
            0.1, -6.3, -1.9, // voxel (0, 0, 0)
            0.00005, 1.0, 1.0, // x too close to lo: dropped
            12.79995, 1.0, 1.0, // x too close to hi: dropped
            1.05, 0.05, 0.05, // voxel (5, 32, 10) again
        ])
        .view([5, 3]);
        let v = voxelise(&cfg, &pts).unwrap();
        assert!(v.substituted, "2 survivors < 10");
        assert_eq!(v.points.size(), [10, 3]);
        let many = Tensor::cat(&(0..5).map(|_| pts.shallow_clone()).collect::<Vec<_>>(), 0);
        let v = voxelise(&cfg, &many).unwrap();
        assert!(!v.substituted);
        assert_eq!(v.points.size(), [15, 3]);
        assert_eq!(
            Vec::<i64>::try_from(v.voxels.reshape([-1])).unwrap(),
            vec![0, 0, 0, 5, 32, 10]
        );
        assert_eq!(
            Vec::<i64>::try_from(v.inverse.narrow(0, 0, 3)).unwrap(),
            vec![1, 0, 1]
        );
        let f = point_features(&cfg, &v);
        assert_eq!(f.size(), [15, 9]);
        // corner offset of (1.0, 0.0, 0.0) in voxel (5, 32, 10): (0, 0, 0) up to float32
        let corner = f.get(0).narrow(0, 6, 3).abs().max().double_value(&[]);
        assert!(corner < 1e-5, "{corner}");
        assert!(voxelise(&cfg, &Tensor::zeros([4, 2], (Kind::Float, Device::Cpu))).is_err());
    }

    #[test]
    fn pseudo_lidar_keeps_zero_depth_at_the_camera_centre() {
        let p0 = [
            [100.0, 0.0, 2.0, 0.0],
            [0.0, 100.0, 1.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        // camera x right, y down, z forward -> velodyne x forward, y left, z up
        let cam_to_velo = [
            [0.0, 0.0, 1.0, 0.5],
            [-1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 1.5],
        ];
        let camera = ReleasedCamera {
            p2: p0,
            velo_to_cam: p0,
            p0,
            cam_to_velo,
        };
        // (v, u) = (0, 2) lands 101.5 m high and (1, 2) behind the car: both dropped
        let depth = Tensor::from_slice(&[0.0f32, 10.0, 10000.0, 10.0, 90.0, -1.0]).view([2, 3]);
        let pts = pseudo_lidar(&depth, &camera).unwrap();
        let want = Tensor::from_slice(&[
            0.5f32, 0.0, 1.5, 10.5, 0.1, 1.6, 10.5, 0.2, 1.5, 90.5, 0.9, 1.5,
        ])
        .view([4, 3]);
        assert_eq!(pts.size(), [4, 3]);
        let err = (&pts - want).abs().max().double_value(&[]);
        assert!(err < 1e-6, "{pts}");
        assert!(pseudo_lidar(&Tensor::zeros([3], (Kind::Float, Device::Cpu)), &camera).is_err());
    }
}
