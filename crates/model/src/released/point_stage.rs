//! The depth branch's sparse point stage (`pts_bbox_head.pts_header.voxelize.soft_model`),
//! `docs/released-sgn.md` sec. 1 "sparse stage": over the point-grid voxels that hold
//! pseudo-LiDAR points, two residual sparse blocks (`conv_block.spconv_layers.{0,1}`, 16
//! channels) and an SGFE (`proj_block`, 16 -> 1), then a sigmoid; scattered into the dense
//! point grid (0 at every voxel without points), it is the BEV U-Net's input.
//!
//! The sites are the voxels in their (x, y, z) coordinates on the label grid [X, Y, Z], so the
//! sparse kernels run over (x, y, z) (quirk 5; SGB uses (z, y, x)). The 1x1x1 convs apply the
//! stored matrix transposed (quirk 5).

use tch::{Device, Tensor, nn};

use super::config::ReleasedConfig;
use super::sgfe::Sgfe;
use super::site_coords::{site_features, sorted_unique_xyz};
use super::sparse_block::SparseBlock;
use crate::error::Result;
use crate::sparse::Sites;

/// Channels of the per-voxel point features (the point MLP's output).
pub const POINT_CHANNELS: i64 = 16;

/// Residual sparse blocks of the point stage.
const BLOCKS: i64 = 2;

/// The point stage (see the module docs).
#[derive(Debug)]
pub struct PointStage {
    blocks: Vec<SparseBlock>,
    proj: Sgfe,
    grid: [i64; 3],
    device: Device,
}

impl PointStage {
    /// The stage's variables on `p` (the callers pass
    /// `root / "pts_bbox_head" / "pts_header" / "voxelize" / "soft_model"`):
    /// `conv_block.spconv_layers.{0,1}.*` (see [`SparseBlock::new`]) and `proj_block.*`
    /// (see [`Sgfe::new`], 16 -> 1). The point grid is `cfg.label_grid`.
    pub fn new(p: &nn::Path, cfg: &ReleasedConfig) -> Result<PointStage> {
        let layers = p / "conv_block" / "spconv_layers";
        let blocks = (0..BLOCKS)
            .map(|b| SparseBlock::new(&(&layers / b), POINT_CHANNELS))
            .collect::<Result<Vec<_>>>()?;
        let proj = Sgfe::new(&(p / "proj_block"), POINT_CHANNELS, 1)?;
        Ok(PointStage {
            blocks,
            proj,
            grid: cfg.label_grid,
            device: p.device(),
        })
    }

    /// The point grid [X, Y, Z].
    pub fn grid(&self) -> [i64; 3] {
        self.grid
    }

    /// Soft occupancy of the point grid.
    ///
    /// `voxel_coords`: int64 `[V, 3]` (x, y, z), inside the grid, sorted lexicographically and
    /// unique (as `torch.unique(dim=0)` gives them); any device (moved to the part's).
    /// `voxel_feats`: float32 `[V, 16]` on the part's device, row i = voxel i.
    /// Returns `[X, Y, Z]` in the features' kind (contiguous, on the part's device): the sigmoid of the
    /// single output channel at each voxel, 0 elsewhere.
    pub fn forward(&self, voxel_coords: &Tensor, voxel_feats: &Tensor) -> Result<Tensor> {
        let (coords, keys) = sorted_unique_xyz(
            "voxel_coords",
            "voxel",
            voxel_coords,
            self.grid,
            self.device,
        )?;
        let v = coords.size()[0];
        site_features(
            "voxel_feats",
            "voxel",
            voxel_feats,
            v,
            POINT_CHANNELS,
            self.device,
        )?;
        let [x, y, z] = self.grid;
        let dense = Tensor::f_zeros([x * y * z], (voxel_feats.kind(), self.device))?;
        if v == 0 {
            return Ok(dense.f_reshape([x, y, z])?);
        }
        // Kernel axes (x, y, z): the coordinates are used as given (quirk 5).
        let sites = Sites::new(&coords, self.grid)?;
        let mut f = voxel_feats.shallow_clone();
        for block in &self.blocks {
            f = block.forward(&f, &sites)?;
        }
        let occ = self.proj.forward(&f, &sites)?.f_sigmoid()?.f_reshape([v])?;
        Ok(dense.f_index_copy(0, &keys, &occ)?.f_reshape([x, y, z])?)
    }
}
