//! Voxelisation. The world is rasterised at 0.2 m on a global axis-aligned lattice into a
//! window along the street (ground columns first, then objects, sampled at voxel centres);
//! each frame's label grid (in that frame's velodyne coordinates, possibly coarser) is then
//! resampled from the window: every frame voxel takes the most frequent non-empty material
//! among sub-samples a third of a world voxel apart (27 at 0.2 m), so that a voxel a
//! surface passes through is mostly labelled with it, as labels voxelised from LiDAR points
//! are (a sample at the centre alone left half of the voxels holding a camera-facing surface
//! empty, and so half of the depth points in empty voxels). Consecutive frames see the same
//! world consistently.

use crate::material::{Cell, EMPTY, MATERIALS, Material, cell, code_of};
use crate::math::{Pose2, V3};
use crate::raycast::{Blocks, Geom};
use crate::scene::World;
use crate::world::WORLD_LATTICE_Z;
use rayon::prelude::*;

/// Edge of a world voxel, metres.
pub const VOXEL: f32 = 0.2;
/// The world window covers |y| up to this (metres).
pub const WINDOW_HALF_Y: f32 = 40.0;
/// The world window's height in voxels (z from -2.05 to 13.95 m).
pub const WINDOW_Z: usize = 80;
/// Sub-samples per axis and world voxel when a frame's label grid is sampled: a world cell
/// reaching at least a sixth of a label voxel into it is seen.
pub const SAMPLES_PER_WORLD_VOXEL: usize = 3;
/// Slabs (x indices) per parallel work item.
const SLAB: usize = 8;

/// A voxelised stretch of the world.
#[derive(Debug, Clone)]
pub struct WorldWindow {
    /// Global lattice x index of the window's first slab.
    pub ix0: i64,
    /// Cells along x, y, z.
    pub dims: [usize; 3],
    /// World cells, C order (z fastest).
    pub cells: Vec<Cell>,
    /// Which blocks of cells hold anything (for skipping empty space).
    pub blocks: Blocks,
}

impl WorldWindow {
    /// Voxelises `world` over world x in [x0, x1).
    pub fn build(world: &World, x0: f32, x1: f32) -> WorldWindow {
        let ix0 = (x0 / VOXEL).floor() as i64;
        let ix1 = ((x1 / VOXEL).ceil() as i64).max(ix0 + 1);
        let dims = [
            (ix1 - ix0) as usize,
            (2.0 * WINDOW_HALF_Y / VOXEL).round() as usize,
            WINDOW_Z,
        ];
        let mut cells = vec![EMPTY; dims[0] * dims[1] * dims[2]];
        let slab = dims[1] * dims[2];
        let objects: Vec<(V3, V3, usize)> = world
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let (lo, hi) = o.world_bounds();
                (lo, hi, i)
            })
            .filter(|(lo, hi, _)| hi.x >= ix0 as f32 * VOXEL && lo.x <= ix1 as f32 * VOXEL)
            .collect();
        let y0 = -WINDOW_HALF_Y;
        cells
            .par_chunks_mut(slab * SLAB)
            .enumerate()
            .for_each(|(ci, chunk)| {
                let sx0 = ci * SLAB;
                let nx = chunk.len() / slab;
                // Ground columns.
                for lx in 0..nx {
                    let x = ((ix0 + (sx0 + lx) as i64) as f32 + 0.5) * VOXEL;
                    for iy in 0..dims[1] {
                        let y = y0 + (iy as f32 + 0.5) * VOXEL;
                        let (m, top) = world.layout.ground(x, y);
                        let c = cell(m, 0);
                        let base = (lx * dims[1] + iy) * dims[2];
                        for iz in 0..dims[2] {
                            if WORLD_LATTICE_Z + (iz as f32 + 0.5) * VOXEL >= top {
                                break;
                            }
                            chunk[base + iz] = c;
                        }
                    }
                }
                // Objects overlapping this chunk, in placement order.
                let cx0 = (ix0 + sx0 as i64) as f32 * VOXEL;
                let cx1 = cx0 + nx as f32 * VOXEL;
                for &(lo, hi, i) in &objects {
                    if hi.x < cx0 || lo.x > cx1 {
                        continue;
                    }
                    let o = &world.objects[i];
                    let gx = |x: f32| (x / VOXEL - 0.5).floor() as i64;
                    let lx0 = (gx(lo.x) - ix0 - sx0 as i64).max(0) as usize;
                    let lx1 = ((gx(hi.x) + 1 - ix0 - sx0 as i64).min(nx as i64 - 1)).max(-1);
                    if lx1 < lx0 as i64 {
                        continue;
                    }
                    let iy0 = (((lo.y - y0) / VOXEL - 0.5).floor().max(0.0)) as usize;
                    let iy1 = (((hi.y - y0) / VOXEL + 0.5).ceil() as i64).clamp(0, dims[1] as i64)
                        as usize;
                    let iz0 = (((lo.z - WORLD_LATTICE_Z) / VOXEL - 0.5).floor().max(0.0)) as usize;
                    let iz1 = (((hi.z - WORLD_LATTICE_Z) / VOXEL + 0.5).ceil() as i64)
                        .clamp(0, dims[2] as i64) as usize;
                    for lx in lx0..=(lx1 as usize) {
                        let x = ((ix0 + (sx0 + lx) as i64) as f32 + 0.5) * VOXEL;
                        for iy in iy0..iy1 {
                            let y = y0 + (iy as f32 + 0.5) * VOXEL;
                            let base = (lx * dims[1] + iy) * dims[2];
                            for iz in iz0..iz1 {
                                let z = WORLD_LATTICE_Z + (iz as f32 + 0.5) * VOXEL;
                                if let Some(c) = o.sample(V3::new(x, y, z)) {
                                    chunk[base + iz] = c;
                                }
                            }
                        }
                    }
                }
            });
        let g = Geom {
            dims,
            origin: [0.0; 3],
            voxel: VOXEL,
        };
        let blocks = Blocks::build(&g, |i| cells[i] != EMPTY);
        WorldWindow {
            ix0,
            dims,
            cells,
            blocks,
        }
    }

    /// The window as a ray-casting grid in world coordinates relative to `offset`
    /// (subtracted from the world so that f32 stays precise far along the street).
    pub fn geom(&self, offset: [f64; 3]) -> Geom {
        Geom {
            dims: self.dims,
            origin: [
                (self.ix0 as f64 * f64::from(VOXEL) - offset[0]) as f32,
                (f64::from(-WINDOW_HALF_Y) - offset[1]) as f32,
                (f64::from(WORLD_LATTICE_Z) - offset[2]) as f32,
            ],
            voxel: VOXEL,
        }
    }

    /// World x range covered.
    pub fn x_range(&self) -> (f32, f32) {
        (
            self.ix0 as f32 * VOXEL,
            (self.ix0 + self.dims[0] as i64) as f32 * VOXEL,
        )
    }

    /// The cell containing world point (x, y, z); empty outside the window.
    #[inline]
    pub fn at(&self, x: f64, y: f64, z: f64) -> Cell {
        let fl = |v: f64| {
            let i = v as i64;
            if (i as f64) > v { i - 1 } else { i }
        };
        let gx = fl(x / f64::from(VOXEL)) - self.ix0;
        let gy = fl((y + f64::from(WINDOW_HALF_Y)) / f64::from(VOXEL));
        let gz = fl((z - f64::from(WORLD_LATTICE_Z)) / f64::from(VOXEL));
        if gx < 0
            || gy < 0
            || gz < 0
            || gx >= self.dims[0] as i64
            || gy >= self.dims[1] as i64
            || gz >= self.dims[2] as i64
        {
            return EMPTY;
        }
        self.cells[(gx as usize * self.dims[1] + gy as usize) * self.dims[2] + gz as usize]
    }
}

/// A frame's label grid in its velodyne frame: material codes, C order.
#[derive(Debug, Clone)]
pub struct FrameGrid {
    /// The geometry.
    pub geom: Geom,
    /// Material codes.
    pub codes: Vec<u8>,
    /// Which blocks hold occupied voxels.
    pub blocks: Blocks,
}

impl FrameGrid {
    /// Samples the label grid `label` (origin in the velodyne frame) at vehicle pose `pose`:
    /// a voxel takes the most frequent non-empty material among its sub-samples,
    /// `SAMPLES_PER_WORLD_VOXEL` per world voxel along each axis at even spacing, and is
    /// empty only when all of them are.
    pub fn sample(window: &WorldWindow, pose: &Pose2, label: &Geom) -> FrameGrid {
        let geom = *label;
        let n = ((label.voxel / VOXEL) * SAMPLES_PER_WORLD_VOXEL as f32 - 1e-3)
            .ceil()
            .max(1.0) as usize;
        let step = geom.voxel / n as f32;
        let offsets: Vec<f32> = (0..n).map(|a| (a as f32 + 0.5) * step).collect();
        let slab = geom.dims[1] * geom.dims[2];
        let mut codes = vec![0u8; geom.len()];
        let (s, c) = pose.yaw.sin_cos();
        codes
            .par_chunks_mut(slab.max(1))
            .enumerate()
            .for_each(|(ix, out)| {
                let mut counts = [0u32; MATERIALS.len()];
                for iy in 0..geom.dims[1] {
                    for iz in 0..geom.dims[2] {
                        counts.fill(0);
                        for &ox in &offsets {
                            let x = f64::from(geom.origin[0] + ix as f32 * geom.voxel + ox);
                            for &oy in &offsets {
                                let y = f64::from(geom.origin[1] + iy as f32 * geom.voxel + oy);
                                let (wx, wy) = (c * x - s * y + pose.x, s * x + c * y + pose.y);
                                for &oz in &offsets {
                                    let z = f64::from(geom.origin[2] + iz as f32 * geom.voxel + oz);
                                    counts[usize::from(code_of(window.at(wx, wy, z)))] += 1;
                                }
                            }
                        }
                        let mut best = 0u8;
                        let mut most = 0;
                        for (m, &k) in counts.iter().enumerate().skip(1) {
                            if k > most {
                                most = k;
                                best = m as u8;
                            }
                        }
                        out[iy * geom.dims[2] + iz] = best;
                    }
                }
            });
        let blocks = Blocks::build(&geom, |i| codes[i] != 0);
        FrameGrid {
            geom,
            codes,
            blocks,
        }
    }

    /// True when voxel `index` is occupied.
    #[inline]
    pub fn occupied(&self, index: usize) -> bool {
        self.codes[index] != Material::Empty as u8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::Material;

    #[test]
    fn ground_fills_up_to_the_surface_and_windows_agree() {
        let world = World::generate(5, 0.0, 10.0, 51.2, false);
        let a = WorldWindow::build(&world, -2.0, 30.0);
        let b = WorldWindow::build(&world, 7.9, 60.0);
        // Under the ego lane: road in layers 0 and 1, nothing above (the ego corridor is
        // kept free of objects).
        assert_eq!(code_of(a.at(5.1, 0.1, -1.9)), Material::Road as u8);
        assert_eq!(code_of(a.at(5.1, 0.1, -1.7)), Material::Road as u8);
        assert_eq!(a.at(5.1, 0.1, -1.5), EMPTY);
        // The same world point has the same cell in overlapping windows.
        for i in 0..5000 {
            let x = 8.0 + (i % 97) as f64 * 0.21;
            let y = -30.0 + (i % 89) as f64 * 0.67;
            let z = -2.0 + (i % 61) as f64 * 0.26;
            assert_eq!(a.at(x, y, z), b.at(x, y, z), "at {x} {y} {z}");
        }
    }

    #[test]
    fn coarse_frame_grids_keep_the_majority_of_occupied_samples() {
        let world = World::generate(6, 0.0, 10.0, 51.2, false);
        let w = WorldWindow::build(&world, -12.0, 70.0);
        let fine = Geom {
            dims: [256, 256, 32],
            origin: [0.0, -25.6, -2.0],
            voxel: 0.2,
        };
        let coarse = Geom {
            dims: [64, 64, 8],
            origin: [0.0, -25.6, -2.0],
            voxel: 0.8,
        };
        let pose = Pose2::IDENTITY;
        let f = FrameGrid::sample(&w, &pose, &fine);
        let c = FrameGrid::sample(&w, &pose, &coarse);
        // A coarse voxel is occupied exactly when one of its 4x4x4 fine voxels is.
        for (i, &code) in c.codes.iter().enumerate() {
            let (cx, cy, cz) = (i / 512, (i / 8) % 64, i % 8);
            let mut any = false;
            for a in 0..4 {
                for b in 0..4 {
                    for k in 0..4 {
                        any |= f.codes[((cx * 4 + a) * 256 + cy * 4 + b) * 32 + cz * 4 + k] != 0;
                    }
                }
            }
            assert_eq!(code != 0, any, "coarse voxel {cx} {cy} {cz}");
        }
    }

    #[test]
    fn every_frame_voxel_a_world_cell_reaches_into_is_labelled_with_it() {
        // One car cell at world x [1.0, 1.2), y [0.0, 0.2), z [-0.05, 0.15); the frame grid
        // is shifted by 0.05 m in x and y against the world lattice (and, by the lattice's
        // origin, in z), so the cell reaches 0.15 m into one frame voxel and 0.05 m into the
        // next along each axis. All eight are labelled (a centre sample labels only one).
        let dims = [10, 400, WINDOW_Z];
        let mut cells = vec![EMPTY; dims[0] * dims[1] * dims[2]];
        let car = cell(Material::Car, 0);
        cells[(5 * dims[1] + 200) * dims[2] + 10] = car;
        let g = Geom {
            dims,
            origin: [0.0; 3],
            voxel: VOXEL,
        };
        let blocks = Blocks::build(&g, |i| cells[i] != EMPTY);
        let window = WorldWindow {
            ix0: 0,
            dims,
            cells,
            blocks,
        };
        let label = Geom {
            dims: [10, 10, 10],
            origin: [0.0, -1.0, -1.0],
            voxel: 0.2,
        };
        let pose = Pose2 {
            x: 0.05,
            y: 0.05,
            yaw: 0.0,
        };
        let grid = FrameGrid::sample(&window, &pose, &label);
        for (i, &code) in grid.codes.iter().enumerate() {
            let (ix, iy, iz) = (i / 100, (i / 10) % 10, i % 10);
            let inside = [ix, iy, iz].iter().all(|&k| k == 4 || k == 5);
            let expected = if inside { Material::Car as u8 } else { 0 };
            assert_eq!(code, expected, "frame voxel {ix} {iy} {iz}");
        }
    }
}
