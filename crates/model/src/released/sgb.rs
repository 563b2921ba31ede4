//! SGB, the sparse refinement of the seed voxels' lifted features (`pts_bbox_head.sgb`),
//! `docs/released-sgn.md` sec. 1 "SGB on the seeds":
//!
//! ```text
//! p1   = SGFE(block(seed_feats))                    conv_block.spconv_layers.0, proj_block
//! down = max of p1 over the seeds of each 2x2x2 cell floor(coord / 2)
//! p2   = SGFE(block(down)) on the cells             conv_block_down.spconv_layers.0, proj_block_down
//! out  = fc_out([seed_feats, p1, p2[cell of seed]]) 384 -> 128
//! ```
//!
//! Quirk 5: SGB flips the seeds' (x, y, z) to (z, y, x) before building its sparse tensor, so
//! its sites live on the grid (Z, Y, X) of the half grid and its kernels run over
//! (z, y, x) (weights `[C_out, kz, ky, kx, C_in]`); the cells are ordered lexicographically in
//! (z, y, x) on the grid (Z/2, Y/2, X/2). The 1x1x1 convs apply the stored matrix transposed
//! (quirk 5 as well).

use tch::{Device, Tensor, nn};

use super::config::{EMBED, ReleasedConfig};
use super::sgfe::{Linear, Sgfe};
use super::site_coords::{site_features, sorted_unique_xyz};
use super::sparse_block::SparseBlock;
use crate::error::Result;
use crate::sparse::{Cells, Sites};

/// Edge of SGB's down-sampling cells, in half-grid voxels.
pub const SGB_CELL: i64 = 2;

/// SGB (see the module docs).
#[derive(Debug)]
pub struct Sgb {
    conv_block: SparseBlock,
    proj_block: Sgfe,
    conv_block_down: SparseBlock,
    proj_block_down: Sgfe,
    fc_out: Linear,
    grid: [i64; 3],
    device: Device,
}

impl Sgb {
    /// SGB's variables on `p` (the callers pass `root / "pts_bbox_head" / "sgb"`):
    /// `conv_block.spconv_layers.0.*` and `conv_block_down.spconv_layers.0.*` (see
    /// [`SparseBlock::new`], 128 channels), `proj_block.*` and `proj_block_down.*` (see
    /// [`Sgfe::new`], 128 -> 128), `fc_out` `[128, 384]` + bias. The seeds' grid is the half
    /// grid `cfg.feature_grid()`.
    pub fn new(p: &nn::Path, cfg: &ReleasedConfig) -> Result<Sgb> {
        Ok(Sgb {
            conv_block: SparseBlock::new(&(p / "conv_block" / "spconv_layers" / 0), EMBED)?,
            proj_block: Sgfe::new(&(p / "proj_block"), EMBED, EMBED)?,
            conv_block_down: SparseBlock::new(
                &(p / "conv_block_down" / "spconv_layers" / 0),
                EMBED,
            )?,
            proj_block_down: Sgfe::new(&(p / "proj_block_down"), EMBED, EMBED)?,
            fc_out: Linear::new(p / "fc_out", 3 * EMBED, EMBED, true),
            grid: cfg.feature_grid(),
            device: p.device(),
        })
    }

    /// The seeds' grid [X, Y, Z] (the half grid).
    pub fn grid(&self) -> [i64; 3] {
        self.grid
    }

    /// Refined seed features.
    ///
    /// `seed_feats`: float32 `[S, 128]` on the part's device (the lifted features at the
    /// seeds). `seed_xyz`: int64 `[S, 3]` (x, y, z) on the half grid, sorted lexicographically
    /// and unique (ascending flat index, as `nonzero` of the seed mask gives them); any device
    /// (moved to the part's). Returns `[S, 128]` in the features' kind, row i = seed i.
    pub fn forward(&self, seed_feats: &Tensor, seed_xyz: &Tensor) -> Result<Tensor> {
        let (xyz, _) = sorted_unique_xyz("seed_xyz", "seed", seed_xyz, self.grid, self.device)?;
        let s = xyz.size()[0];
        site_features("seed_feats", "seed", seed_feats, s, EMBED, self.device)?;
        if s == 0 {
            return Ok(Tensor::f_zeros(
                [0, EMBED],
                (seed_feats.kind(), self.device),
            )?);
        }
        // Quirk 5: the sparse tensor is addressed (z, y, x).
        let zyx = xyz.f_flip([1_i64])?.f_contiguous()?;
        let [x, y, z] = self.grid;
        let sites = Sites::new(&zyx, [z, y, x])?;
        let p1 = self
            .proj_block
            .forward(&self.conv_block.forward(seed_feats, &sites)?, &sites)?;
        let cells = Cells::cubic(&sites, SGB_CELL)?;
        let down = cells.scatter_max(&p1)?;
        let cell_sites = cells.sites()?;
        let p2 = self.proj_block_down.forward(
            &self.conv_block_down.forward(&down, &cell_sites)?,
            &cell_sites,
        )?;
        let joined = Tensor::f_cat(&[seed_feats, &p1, &cells.gather(&p2)?], 1)?;
        self.fc_out.forward(&joined)
    }
}
