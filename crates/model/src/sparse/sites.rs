//! The active sites of a sparse tensor: integer coordinates `[N, 3]` (int64, the caller's
//! axis order, each in `0..grid[a]`) on a grid `[G0, G1, G2]`, validated once, with a lookup
//! from coordinates to site index and a cache of the rulebooks built on them.
//!
//! Site `n` is row `n` of the coordinates (the caller's order is kept; nothing is sorted).
//! A voxel's flat key is `(c0 * G1 + c1) * G2 + c2` (C order, last axis fastest).
//!
//! # Lookup
//!
//! [`Lookup::Dense`] keeps an int64 table with one entry per grid voxel (site index or -1):
//! `8 * G0 * G1 * G2` bytes, e.g. 16 MiB for the 256 x 256 x 32 point grid, 2 MiB for the
//! 128 x 128 x 16 half grid, 0.5 MiB for SGB's 8 x 64 x 64 cell grid; a query is one gather.
//! [`Lookup::Sorted`] keeps the sites' keys sorted (16 bytes per site) and answers by binary
//! search (`searchsorted`), for grids too large for a table. [`Lookup::Auto`] (what
//! [`Sites::new`] uses) takes the table up to [`DENSE_LOOKUP_MAX_VOXELS`] voxels (2^24,
//! 128 MiB) and the sorted keys above.

use std::sync::Mutex;

use tch::{Device, Kind, Tensor};

use super::rulebook::Rulebook;
use crate::error::{Result, input_error, shape_error};

/// Largest grid (in voxels) for which [`Lookup::Auto`] builds a dense table (2^24 voxels,
/// i.e. a 128 MiB int64 table).
pub const DENSE_LOOKUP_MAX_VOXELS: i64 = 1 << 24;

/// How [`Sites`] maps coordinates to site indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lookup {
    /// [`Lookup::Dense`] up to [`DENSE_LOOKUP_MAX_VOXELS`] grid voxels, else [`Lookup::Sorted`].
    Auto,
    /// An int64 table over the whole grid (site index, -1 where inactive): `8 * volume` bytes.
    Dense,
    /// The sites' flat keys sorted, queried by binary search: `16 * N` bytes.
    Sorted,
}

/// The resolved lookup structure.
#[derive(Debug)]
enum Table {
    /// `[volume]` int64, site index or -1.
    Dense(Tensor),
    /// Sorted flat keys `[N]` and the site index of each `[N]`.
    Sorted { keys: Tensor, sites: Tensor },
}

/// Active sites on a 3-D grid (see the module documentation).
///
/// `Sites` is `Send` (not `Sync`, like `tch::Tensor`). It caches the rulebooks built through
/// [`Sites::rulebook`], so every layer on the same sites shares one per (kernel, dilation).
#[derive(Debug)]
pub struct Sites {
    coords: Tensor,
    keys: Tensor,
    grid: [i64; 3],
    n: i64,
    table: Table,
    rulebooks: Mutex<Vec<Rulebook>>,
}

fn grid_volume(grid: [i64; 3]) -> Result<i64> {
    if grid.iter().any(|&g| g < 1) {
        return Err(input_error(
            "grid",
            format!("every grid size must be >= 1, found {grid:?}"),
        ));
    }
    grid[0]
        .checked_mul(grid[1])
        .and_then(|v| v.checked_mul(grid[2]))
        .ok_or_else(|| input_error("grid", format!("grid {grid:?} has more than 2^63 voxels")))
}

/// Flat C-order keys of coordinates `[..., 3]` on `grid` (no range check).
pub(crate) fn flat_keys(coords: &Tensor, grid: [i64; 3]) -> Result<Tensor> {
    let c0 = coords.f_select(-1, 0)?;
    let c1 = coords.f_select(-1, 1)?;
    let c2 = coords.f_select(-1, 2)?;
    Ok(c0
        .f_mul_scalar(grid[1])?
        .f_add(&c1)?
        .f_mul_scalar(grid[2])?
        .f_add(&c2)?)
}

/// Checks that `coords` is an int64 `[N, 3]` tensor; `name` is used in the errors.
fn check_coords_tensor(name: &str, coords: &Tensor) -> Result<()> {
    let size = coords.size();
    if size.len() != 2 || size[1] != 3 {
        return Err(shape_error(name, "[N, 3] (int64 coordinates)", size));
    }
    if coords.kind() != Kind::Int64 {
        return Err(input_error(
            name,
            format!(
                "coordinates must be int64, found {:?} (convert with .to_kind(Kind::Int64); \
                 floating-point coordinates are refused rather than rounded)",
                coords.kind()
            ),
        ));
    }
    Ok(())
}

impl Sites {
    /// Validates `coords` (`[N, 3]` int64, each column in `0..grid[a]`, no two rows equal) and
    /// builds the lookup ([`Lookup::Auto`]). The sites live on `coords`' device.
    pub fn new(coords: &Tensor, grid: [i64; 3]) -> Result<Sites> {
        Sites::with_lookup(coords, grid, Lookup::Auto)
    }

    /// [`Sites::new`] with an explicit lookup structure.
    pub fn with_lookup(coords: &Tensor, grid: [i64; 3], lookup: Lookup) -> Result<Sites> {
        check_coords_tensor("coords", coords)?;
        let volume = grid_volume(grid)?;
        let coords = coords.f_contiguous()?;
        let n = coords.size()[0];
        let device = coords.device();
        if n > 0 {
            let grid_t = Tensor::from_slice(&grid).f_to_device(device)?;
            let bad = coords
                .f_lt(0)?
                .f_logical_or(&coords.f_ge_tensor(&grid_t)?)?
                .f_any_dims(Some([1_i64].as_slice()), false)?;
            if let Some(i) = first_true(&bad)? {
                let c = row(&coords, i)?;
                return Err(input_error(
                    "coords",
                    format!(
                        "site {i} has coordinate {c:?} outside the grid {grid:?} \
                         (column a must be in 0..grid[a])"
                    ),
                ));
            }
        }
        let keys = flat_keys(&coords, grid)?;
        let resolved = match lookup {
            Lookup::Auto if volume <= DENSE_LOOKUP_MAX_VOXELS => Lookup::Dense,
            Lookup::Auto => Lookup::Sorted,
            other => other,
        };
        let index = Tensor::f_arange(n, (Kind::Int64, device))?;
        let (table, duplicate) = match resolved {
            Lookup::Dense => {
                let mut table = Tensor::f_full([volume], -1, (Kind::Int64, device))?;
                let _ = table.f_index_copy_(0, &keys, &index)?;
                // With repeated keys only one of the rows can own the entry.
                let back = table.f_index_select(0, &keys)?;
                let dup = back.f_ne_tensor(&index)?;
                let duplicate = match first_true(&dup)? {
                    Some(i) => {
                        let j = back.f_int64_value(&[i])?;
                        Some((i.min(j), i.max(j)))
                    }
                    None => None,
                };
                (Table::Dense(table), duplicate)
            }
            _ => {
                let (sorted, order) = keys.f_sort_stable(true, 0, false)?;
                let duplicate = if n > 1 {
                    let same = sorted.f_narrow(0, 1, n - 1)?.f_eq_tensor(&sorted.f_narrow(
                        0,
                        0,
                        n - 1,
                    )?)?;
                    match first_true(&same)? {
                        Some(t) => {
                            let i = order.f_int64_value(&[t])?;
                            let j = order.f_int64_value(&[t + 1])?;
                            Some((i.min(j), i.max(j)))
                        }
                        None => None,
                    }
                } else {
                    None
                };
                (
                    Table::Sorted {
                        keys: sorted,
                        sites: order,
                    },
                    duplicate,
                )
            }
        };
        if let Some((i, j)) = duplicate {
            let c = row(&coords, i)?;
            return Err(input_error(
                "coords",
                format!(
                    "duplicate coordinate {c:?} at sites {i} and {j} (active sites must be unique)"
                ),
            ));
        }
        Ok(Sites {
            coords,
            keys,
            grid,
            n,
            table,
            rulebooks: Mutex::new(Vec::new()),
        })
    }

    /// The sites of the `true` voxels of a bool (or 0/1 integer) mask `[G0, G1, G2]`, in
    /// lexicographic (flat-key) order; the grid is the mask's shape.
    pub fn from_mask(mask: &Tensor) -> Result<Sites> {
        let size = mask.size();
        if size.len() != 3 {
            return Err(shape_error("mask", "[G0, G1, G2]", size));
        }
        let coords = mask.f_ne(0)?.f_nonzero()?;
        Sites::new(&coords, [size[0], size[1], size[2]])
    }

    /// The coordinates `[N, 3]` int64 (contiguous), in site order.
    pub fn coords(&self) -> &Tensor {
        &self.coords
    }

    /// The flat key `(c0 * G1 + c1) * G2 + c2` of each site, `[N]` int64.
    pub fn keys(&self) -> &Tensor {
        &self.keys
    }

    /// The grid `[G0, G1, G2]`.
    pub fn grid(&self) -> [i64; 3] {
        self.grid
    }

    /// Number of sites N.
    pub fn len(&self) -> i64 {
        self.n
    }

    /// True when there are no sites.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The device of the coordinates (and of every tensor derived from them).
    pub fn device(&self) -> Device {
        self.coords.device()
    }

    /// The lookup structure in use ([`Lookup::Dense`] or [`Lookup::Sorted`]).
    pub fn lookup(&self) -> Lookup {
        match self.table {
            Table::Dense(_) => Lookup::Dense,
            Table::Sorted { .. } => Lookup::Sorted,
        }
    }

    /// Bytes held by the lookup structure.
    pub fn lookup_bytes(&self) -> i64 {
        match &self.table {
            Table::Dense(t) => 8 * t.numel() as i64,
            Table::Sorted { keys, sites } => 8 * (keys.numel() + sites.numel()) as i64,
        }
    }

    /// The site index of each query coordinate (`[M, 3]` int64, same device), -1 where the
    /// voxel is inactive or outside the grid; `[M]` int64.
    pub fn find(&self, coords: &Tensor) -> Result<Tensor> {
        check_coords_tensor("query coords", coords)?;
        let grid_t = Tensor::from_slice(&self.grid).f_to_device(coords.device())?;
        let inside = coords
            .f_ge(0)?
            .f_logical_and(&coords.f_lt_tensor(&grid_t)?)?
            .f_all_dims(Some([1_i64].as_slice()), false)?;
        self.find_keys(&flat_keys(coords, self.grid)?, &inside)
    }

    /// Site index for flat `keys` (any shape), -1 where `valid` is false or the voxel is
    /// inactive. Keys where `valid` is false may hold anything.
    pub(crate) fn find_keys(&self, keys: &Tensor, valid: &Tensor) -> Result<Tensor> {
        let volume = self.grid[0] * self.grid[1] * self.grid[2];
        let safe = keys.f_clamp(0, volume - 1)?;
        match &self.table {
            Table::Dense(table) => {
                let hit = table
                    .f_index_select(0, &safe.f_flatten(0, -1)?)?
                    .f_view_as(&safe)?;
                Ok(hit.f_where_scalarother(valid, -1)?)
            }
            Table::Sorted {
                keys: sorted,
                sites,
            } => {
                if self.n == 0 {
                    return Ok(safe.f_full_like(-1)?);
                }
                let flat = safe.f_flatten(0, -1)?.f_contiguous()?;
                let pos = flat
                    .f_searchsorted(sorted, false, false, "left", None::<&Tensor>)?
                    .f_clamp_max(self.n - 1)?;
                let found = sorted
                    .f_index_select(0, &pos)?
                    .f_eq_tensor(&flat)?
                    .f_view_as(&safe)?
                    .f_logical_and(valid)?;
                let hit = sites.f_index_select(0, &pos)?.f_view_as(&safe)?;
                Ok(hit.f_where_scalarother(&found, -1)?)
            }
        }
    }

    /// The rulebook of a submanifold conv with this `kernel` and `dilation` on these sites:
    /// built on the first request, then served from the cache (a shallow copy sharing the
    /// index tensors), so all layers on the same sites share it. See [`Rulebook::build`] for
    /// building one outside the cache.
    pub fn rulebook(&self, kernel: i64, dilation: i64) -> Result<Rulebook> {
        let mut cache = self.rulebooks.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(r) = cache
            .iter()
            .find(|r| r.kernel() == kernel && r.dilation() == dilation)
        {
            return Ok(r.shallow_clone());
        }
        let r = Rulebook::build(self, kernel, dilation)?;
        cache.push(r.shallow_clone());
        Ok(r)
    }

    /// Number of rulebooks in the cache.
    pub fn cached_rulebooks(&self) -> usize {
        self.rulebooks
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .len()
    }

    /// Scatters site features `[N, C]` into a dense zero-filled grid `[C, G0, G1, G2]`.
    pub fn to_dense(&self, features: &Tensor) -> Result<Tensor> {
        let c = self.check_features("features", features)?;
        let volume = self.grid[0] * self.grid[1] * self.grid[2];
        let dense = Tensor::f_zeros([volume, c], (features.kind(), features.device()))?
            .f_index_copy(0, &self.keys, features)?;
        Ok(dense
            .f_transpose(0, 1)?
            .f_reshape([c, self.grid[0], self.grid[1], self.grid[2]])?)
    }

    /// Reads a dense grid `[C, G0, G1, G2]` at the sites: `[N, C]`.
    pub fn from_dense(&self, dense: &Tensor) -> Result<Tensor> {
        let size = dense.size();
        if size.len() != 4 || size[1..] != self.grid {
            return Err(shape_error(
                "dense",
                format!(
                    "[C, {}, {}, {}] (the sites' grid)",
                    self.grid[0], self.grid[1], self.grid[2]
                ),
                size,
            ));
        }
        Ok(dense
            .f_reshape([size[0], -1])?
            .f_index_select(1, &self.keys)?
            .f_transpose(0, 1)?
            .f_contiguous()?)
    }

    /// Checks that `features` is `[N, C]` floating point on the sites' device; returns C.
    pub(crate) fn check_features(&self, name: &str, features: &Tensor) -> Result<i64> {
        check_site_features(name, features, self.n, self.device())
    }
}

/// Checks `[rows, C]` floating-point features on `device`; returns C.
pub(crate) fn check_site_features(
    name: &str,
    features: &Tensor,
    rows: i64,
    device: Device,
) -> Result<i64> {
    let size = features.size();
    if size.len() != 2 || size[0] != rows {
        return Err(shape_error(
            name,
            format!("[{rows}, C] (one row per site)"),
            size,
        ));
    }
    if !features.is_floating_point() {
        return Err(input_error(
            name,
            format!(
                "features must be floating point, found {:?}",
                features.kind()
            ),
        ));
    }
    if features.device() != device {
        return Err(input_error(
            name,
            format!(
                "features are on {:?} but the sites are on {device:?}",
                features.device()
            ),
        ));
    }
    Ok(size[1])
}

/// Index of the first `true` of a 1-D bool tensor (one host synchronisation), if any.
fn first_true(mask: &Tensor) -> Result<Option<i64>> {
    if mask.numel() == 0 || mask.f_any()?.f_int64_value(&[])? == 0 {
        return Ok(None);
    }
    Ok(Some(
        mask.f_to_kind(Kind::Uint8)?
            .f_argmax(0, false)?
            .f_int64_value(&[])?,
    ))
}

fn row(coords: &Tensor, i: i64) -> Result<[i64; 3]> {
    Ok([
        coords.f_int64_value(&[i, 0])?,
        coords.f_int64_value(&[i, 1])?,
        coords.f_int64_value(&[i, 2])?,
    ])
}
