//! The rulebook of a submanifold convolution: for each of the `k^3` kernel offsets, the
//! pairs (input site, output site) such that output site `p` reads input site
//! `p + (offset - k/2) * d`, both active.
//!
//! Offsets are numbered as the weight's kernel axes: offset `(i, j, l)` (i over coordinate
//! column 0, j over column 1, l over column 2) has index `(i * k + j) * k + l`, displacement
//! `((i - k/2) * d, (j - k/2) * d, (l - k/2) * d)`. The centre offset `k^3 / 2` pairs every
//! site with itself and is stored as "identity" (no index tensors).
//!
//! Building: the shifted coordinates are formed per axis (`k` rows per axis), combined into
//! flat keys one slice of the first kernel axis at a time (`k^2 * N` keys in flight) and
//! looked up in the [`Sites`] table. Only the offsets before the centre are looked up: the
//! pairs of offset `k^3 - 1 - o` are those of `o` with input and output swapped (if `p` reads
//! `q` at displacement `t`, `q` reads `p` at `-t`), so the two share their index tensors.
//! Each slice synchronises once with the host (the pair counts are needed to split it).
//! Within an offset the pairs of the first half are ordered by output site, those of the
//! mirrored half by input site; every output site occurs at most once per offset.
//!
//! Memory: `8 * P` bytes of int64 indices for `P` non-centre pairs (a mirrored offset costs
//! nothing extra).
//!
//! Sharing: build once per frame per (kernel, dilation) and pass the same rulebook to every
//! layer on those sites, either through the cache of [`Sites::rulebook`] or by holding the
//! result of [`Rulebook::build`].

use tch::{Device, Kind, Tensor};

use super::sites::Sites;
use crate::error::{Result, input_error};

/// Largest kernel size accepted (31: 29,791 offsets).
pub const MAX_KERNEL: i64 = 31;

/// Largest dilation accepted (2^16, far above any grid size in use).
pub const MAX_DILATION: i64 = 1 << 16;

/// The (input, output) site pairs of every kernel offset (see the module documentation).
#[derive(Debug)]
pub struct Rulebook {
    kernel: i64,
    dilation: i64,
    n_sites: i64,
    grid: [i64; 3],
    device: Device,
    /// Per offset: `None` for the centre (identity), else `(input, output)` `[P_o]` int64.
    pairs: Vec<Option<(Tensor, Tensor)>>,
    /// Per offset: number of pairs (N for the centre).
    counts: Vec<i64>,
}

impl Rulebook {
    /// Builds the rulebook of a submanifold conv with an odd `kernel` (1..=[`MAX_KERNEL`]) and
    /// `dilation` (1..=[`MAX_DILATION`]) on `sites`, without using or filling the sites' cache.
    pub fn build(sites: &Sites, kernel: i64, dilation: i64) -> Result<Rulebook> {
        if !(1..=MAX_KERNEL).contains(&kernel) || kernel % 2 == 0 {
            return Err(input_error(
                "kernel",
                format!(
                    "a submanifold conv needs an odd kernel size in 1..={MAX_KERNEL}, found {kernel}"
                ),
            ));
        }
        if !(1..=MAX_DILATION).contains(&dilation) {
            return Err(input_error(
                "dilation",
                format!("dilation must be in 1..={MAX_DILATION}, found {dilation}"),
            ));
        }
        let k = kernel;
        let k2 = k * k;
        let k3 = k2 * k;
        let centre = k3 / 2;
        let r = k / 2;
        let n = sites.len();
        let grid = sites.grid();
        let device = sites.device();
        let mut pairs: Vec<Option<(Tensor, Tensor)>> = (0..k3).map(|_| None).collect();
        let mut counts = vec![0_i64; k3 as usize];
        counts[centre as usize] = n;
        if k > 1 && n == 0 {
            let empty = Tensor::f_zeros([0], (Kind::Int64, device))?;
            for (o, p) in pairs.iter_mut().enumerate() {
                if o as i64 != centre {
                    *p = Some((empty.shallow_clone(), empty.shallow_clone()));
                }
            }
        }
        if k > 1 && n > 0 {
            let coords = sites.coords();
            // Per axis a: shifted coordinate [k, N] and whether it is inside the grid.
            let steps = Tensor::f_arange(k, (Kind::Int64, device))?
                .f_sub_scalar(r)?
                .f_mul_scalar(dilation)?
                .f_unsqueeze(1)?;
            let mut shifted = Vec::with_capacity(3);
            let mut inside = Vec::with_capacity(3);
            for (a, &g) in grid.iter().enumerate() {
                let s = coords
                    .f_select(1, a as i64)?
                    .f_unsqueeze(0)?
                    .f_add(&steps)?;
                inside.push(s.f_ge(0)?.f_logical_and(&s.f_lt(g)?)?);
                shifted.push(s);
            }
            let s1 = shifted[1].f_view([k, 1, n])?;
            let s2 = shifted[2].f_view([1, k, n])?;
            let in12 = inside[1]
                .f_view([k, 1, n])?
                .f_logical_and(&inside[2].f_view([1, k, n])?)?;
            for i in 0..=r {
                // Offsets of this slice that are looked up: all before the centre.
                let rows = (centre - i * k2).min(k2);
                let s0 = shifted[0].f_select(0, i)?.f_view([1, 1, n])?;
                let keys = s0
                    .f_mul_scalar(grid[1])?
                    .f_add(&s1)?
                    .f_mul_scalar(grid[2])?
                    .f_add(&s2)?
                    .f_reshape([k2, n])?
                    .f_narrow(0, 0, rows)?;
                let valid = inside[0]
                    .f_select(0, i)?
                    .f_view([1, 1, n])?
                    .f_logical_and(&in12)?
                    .f_reshape([k2, n])?
                    .f_narrow(0, 0, rows)?;
                let hit = sites.find_keys(&keys, &valid)?;
                let mask = hit.f_ge(0)?;
                let slice_counts =
                    Vec::<i64>::try_from(&mask.f_sum_dim_intlist(1, false, Kind::Int64)?)?;
                let output = mask.f_nonzero()?.f_select(1, 1)?.f_contiguous()?;
                let input = hit.f_masked_select(&mask)?;
                let mut start = 0;
                for (t, &c) in slice_counts.iter().enumerate() {
                    let o = i * k2 + t as i64;
                    let inp = input.f_narrow(0, start, c)?;
                    let out = output.f_narrow(0, start, c)?;
                    start += c;
                    let mirror = k3 - 1 - o;
                    counts[o as usize] = c;
                    counts[mirror as usize] = c;
                    pairs[mirror as usize] = Some((out.shallow_clone(), inp.shallow_clone()));
                    pairs[o as usize] = Some((inp, out));
                }
            }
        }
        Ok(Rulebook {
            kernel,
            dilation,
            n_sites: n,
            grid,
            device,
            pairs,
            counts,
        })
    }

    /// A copy sharing the index tensors.
    pub fn shallow_clone(&self) -> Rulebook {
        Rulebook {
            kernel: self.kernel,
            dilation: self.dilation,
            n_sites: self.n_sites,
            grid: self.grid,
            device: self.device,
            pairs: self
                .pairs
                .iter()
                .map(|p| {
                    p.as_ref()
                        .map(|(a, b)| (a.shallow_clone(), b.shallow_clone()))
                })
                .collect(),
            counts: self.counts.clone(),
        }
    }

    /// The kernel size k.
    pub fn kernel(&self) -> i64 {
        self.kernel
    }

    /// The dilation d.
    pub fn dilation(&self) -> i64 {
        self.dilation
    }

    /// Number of sites the rulebook was built on (rows of the features it accepts).
    pub fn n_sites(&self) -> i64 {
        self.n_sites
    }

    /// The grid of those sites.
    pub fn grid(&self) -> [i64; 3] {
        self.grid
    }

    /// The device of the index tensors.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Number of kernel offsets, `k^3`.
    pub fn n_offsets(&self) -> i64 {
        self.kernel * self.kernel * self.kernel
    }

    /// Index of the centre offset (identity pairs), `k^3 / 2`.
    pub fn centre(&self) -> i64 {
        self.n_offsets() / 2
    }

    /// The displacement of offset `o` (index `(i * k + j) * k + l`):
    /// `((i - k/2) * d, (j - k/2) * d, (l - k/2) * d)`; `None` when `o` is out of range.
    pub fn displacement(&self, o: i64) -> Option<[i64; 3]> {
        let k = self.kernel;
        if !(0..self.n_offsets()).contains(&o) {
            return None;
        }
        let r = k / 2;
        let d = self.dilation;
        Some([
            (o / (k * k) - r) * d,
            ((o / k) % k - r) * d,
            (o % k - r) * d,
        ])
    }

    /// The `(input site, output site)` index tensors (`[P_o]` int64 each) of offset `o`;
    /// `None` for the centre offset (every site pairs with itself) or `o` out of range.
    pub fn pairs(&self, o: i64) -> Option<(&Tensor, &Tensor)> {
        self.pairs
            .get(usize::try_from(o).ok()?)?
            .as_ref()
            .map(|(a, b)| (a, b))
    }

    /// Number of pairs of offset `o` (N for the centre; 0 when out of range).
    pub fn pair_count(&self, o: i64) -> i64 {
        usize::try_from(o)
            .ok()
            .and_then(|o| self.counts.get(o).copied())
            .unwrap_or(0)
    }

    /// Pairs over all offsets, the centre's N included (= the conv's multiply-adds / (C_in C_out)).
    pub fn total_pairs(&self) -> i64 {
        self.counts.iter().sum()
    }

    /// Bytes of the index tensors (mirrored offsets share storage and are counted once).
    pub fn index_bytes(&self) -> i64 {
        let centre = self.centre();
        8 * (self.total_pairs() - self.pair_count(centre))
    }
}
