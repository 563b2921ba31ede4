//! Depth-guided proposal (paper Sec. 3.2): the depth map is back-projected into a pseudo-LiDAR
//! point cloud (every pixel with depth > 0, velodyne frame, kept where x >= `min_x` and
//! z < `max_height`, as the SSC code bases do), the feature-grid voxels hit by a point form the
//! visible set V, and F_coarse = ReLU(BN(conv(concat(F^3D, V)))).
//!
//! Back-projection uses the frame's P = P2 @ [Tr; 0 0 0 1] = [M | p4] directly:
//! velo = M^-1 (d [u, v, 1] - p4) (exact for the rectified KITTI cameras, whose projection's
//! third row gives w = camera depth). Differs from SGN/VoxFormer: they keep only the seed
//! features of proposed voxels; here the proposal conv sees V as an extra channel and every
//! voxel keeps its FLoSP features, so the auxiliary head has context in occluded space.

use tch::nn;
use tch::{Kind, Tensor};

use crate::layers::{ConvBn, channels_last};

use super::config::ImageFeatures;

/// Grid geometry needed to voxelise points.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GridGeometry {
    pub(crate) dims: [i64; 3],
    pub(crate) voxel: [f64; 3],
    pub(crate) origin: [f64; 3],
}

/// Pseudo-LiDAR filter bounds.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PointFilter {
    pub(crate) min_x: f64,
    pub(crate) max_height: f64,
}

/// Back-projects every pixel with a positive finite depth; returns velodyne points [M, 3].
pub(crate) fn pseudo_lidar(
    depth: &Tensor,
    inv_m: [[f64; 3]; 3],
    p4: [f64; 3],
    filter: PointFilter,
) -> Tensor {
    let dev = depth.device();
    let size = depth.size();
    let (h, w) = (size[0], size[1]);
    let opts = (Kind::Float, dev);
    let v = Tensor::arange(h, opts).view([h, 1]).expand([h, w], false);
    let u = Tensor::arange(w, opts).view([1, w]).expand([h, w], false);
    let d = depth.to_kind(Kind::Float);
    let valid = d.gt(0.0).logical_and(&d.isfinite());
    let d = d.masked_select(&valid);
    let u = u.masked_select(&valid);
    let v = v.masked_select(&valid);
    let rhs = Tensor::stack(&[&u * &d - p4[0], &v * &d - p4[1], &d - p4[2]], 1); // [M, 3]
    let flat: Vec<f32> = inv_m.iter().flatten().map(|&x| x as f32).collect();
    let inv = Tensor::from_slice(&flat).view([3, 3]).to_device(dev);
    let pts = rhs.matmul(&inv.tr());
    let keep = pts
        .select(1, 0)
        .ge(filter.min_x)
        .logical_and(&pts.select(1, 2).lt(filter.max_height));
    let idx = keep.nonzero().squeeze_dim(1);
    pts.index_select(0, &idx)
}

/// Visible set V: bool [x, y, z], true where at least one point falls in the voxel.
pub(crate) fn visible_mask(points: &Tensor, g: GridGeometry) -> Tensor {
    let (idx, n_vox) = voxel_indices(points, g);
    let mut mask = Tensor::zeros([n_vox], (Kind::Bool, points.device()));
    let _ = mask.index_fill_(0, &idx, 1);
    mask.view([g.dims[0], g.dims[1], g.dims[2]])
}

/// Points per voxel, saturated at 255: uint8 [x, y, z] (nonzero exactly where
/// [`visible_mask`] is true).
pub(crate) fn hit_counts(points: &Tensor, g: GridGeometry) -> Tensor {
    let (idx, n_vox) = voxel_indices(points, g);
    idx.bincount::<Tensor>(None, n_vox)
        .clamp_max(i64::from(u8::MAX))
        .to_kind(Kind::Uint8)
        .view([g.dims[0], g.dims[1], g.dims[2]])
}

/// The flat (C-order) voxel index of every point inside the grid, and the voxel count.
fn voxel_indices(points: &Tensor, g: GridGeometry) -> (Tensor, i64) {
    let (flat, inside, n_vox) = voxel_indices_inside(points, g);
    (flat.masked_select(&inside), n_vox)
}

/// Every point's flat voxel index (clamped into the grid), whether it lies inside the grid,
/// and the voxel count.
fn voxel_indices_inside(points: &Tensor, g: GridGeometry) -> (Tensor, Tensor, i64) {
    let dev = points.device();
    let n_vox = g.dims.iter().product::<i64>();
    let mut inside = Tensor::ones([points.size()[0]], (Kind::Bool, dev));
    let mut flat = Tensor::zeros([points.size()[0]], (Kind::Int64, dev));
    for a in 0..3 {
        let i = ((points.select(1, a as i64) - g.origin[a]) / g.voxel[a]).floor();
        inside = inside
            .logical_and(&i.ge(0.0))
            .logical_and(&i.lt(g.dims[a] as f64));
        let stride: i64 = g.dims[a + 1..].iter().product();
        flat += i.to_kind(Kind::Int64).clamp(0, g.dims[a] - 1) * stride;
    }
    (flat, inside, n_vox)
}

/// The proposal convolution fusing F^3D and V into F_coarse.
#[derive(Debug)]
pub(crate) struct Proposal {
    conv: ConvBn<nn::Conv3D>,
    features: ImageFeatures,
}

impl Proposal {
    pub(crate) fn new(p: &nn::Path, c2d: i64, c: i64, k: i64, features: ImageFeatures) -> Proposal {
        Proposal {
            conv: ConvBn::new3d(p / "conv", p / "bn", c2d + 1, c, k, 1),
            features,
        }
    }

    /// f3d [C2, x, y, z], visible bool [x, y, z] -> F_coarse [C, x, y, z].
    pub(crate) fn forward(&self, f3d: &Tensor, visible: &Tensor, train: bool) -> Tensor {
        let v = visible.to_kind(Kind::Float).unsqueeze(0);
        let f = match self.features {
            ImageFeatures::All => f3d.shallow_clone(),
            ImageFeatures::Visible => f3d * &v,
        };
        let x = channels_last(&Tensor::cat(&[f, v], 0).unsqueeze(0));
        self.conv
            .forward(&x, train, true)
            .squeeze_dim(0)
            .contiguous()
    }
}
