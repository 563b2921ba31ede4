//! Scatter reductions of site features over cells: the sites grouped by
//! `cell = floor(coord / s)` (s per axis), for SGB's x2 down-sampling (max over the seeds of
//! each 2x2x2 cell) and SGFE's multi-scale means (s = 2, 4, 6, 8 on all axes).
//!
//! Cells are the distinct `floor(coord / s)` in lexicographic order of their coordinates
//! (flat-key order on the cell grid `ceil(grid / s)`), as `torch.unique` sorts them; each
//! site knows its cell's index. The reductions sort the sites by cell (a stable sort, so
//! ties keep site order) and run a segment reduction over the contiguous runs, so they are
//! deterministic on every device (no atomic adds) and differentiable.

use tch::Tensor;

use super::sites::{Sites, check_site_features, flat_keys};
use crate::error::{Result, input_error, shape_error};

/// The cells `floor(coord / s)` of a set of sites (see the module documentation).
#[derive(Debug)]
pub struct Cells {
    cell_size: [i64; 3],
    grid: [i64; 3],
    coords: Tensor,
    site_cell: Tensor,
    counts: Tensor,
    order: Tensor,
    n_cells: i64,
    n_sites: i64,
}

impl Cells {
    /// Groups `sites` into cells of `cell_size` voxels per axis (each >= 1). The cell grid is
    /// `ceil(grid / cell_size)` per axis (`grid / s` whenever s divides the grid).
    pub fn new(sites: &Sites, cell_size: [i64; 3]) -> Result<Cells> {
        if cell_size.iter().any(|&s| s < 1) {
            return Err(input_error(
                "cell_size",
                format!("every cell size must be >= 1, found {cell_size:?}"),
            ));
        }
        let g = sites.grid();
        let grid = [0, 1, 2].map(|a| (g[a] + cell_size[a] - 1) / cell_size[a]);
        let device = sites.device();
        let n_sites = sites.len();
        let div = Tensor::from_slice(&cell_size).f_to_device(device)?;
        let cell_of_site = sites.coords().f_floor_divide(&div)?;
        let keys = flat_keys(&cell_of_site, grid)?;
        let (unique, site_cell, counts) = keys.f_internal_unique2(true, true, true)?;
        let n_cells = unique.size()[0];
        let plane = grid[1] * grid[2];
        let coords = Tensor::f_stack(
            &[
                unique.f_floor_divide_scalar(plane)?,
                unique
                    .f_floor_divide_scalar(grid[2])?
                    .f_remainder(grid[1])?,
                unique.f_remainder(grid[2])?,
            ],
            1,
        )?;
        let site_cell = site_cell.f_reshape([n_sites])?;
        let order = site_cell.f_argsort_stable(true, 0, false)?;
        Ok(Cells {
            cell_size,
            grid,
            coords,
            site_cell,
            counts,
            order,
            n_cells,
            n_sites,
        })
    }

    /// [`Cells::new`] with the same cell size on all three axes.
    pub fn cubic(sites: &Sites, cell_size: i64) -> Result<Cells> {
        Cells::new(sites, [cell_size; 3])
    }

    /// The cell size per axis.
    pub fn cell_size(&self) -> [i64; 3] {
        self.cell_size
    }

    /// The cell grid `ceil(grid / cell_size)`.
    pub fn grid(&self) -> [i64; 3] {
        self.grid
    }

    /// Number of cells M.
    pub fn len(&self) -> i64 {
        self.n_cells
    }

    /// True when there are no cells (no sites).
    pub fn is_empty(&self) -> bool {
        self.n_cells == 0
    }

    /// Number of sites N the cells were built from.
    pub fn n_sites(&self) -> i64 {
        self.n_sites
    }

    /// Cell coordinates `[M, 3]` int64 on the cell grid, lexicographically sorted.
    pub fn coords(&self) -> &Tensor {
        &self.coords
    }

    /// The cell index of each site, `[N]` int64.
    pub fn site_cell(&self) -> &Tensor {
        &self.site_cell
    }

    /// Sites per cell, `[M]` int64.
    pub fn counts(&self) -> &Tensor {
        &self.counts
    }

    /// The cells as active sites on the cell grid (e.g. SGB's down-sampled sites).
    pub fn sites(&self) -> Result<Sites> {
        Sites::new(&self.coords, self.grid)
    }

    fn reduce(&self, features: &Tensor, how: &str) -> Result<Tensor> {
        let device = self.site_cell.device();
        let c = check_site_features("features", features, self.n_sites, device)?;
        if self.n_sites == 0 {
            return Ok(Tensor::f_zeros([0, c], (features.kind(), device))?);
        }
        let sorted = features.f_index_select(0, &self.order)?;
        let initial = if how == "max" { f64::NEG_INFINITY } else { 0.0 };
        Ok(Tensor::f_segment_reduce(
            &sorted,
            how,
            Some(&self.counts),
            None,
            None,
            0,
            false,
            initial,
        )?)
    }

    /// Mean of the site features `[N, C]` over each cell: `[M, C]`.
    pub fn scatter_mean(&self, features: &Tensor) -> Result<Tensor> {
        self.reduce(features, "mean")
    }

    /// Elementwise maximum of the site features `[N, C]` over each cell: `[M, C]`.
    pub fn scatter_max(&self, features: &Tensor) -> Result<Tensor> {
        self.reduce(features, "max")
    }

    /// Sum of the site features `[N, C]` over each cell: `[M, C]`.
    pub fn scatter_sum(&self, features: &Tensor) -> Result<Tensor> {
        self.reduce(features, "sum")
    }

    /// Cell features `[M, C]` broadcast back to the sites: `[N, C]` (row n = its cell's row).
    pub fn gather(&self, cell_features: &Tensor) -> Result<Tensor> {
        let size = cell_features.size();
        if size.len() != 2 || size[0] != self.n_cells {
            return Err(shape_error(
                "cell features",
                format!("[{}, C] (one row per cell)", self.n_cells),
                size,
            ));
        }
        if cell_features.device() != self.site_cell.device() {
            return Err(input_error(
                "cell features",
                format!(
                    "on {:?} but the cells are on {:?}",
                    cell_features.device(),
                    self.site_cell.device()
                ),
            ));
        }
        Ok(cell_features.f_index_select(0, &self.site_cell)?)
    }
}
