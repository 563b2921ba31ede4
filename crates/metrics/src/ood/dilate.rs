//! Cube (Chebyshev) dilation of the OOD seeds of one frame, for all radii at once.
//!
//! For each voxel it finds the smallest radius r (of the ascending list) such that some seed
//! lies within max(|dx|, |dy|, |dz|) <= r, i.e. the voxel is in the seeds dilated by the
//! (2r+1)^3 cube. Dilation never crosses frames or the grid border.
//!
//! The cube is separable: dilate along z, then y, then x. Each 1-D dilation is a forward and
//! a backward sweep of "distance to the nearest set element along this axis" (capped at 255),
//! thresholded at r by the next pass, so each radius costs O(N) and the z distances are shared
//! by all radii. Work is limited to the seeds' bounding box grown by the largest radius, which
//! for inserted anomalies is a small part of the grid; rows of the y and x passes are swept as
//! contiguous vectors and split over rayon tasks.

use rayon::prelude::*;

/// "No set element within 254 voxels" (distances saturate here).
const FAR: u8 = u8::MAX;
/// Columns per task of the x pass.
const X_PASS_COLUMNS: usize = 2048;

/// Reusable buffers (one frame's bounding box each).
#[derive(Debug, Default)]
pub(crate) struct DilateScratch {
    dz: Vec<u8>,
    dy: Vec<u8>,
    dx: Vec<u8>,
}

/// Bounding box, inclusive corners.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Bbox {
    lo: [usize; 3],
    hi: [usize; 3],
}

impl Bbox {
    fn union(a: Option<Bbox>, b: Option<Bbox>) -> Option<Bbox> {
        match (a, b) {
            (Some(a), Some(b)) => Some(Bbox {
                lo: [
                    a.lo[0].min(b.lo[0]),
                    a.lo[1].min(b.lo[1]),
                    a.lo[2].min(b.lo[2]),
                ],
                hi: [
                    a.hi[0].max(b.hi[0]),
                    a.hi[1].max(b.hi[1]),
                    a.hi[2].max(b.hi[2]),
                ],
            }),
            (a, None) => a,
            (None, b) => b,
        }
    }
}

/// Fills `cover` (resized to N) with, per voxel, the index into `radii` (ascending) of the
/// smallest radius whose cube around a seed (`gt == seed_id`) contains the voxel, or
/// `radii.len()` when none does.
pub(crate) fn min_cover(
    gt: &[u8],
    seed_id: u8,
    dims: [usize; 3],
    radii: &[u32],
    cover: &mut Vec<u8>,
    scratch: &mut DilateScratch,
) {
    let [nx, ny, nz] = dims;
    let n_radii = radii.len() as u8;
    cover.clear();
    cover.resize(gt.len(), n_radii);
    let Some(&r_max) = radii.last() else { return };
    if gt.is_empty() {
        return;
    }
    let slab = ny * nz;
    let bbox = gt
        .par_chunks(slab)
        .enumerate()
        .map(|(x, s)| {
            s.iter().position(|&v| v == seed_id)?;
            let mut b = Bbox {
                lo: [x, usize::MAX, usize::MAX],
                hi: [x, 0, 0],
            };
            for (y, row) in s.chunks(nz).enumerate() {
                if let (Some(z0), Some(z1)) = (
                    row.iter().position(|&v| v == seed_id),
                    row.iter().rposition(|&v| v == seed_id),
                ) {
                    b.lo[1] = b.lo[1].min(y);
                    b.hi[1] = b.hi[1].max(y);
                    b.lo[2] = b.lo[2].min(z0);
                    b.hi[2] = b.hi[2].max(z1);
                }
            }
            Some(b)
        })
        .reduce(|| None, Bbox::union);
    let Some(seeds) = bbox else { return };

    // Grow by the largest radius, clipped to the grid: nothing outside can be covered.
    let r = r_max as usize;
    let lo = [
        seeds.lo[0].saturating_sub(r),
        seeds.lo[1].saturating_sub(r),
        seeds.lo[2].saturating_sub(r),
    ];
    let hi = [
        (seeds.hi[0] + r).min(nx - 1),
        (seeds.hi[1] + r).min(ny - 1),
        (seeds.hi[2] + r).min(nz - 1),
    ];
    let b = [hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1];
    let box_slab = b[1] * b[2];
    let box_len = b[0] * box_slab;
    let DilateScratch { dz, dy, dx } = scratch;
    for buf in [&mut *dz, &mut *dy, &mut *dx] {
        buf.clear();
        buf.resize(box_len, FAR);
    }

    // z pass, shared by all radii: distance along z to the nearest seed of the same line.
    dz.par_chunks_mut(box_slab)
        .enumerate()
        .for_each(|(bx, out_slab)| {
            let x = lo[0] + bx;
            for (by, out_line) in out_slab.chunks_mut(b[2]).enumerate() {
                let start = (x * ny + lo[1] + by) * nz + lo[2];
                sweep_line_eq(&gt[start..start + b[2]], out_line, seed_id);
            }
        });

    for (i, &r) in radii.iter().enumerate() {
        let thr = r as u8;
        // y pass per x slab: rows are z vectors.
        dy.par_chunks_mut(box_slab)
            .zip(dz.par_chunks(box_slab))
            .for_each(|(out_slab, in_slab)| {
                let inp: Vec<&[u8]> = in_slab.chunks(b[2]).collect();
                let mut out: Vec<&mut [u8]> = out_slab.chunks_mut(b[2]).collect();
                sweep_rows(&inp, &mut out, thr);
            });
        // x pass: rows are whole (y, z) slabs, split by columns over tasks.
        let n_tasks = box_slab.div_ceil(X_PASS_COLUMNS);
        let mut tasks: Vec<Vec<&mut [u8]>> =
            (0..n_tasks).map(|_| Vec::with_capacity(b[0])).collect();
        for row in dx.chunks_mut(box_slab) {
            let mut rest = row;
            for t in tasks.iter_mut() {
                let take = X_PASS_COLUMNS.min(rest.len());
                let (head, tail) = std::mem::take(&mut rest).split_at_mut(take);
                t.push(head);
                rest = tail;
            }
        }
        let dy_ref: &[u8] = dy;
        tasks.into_par_iter().enumerate().for_each(|(j, mut out)| {
            let c0 = j * X_PASS_COLUMNS;
            let c1 = (c0 + X_PASS_COLUMNS).min(box_slab);
            let inp: Vec<&[u8]> = (0..b[0])
                .map(|bx| &dy_ref[bx * box_slab + c0..bx * box_slab + c1])
                .collect();
            sweep_rows(&inp, &mut out, thr);
        });
        // Record radius i where nothing smaller covered the voxel.
        let idx = i as u8;
        let dx_ref: &[u8] = dx;
        cover[lo[0] * slab..(hi[0] + 1) * slab]
            .par_chunks_mut(slab)
            .enumerate()
            .for_each(|(bx, cover_slab)| {
                let d_slab = &dx_ref[bx * box_slab..(bx + 1) * box_slab];
                for (by, d_line) in d_slab.chunks(b[2]).enumerate() {
                    let start = (lo[1] + by) * nz + lo[2];
                    for (c, &d) in cover_slab[start..start + b[2]].iter_mut().zip(d_line) {
                        if d <= thr && *c == n_radii {
                            *c = idx;
                        }
                    }
                }
            });
    }
}

/// 1-D distance (capped at [`FAR`]) from each element of a contiguous line to the nearest
/// element equal to `id`.
fn sweep_line_eq(inp: &[u8], out: &mut [u8], id: u8) {
    let mut run = FAR;
    for (o, &v) in out.iter_mut().zip(inp) {
        run = if v == id { 0 } else { run.saturating_add(1) };
        *o = run;
    }
    run = FAR;
    for (o, &v) in out.iter_mut().zip(inp).rev() {
        run = if v == id { 0 } else { run.saturating_add(1) };
        *o = (*o).min(run);
    }
}

/// Rows l = 0..L of equal width: out[l][c] = min |l - l'| over rows l' with inp[l'][c] <= thr
/// (capped at [`FAR`]). Sweeps whole rows so the inner loop is a contiguous vector.
fn sweep_rows(inp: &[&[u8]], out: &mut [&mut [u8]], thr: u8) {
    let width = out.first().map_or(0, |r| r.len());
    let mut run = vec![FAR; width];
    for (i_row, o_row) in inp.iter().zip(out.iter_mut()) {
        for ((r, &v), o) in run.iter_mut().zip(i_row.iter()).zip(o_row.iter_mut()) {
            *r = if v <= thr { 0 } else { r.saturating_add(1) };
            *o = *r;
        }
    }
    run.fill(FAR);
    for (i_row, o_row) in inp.iter().zip(out.iter_mut()).rev() {
        for ((r, &v), o) in run.iter_mut().zip(i_row.iter()).zip(o_row.iter_mut()) {
            *r = if v <= thr { 0 } else { r.saturating_add(1) };
            *o = (*o).min(*r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: for each voxel, the Chebyshev distance to the nearest seed, then the
    /// first radius >= it.
    fn naive(gt: &[u8], seed: u8, dims: [usize; 3], radii: &[u32]) -> Vec<u8> {
        let [nx, ny, nz] = dims;
        let seeds: Vec<[i64; 3]> = (0..gt.len())
            .filter(|&i| gt[i] == seed)
            .map(|i| {
                [
                    (i / (ny * nz)) as i64,
                    ((i / nz) % ny) as i64,
                    (i % nz) as i64,
                ]
            })
            .collect();
        (0..nx * ny * nz)
            .map(|i| {
                let p = [
                    (i / (ny * nz)) as i64,
                    ((i / nz) % ny) as i64,
                    (i % nz) as i64,
                ];
                let d = seeds
                    .iter()
                    .map(|s| (0..3).map(|a| (s[a] - p[a]).abs()).max().unwrap_or(0))
                    .min();
                match d {
                    Some(d) => radii
                        .iter()
                        .position(|&r| d <= r as i64)
                        .unwrap_or(radii.len()) as u8,
                    None => radii.len() as u8,
                }
            })
            .collect()
    }

    fn lcg(state: &mut u64) -> u64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *state >> 33
    }

    #[test]
    fn matches_brute_force_on_odd_grids() {
        let mut s = 7u64;
        for (dims, radii, density) in [
            ([7usize, 5, 3], vec![0u32, 1, 2], 40u64),
            ([13, 11, 9], vec![1, 2, 4], 200),
            ([9, 1, 17], vec![3], 30),
            ([1, 1, 1], vec![1, 5], 2),
            ([20, 6, 5], vec![2, 5, 6], 500),
        ] {
            for _ in 0..5 {
                let n = dims.iter().product();
                let gt: Vec<u8> = (0..n)
                    .map(|_| {
                        if lcg(&mut s).is_multiple_of(density) {
                            20
                        } else {
                            0
                        }
                    })
                    .collect();
                let mut cover = Vec::new();
                min_cover(
                    &gt,
                    20,
                    dims,
                    &radii,
                    &mut cover,
                    &mut DilateScratch::default(),
                );
                assert_eq!(
                    cover,
                    naive(&gt, 20, dims, &radii),
                    "dims {dims:?} radii {radii:?}"
                );
            }
        }
    }

    #[test]
    fn seeds_at_corners_and_none() {
        let dims = [6, 4, 5];
        let n = 6 * 4 * 5;
        let mut gt = vec![0u8; n];
        gt[0] = 20;
        gt[n - 1] = 20;
        let mut cover = Vec::new();
        min_cover(
            &gt,
            20,
            dims,
            &[1, 2],
            &mut cover,
            &mut DilateScratch::default(),
        );
        assert_eq!(cover, naive(&gt, 20, dims, &[1, 2]));
        let none = vec![0u8; n];
        min_cover(
            &none,
            20,
            dims,
            &[1, 2],
            &mut cover,
            &mut DilateScratch::default(),
        );
        assert!(cover.iter().all(|&c| c == 2));
    }
}
