//! Submanifold sparse 3-D convolution over active sites, written in tch (no spconv): the
//! building blocks of the released ProOOD-SGN's depth branch and SGB module
//! (`docs/released-sgn.md`, sec. 1 "Details per block" and sec. 3 items 4-6).
//!
//! A sparse tensor here is a set of active [`Sites`] (integer coordinates `[N, 3]` on a grid)
//! plus a feature matrix `[N, C]` whose row `n` belongs to site `n`. Nothing is ever densified
//! on the hot path.
//!
//! | piece | what |
//! |---|---|
//! | [`Sites`] | coordinates, grid, validation (range, duplicates), coordinate -> site lookup, dense <-> site helpers, the rulebook cache |
//! | [`Rulebook`] | per kernel offset, the (input site, output site) pairs of a submanifold conv with kernel `k` and dilation `d` |
//! | [`SubMConv3d`], [`subm_conv3d`] | the convolution (gather-GEMM-scatter), weights `[C_out, k, k, k, C_in]` as in spconv >= 2.2 checkpoints |
//! | [`OneByOne`] | which matrix a 1x1x1 conv applies: the released `W.reshape(C_in, C_out)` or the usual `W^T` |
//! | [`Cells`] | sites grouped into cells `floor(coord / s)`: deterministic scatter mean / max, gather back, the cells as new sites (SGB's down-sampling, SGFE's multi-scale means) |
//! | [`site_batch_norm`] | BatchNorm1d over site features with PyTorch's initialisation |
//!
//! # Conventions
//!
//! * **Axis order is the caller's.** The three coordinate columns are the kernel's three
//!   spatial axes in the same order: weight axis 1 runs over coordinate column 0, axis 2 over
//!   column 1, axis 3 over column 2. The released point stage passes (x, y, z); SGB passes
//!   (z, y, x) (it flips the coordinates first), so its weights are `[C_out, kz, ky, kx, C_in]`.
//! * **Semantics** (cross-correlation, submanifold): the output exists only at the input
//!   sites, and output site `p` is `bias + sum_o W[:, o, :] @ f(p + (o - k/2) * d)` over the
//!   `k^3` offsets `o = (i, j, l)`, inactive or out-of-grid neighbours reading zero. That is a
//!   dense `conv3d` with padding `d * (k/2)` and dilation `d` over the zero-filled dense grid,
//!   read at the active sites (the tests check exactly this).
//! * **The 1x1x1 quirk**: the released code applies a 1x1x1 sparse conv as
//!   `features @ W.reshape(C_in, C_out)`, which is *not* `features @ W[:, 0, 0, 0, :]^T`
//!   unless the matrix is symmetric. Every [`SubMConv3d`] states which one it wants
//!   ([`OneByOne::AsReleased`] or [`OneByOne::Standard`]); kernels > 1 are unaffected.
//! * **Devices**: everything runs with tch ops on the device of the coordinates (CPU or
//!   CUDA). Host synchronisation happens only where a size must be known on the host:
//!   validating coordinates at [`Sites::new`] (one scalar), building a rulebook (the pair
//!   count of each offset, one sync per kernel slice), and [`Cells::new`] (the number of
//!   cells). [`SubMConv3d::forward`] itself issues no host transfer.
//! * **Determinism**: within one kernel offset every output site receives at most one pair,
//!   so the scatter (`index_add_`) never adds twice into one row and the convolution is
//!   deterministic on CUDA too (offsets are accumulated one after the other, in order).
//!   Cell means and maxima use a sorted segment reduction, not atomics.

mod conv;
mod pool;
mod rulebook;
mod sites;

pub use conv::{OneByOne, SubMConv3d, SubMConvConfig, site_batch_norm, subm_conv3d};
pub use pool::Cells;
pub use rulebook::{MAX_DILATION, MAX_KERNEL, Rulebook};
pub use sites::{DENSE_LOOKUP_MAX_VOXELS, Lookup, Sites};
