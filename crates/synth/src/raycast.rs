//! Voxel traversal along a ray (Amanatides & Woo's DDA): visits, in order, every cell of a
//! regular grid that the ray o + t d (t in [0, t_max]) passes through, with the entry and
//! exit parameters and the axis of the face it entered by. Used for the camera images, the
//! depth maps, the visibility masks and the simulated LiDAR.

/// A regular grid: `dims` cells of edge `voxel` from corner `origin`, C order (z fastest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geom {
    /// Cells along x, y, z.
    pub dims: [usize; 3],
    /// The corner of cell (0, 0, 0).
    pub origin: [f32; 3],
    /// Cell edge length.
    pub voxel: f32,
}

impl Geom {
    /// Flat index of a cell.
    #[inline]
    pub fn index(&self, c: [usize; 3]) -> usize {
        (c[0] * self.dims[1] + c[1]) * self.dims[2] + c[2]
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// True when the grid has no cell.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cell containing a point, if inside.
    #[inline]
    pub fn cell_of(&self, p: [f32; 3]) -> Option<[usize; 3]> {
        let mut c = [0usize; 3];
        for a in 0..3 {
            let f = (p[a] - self.origin[a]) / self.voxel;
            if !(f >= 0.0 && f < self.dims[a] as f32) {
                return None;
            }
            c[a] = f as usize;
        }
        Some(c)
    }
}

/// One cell visited by a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The cell.
    pub cell: [usize; 3],
    /// Its flat index.
    pub index: usize,
    /// Ray parameter where the ray enters the cell.
    pub t0: f32,
    /// Ray parameter where it leaves the cell (or `t_max`).
    pub t1: f32,
    /// Axis (0, 1, 2) of the face it entered through; 3 when the ray starts in the cell.
    pub axis: u8,
}

/// Visits the cells along `o + t d` for t in [0, t_max] in order, calling `visit` on each
/// until it returns true; returns that step, or `None` if the ray leaves the grid (or
/// reaches t_max) first.
#[inline]
pub fn walk<F: FnMut(&Step) -> bool>(
    g: &Geom,
    o: [f32; 3],
    d: [f32; 3],
    t_max: f32,
    visit: F,
) -> Option<Step> {
    walk_cells(g.dims, g.origin, [g.voxel; 3], o, d, t_max, visit)
}

/// [`walk`] over a grid of box-shaped cells of edge lengths `size`.
#[inline]
pub fn walk_cells<F: FnMut(&Step) -> bool>(
    dims: [usize; 3],
    origin: [f32; 3],
    size: [f32; 3],
    o: [f32; 3],
    d: [f32; 3],
    t_max: f32,
    mut visit: F,
) -> Option<Step> {
    if dims.contains(&0) {
        return None;
    }
    // Grid units: cell k spans [k, k + 1) along each axis; q is the direction in them and
    // inv its reciprocal (one division per axis for the whole walk).
    let p = [
        (o[0] - origin[0]) / size[0],
        (o[1] - origin[1]) / size[1],
        (o[2] - origin[2]) / size[2],
    ];
    let q = [d[0] / size[0], d[1] / size[1], d[2] / size[2]];
    let n = [dims[0] as f32, dims[1] as f32, dims[2] as f32];
    let mut inv = [0f32; 3];
    let mut t_enter = 0.0f32;
    let mut t_exit = t_max;
    let mut enter_axis = 3u8;
    for a in 0..3 {
        if q[a] == 0.0 {
            if p[a] < 0.0 || p[a] >= n[a] {
                return None;
            }
            continue;
        }
        inv[a] = 1.0 / q[a];
        let (mut ta, mut tb) = ((0.0 - p[a]) * inv[a], (n[a] - p[a]) * inv[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        if ta > t_enter {
            t_enter = ta;
            enter_axis = a as u8;
        }
        if tb < t_exit {
            t_exit = tb;
        }
    }
    if t_enter >= t_exit {
        return None;
    }
    let mut c = [0i32; 3];
    let mut step = [0i32; 3];
    let mut t_next = [f32::INFINITY; 3];
    let mut t_delta = [f32::INFINITY; 3];
    for a in 0..3 {
        let x = p[a] + q[a] * t_enter;
        let mut ci = crate::noise::ifloor(x).clamp(0, dims[a] as i32 - 1);
        if a as u8 == enter_axis {
            ci = if q[a] > 0.0 { 0 } else { dims[a] as i32 - 1 };
        }
        c[a] = ci;
        if q[a] > 0.0 {
            step[a] = 1;
            t_next[a] = (ci as f32 + 1.0 - p[a]) * inv[a];
            t_delta[a] = inv[a];
        } else if q[a] < 0.0 {
            step[a] = -1;
            t_next[a] = (ci as f32 - p[a]) * inv[a];
            t_delta[a] = -inv[a];
        }
    }
    let g = Geom {
        dims,
        origin,
        voxel: 1.0,
    };
    let (dy, dz) = (g.dims[1], g.dims[2]);
    let mut t = t_enter;
    let mut axis = enter_axis;
    loop {
        let a = if t_next[0] < t_next[1] {
            if t_next[0] < t_next[2] { 0 } else { 2 }
        } else if t_next[1] < t_next[2] {
            1
        } else {
            2
        };
        let tn = t_next[a];
        let cell = [c[0] as usize, c[1] as usize, c[2] as usize];
        let s = Step {
            cell,
            index: (cell[0] * dy + cell[1]) * dz + cell[2],
            t0: t,
            t1: tn.min(t_exit),
            axis,
        };
        if visit(&s) {
            return Some(s);
        }
        if tn >= t_exit {
            return None;
        }
        c[a] += step[a];
        if c[a] < 0 || c[a] >= g.dims[a] as i32 {
            return None;
        }
        t = tn;
        t_next[a] += t_delta[a];
        axis = a as u8;
    }
}

/// Cells per block of the occupancy pyramid (x, y, z): 1.6 x 1.6 x 0.4 m at 0.2 m, flat so
/// that rays grazing the ground step finely only in the layers next to it.
pub const BLOCK: [usize; 3] = [8, 8, 2];

/// Blocks per super-block of the pyramid's top level (6.4 x 6.4 x 1.6 m at 0.2 m).
pub const SUPER: [usize; 3] = [4, 4, 4];

/// A two-level occupancy pyramid over blocks of [`BLOCK`] cells and super-blocks of
/// [`SUPER`] blocks, for skipping empty space.
#[derive(Debug, Clone)]
pub struct Blocks {
    /// Blocks along x, y, z.
    pub dims: [usize; 3],
    /// True where a block holds an occupied cell.
    pub occupied: Vec<bool>,
    /// Super-blocks along x, y, z.
    pub super_dims: [usize; 3],
    /// True where a super-block holds an occupied block.
    pub super_occupied: Vec<bool>,
}

impl Blocks {
    /// The blocks of a grid whose cell `i` is occupied when `occ(i)`.
    pub fn build(g: &Geom, occ: impl Fn(usize) -> bool + Sync) -> Blocks {
        use rayon::prelude::*;
        let dims = [
            g.dims[0].div_ceil(BLOCK[0]),
            g.dims[1].div_ceil(BLOCK[1]),
            g.dims[2].div_ceil(BLOCK[2]),
        ];
        let mut occupied = vec![false; dims[0] * dims[1] * dims[2]];
        occupied
            .par_chunks_mut(dims[1] * dims[2])
            .enumerate()
            .for_each(|(bx, out)| {
                for x in bx * BLOCK[0]..((bx + 1) * BLOCK[0]).min(g.dims[0]) {
                    for y in 0..g.dims[1] {
                        let by = y / BLOCK[1];
                        for z in 0..g.dims[2] {
                            if occ(g.index([x, y, z])) {
                                out[by * dims[2] + z / BLOCK[2]] = true;
                            }
                        }
                    }
                }
            });
        let super_dims = [
            dims[0].div_ceil(SUPER[0]),
            dims[1].div_ceil(SUPER[1]),
            dims[2].div_ceil(SUPER[2]),
        ];
        let mut super_occupied = vec![false; super_dims[0] * super_dims[1] * super_dims[2]];
        for bx in 0..dims[0] {
            for by in 0..dims[1] {
                for bz in 0..dims[2] {
                    if occupied[(bx * dims[1] + by) * dims[2] + bz] {
                        super_occupied[((bx / SUPER[0]) * super_dims[1] + by / SUPER[1])
                            * super_dims[2]
                            + bz / SUPER[2]] = true;
                    }
                }
            }
        }
        Blocks {
            dims,
            occupied,
            super_dims,
            super_occupied,
        }
    }
}

/// The first cell along `o + t d` (t in [0, t_max]) for which `occ(index)` holds, skipping
/// empty blocks; the same answer as [`walk`] with `occ` as the visitor, faster.
#[inline]
pub fn first_hit(
    g: &Geom,
    blocks: &Blocks,
    o: [f32; 3],
    d: [f32; 3],
    t_max: f32,
    occ: impl Fn(usize) -> bool,
) -> Option<Step> {
    let size = [
        g.voxel * BLOCK[0] as f32,
        g.voxel * BLOCK[1] as f32,
        g.voxel * BLOCK[2] as f32,
    ];
    let super_size = [
        size[0] * SUPER[0] as f32,
        size[1] * SUPER[1] as f32,
        size[2] * SUPER[2] as f32,
    ];
    let mut found = None;
    walk_cells(blocks.super_dims, g.origin, super_size, o, d, t_max, |sb| {
        if !blocks.super_occupied[sb.index] {
            return false;
        }
        let b0 = [
            sb.cell[0] * SUPER[0],
            sb.cell[1] * SUPER[1],
            sb.cell[2] * SUPER[2],
        ];
        let bsub = [
            SUPER[0].min(blocks.dims[0] - b0[0]),
            SUPER[1].min(blocks.dims[1] - b0[1]),
            SUPER[2].min(blocks.dims[2] - b0[2]),
        ];
        let borigin = [
            g.origin[0] + b0[0] as f32 * size[0],
            g.origin[1] + b0[1] as f32 * size[1],
            g.origin[2] + b0[2] as f32 * size[2],
        ];
        walk_cells(bsub, borigin, size, o, d, t_max, |lb| {
            let bc = [b0[0] + lb.cell[0], b0[1] + lb.cell[1], b0[2] + lb.cell[2]];
            let bi = (bc[0] * blocks.dims[1] + bc[1]) * blocks.dims[2] + bc[2];
            block_hit(g, blocks, bc, bi, o, d, t_max, &occ, &mut found)
        })
        .is_some()
    });
    found
}

/// The fine walk of [`first_hit`] inside block `bc` (flat index `bi`); records a hit in
/// `found` and returns whether there was one.
#[inline]
#[allow(clippy::too_many_arguments)]
fn block_hit(
    g: &Geom,
    blocks: &Blocks,
    bc: [usize; 3],
    bi: usize,
    o: [f32; 3],
    d: [f32; 3],
    t_max: f32,
    occ: &impl Fn(usize) -> bool,
    found: &mut Option<Step>,
) -> bool {
    if !blocks.occupied[bi] {
        return false;
    }
    let c0 = [bc[0] * BLOCK[0], bc[1] * BLOCK[1], bc[2] * BLOCK[2]];
    let sub = [
        BLOCK[0].min(g.dims[0] - c0[0]),
        BLOCK[1].min(g.dims[1] - c0[1]),
        BLOCK[2].min(g.dims[2] - c0[2]),
    ];
    let origin = [
        g.origin[0] + c0[0] as f32 * g.voxel,
        g.origin[1] + c0[1] as f32 * g.voxel,
        g.origin[2] + c0[2] as f32 * g.voxel,
    ];
    let hit = walk_cells(sub, origin, [g.voxel; 3], o, d, t_max, |s| {
        occ(g.index([c0[0] + s.cell[0], c0[1] + s.cell[1], c0[2] + s.cell[2]]))
    });
    match hit {
        Some(s) => {
            let cell = [c0[0] + s.cell[0], c0[1] + s.cell[1], c0[2] + s.cell[2]];
            *found = Some(Step {
                cell,
                index: g.index(cell),
                t0: s.t0,
                t1: s.t1,
                axis: s.axis,
            });
            true
        }
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cells(g: &Geom, o: [f32; 3], d: [f32; 3], t_max: f32) -> Vec<([usize; 3], f32, u8)> {
        let mut out = Vec::new();
        walk(g, o, d, t_max, |s| {
            out.push((s.cell, s.t0, s.axis));
            false
        });
        out
    }

    #[test]
    fn hand_worked_traversals() {
        let g = Geom {
            dims: [4, 3, 2],
            origin: [0.0, 0.0, 0.0],
            voxel: 1.0,
        };
        // Along +x through the middle of row (y=1, z=0), from outside.
        let c = cells(&g, [-1.0, 1.5, 0.5], [1.0, 0.0, 0.0], 100.0);
        assert_eq!(
            c.iter().map(|x| x.0).collect::<Vec<_>>(),
            vec![[0, 1, 0], [1, 1, 0], [2, 1, 0], [3, 1, 0]]
        );
        assert_eq!((c[0].1, c[0].2), (1.0, 0));
        assert_eq!(c[2].1, 3.0);
        // A diagonal in the xy plane from inside: (0.5,0.25) slope 1/2.
        let c = cells(&g, [0.5, 0.25, 0.5], [1.0, 0.5, 0.0], 100.0);
        // x crosses at t=0.5,1.5,2.5; y crosses at t=1.5 (y=1), 3.5 (y=2).
        // Cells: (0,0) from t=0, (1,0) from 0.5; at the tie t=1.5 one axis steps, then the other.
        let seq: Vec<[usize; 3]> = c.iter().map(|x| x.0).collect();
        assert_eq!(seq[0], [0, 0, 0]);
        assert_eq!(c[0].2, 3, "started inside");
        assert_eq!(seq[1], [1, 0, 0]);
        assert!(seq.contains(&[3, 1, 0]));
        for w in c.windows(2) {
            assert!(w[1].1 >= w[0].1, "t increases");
            let d: usize = (0..3).map(|a| w[0].0[a].abs_diff(w[1].0[a])).sum();
            assert_eq!(d, 1, "face neighbours");
        }
        // t_max stops early; rays that miss give nothing.
        assert_eq!(cells(&g, [-1.0, 1.5, 0.5], [1.0, 0.0, 0.0], 2.5).len(), 2);
        assert!(cells(&g, [-1.0, 5.0, 0.5], [1.0, 0.0, 0.0], 100.0).is_empty());
        assert!(cells(&g, [5.0, 1.0, 0.5], [1.0, 0.0, 0.0], 100.0).is_empty());
        // Stopping returns the step of the hit, with the entry face.
        let hit = walk(&g, [0.5, -2.0, 1.5], [0.0, 1.0, 0.0], 100.0, |s| {
            s.cell[1] == 2
        })
        .unwrap();
        assert_eq!((hit.cell, hit.t0, hit.axis), ([0, 2, 1], 4.0, 1));
    }

    #[test]
    fn block_skipping_finds_the_same_first_hit() {
        let g = Geom {
            dims: [37, 29, 11],
            origin: [-2.0, -3.0, -1.0],
            voxel: 0.2,
        };
        let occ: Vec<bool> = (0..g.len())
            .map(|i| crate::rng::unit(crate::rng::mix64(i as u64 * 7 + 1)) < 0.01)
            .collect();
        let blocks = Blocks::build(&g, |i| occ[i]);
        let mut seed = 99u64;
        let mut rnd = || {
            seed = crate::rng::mix64(seed.wrapping_add(0x9E37_79B9_7F4A_7C15));
            crate::rng::unit(seed)
        };
        let mut hits = 0;
        for _ in 0..3000 {
            let o = [-3.0 + 9.0 * rnd(), -4.0 + 8.0 * rnd(), -1.5 + 3.2 * rnd()];
            let d = [rnd() - 0.5, rnd() - 0.5, rnd() - 0.5];
            let a = walk(&g, o, d, 30.0, |s| occ[s.index]);
            let b = first_hit(&g, &blocks, o, d, 30.0, |i| occ[i]);
            assert_eq!(a.map(|s| s.cell), b.map(|s| s.cell), "ray {o:?} {d:?}");
            if let (Some(a), Some(b)) = (a, b) {
                assert!((a.t0 - b.t0).abs() < 1e-4 && a.axis == b.axis);
                hits += 1;
            }
        }
        assert!(hits > 150, "{hits} hits");
    }

    #[test]
    fn traversal_matches_dense_sampling() {
        // Every cell a finely sampled ray passes through is visited, in order.
        let g = Geom {
            dims: [20, 17, 9],
            origin: [-1.0, 2.0, 0.5],
            voxel: 0.3,
        };
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = crate::rng::mix64(seed.wrapping_add(0x9E37_79B9_7F4A_7C15));
            crate::rng::unit(seed)
        };
        for _ in 0..200 {
            let o = [-1.0 + 6.0 * rnd(), 2.0 + 5.1 * rnd(), 0.5 + 2.7 * rnd()];
            let d = [rnd() - 0.5, rnd() - 0.5, rnd() - 0.5];
            let visited = cells(&g, o, d, 50.0);
            let mut sampled: Vec<[usize; 3]> = Vec::new();
            for i in 0..200_000 {
                let t = i as f32 * 0.0005;
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                if let Some(c) = g.cell_of(p)
                    && sampled.last() != Some(&c)
                {
                    sampled.push(c);
                }
            }
            let v: Vec<[usize; 3]> = visited.iter().map(|x| x.0).collect();
            for c in &sampled {
                assert!(v.contains(c), "sampled cell {c:?} not visited");
            }
            assert!(
                v.len() <= sampled.len() + 3,
                "{} visited vs {} sampled",
                v.len(),
                sampled.len()
            );
        }
    }
}
