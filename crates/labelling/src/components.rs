//! Connected components of a voxel mask over a C-order (x, y, z) grid, z fastest: an
//! iterative breadth-first search that visits only the voxels of the mask. The components'
//! voxels live in one arena (`Vec<u32>` of flat indices, each component a contiguous range
//! sorted ascending), so there is no allocation per voxel or per component beyond the arena's
//! growth. Components are numbered in the order of their smallest flat index.

/// Which voxels touch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Connectivity {
    /// Faces only (6 neighbours).
    Six,
    /// Faces, edges and corners (26 neighbours).
    TwentySix,
}

impl Connectivity {
    /// The neighbour offsets (dx, dy, dz).
    fn offsets(self) -> Vec<[i64; 3]> {
        let mut v = Vec::with_capacity(26);
        for dx in -1..=1i64 {
            for dy in -1..=1i64 {
                for dz in -1..=1i64 {
                    let n = dx.abs() + dy.abs() + dz.abs();
                    if n == 0 || (self == Connectivity::Six && n > 1) {
                        continue;
                    }
                    v.push([dx, dy, dz]);
                }
            }
        }
        v
    }
}

/// The components of a mask: component `i` is `voxels[starts[i]..starts[i + 1]]`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Components {
    voxels: Vec<u32>,
    starts: Vec<usize>,
}

impl Components {
    /// Number of components.
    pub fn len(&self) -> usize {
        self.starts.len().saturating_sub(1)
    }

    /// True when there is no component.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The flat voxel indices of component `i`, ascending.
    pub fn get(&self, i: usize) -> &[u32] {
        &self.voxels[self.starts[i]..self.starts[i + 1]]
    }

    /// Every component in order.
    pub fn iter(&self) -> impl Iterator<Item = &[u32]> {
        (0..self.len()).map(move |i| self.get(i))
    }

    /// Total voxels of all components.
    pub fn total_voxels(&self) -> usize {
        self.voxels.len()
    }
}

/// The connected components of `mask` (length `dims[0] * dims[1] * dims[2]`, C order). A
/// mask of another length gives no component (callers check lengths first, naming the file).
pub fn components(dims: [usize; 3], mask: &[bool], connectivity: Connectivity) -> Components {
    let n = dims[0] * dims[1] * dims[2];
    let mut out = Components {
        voxels: Vec::new(),
        starts: vec![0],
    };
    if mask.len() != n || n == 0 || n > u32::MAX as usize {
        return out;
    }
    let offsets = connectivity.offsets();
    let (nx, ny, nz) = (dims[0] as i64, dims[1] as i64, dims[2] as i64);
    let mut todo = mask.to_vec();
    for seed in 0..n {
        if !todo[seed] {
            continue;
        }
        todo[seed] = false;
        let start = out.voxels.len();
        out.voxels.push(seed as u32);
        // The arena is the queue: voxels[head..] are found but not yet expanded.
        let mut head = start;
        while head < out.voxels.len() {
            let v = out.voxels[head] as i64;
            head += 1;
            let (x, y, z) = (v / (ny * nz), (v / nz) % ny, v % nz);
            for d in &offsets {
                let (a, b, c) = (x + d[0], y + d[1], z + d[2]);
                if a < 0 || b < 0 || c < 0 || a >= nx || b >= ny || c >= nz {
                    continue;
                }
                let j = ((a * ny + b) * nz + c) as usize;
                if todo[j] {
                    todo[j] = false;
                    out.voxels.push(j as u32);
                }
            }
        }
        out.voxels[start..].sort_unstable();
        out.starts.push(out.voxels.len());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(dims: [usize; 3], on: &[[usize; 3]]) -> Vec<bool> {
        let mut m = vec![false; dims[0] * dims[1] * dims[2]];
        for p in on {
            m[(p[0] * dims[1] + p[1]) * dims[2] + p[2]] = true;
        }
        m
    }

    #[test]
    fn diagonal_voxels_join_only_with_26_connectivity() {
        let dims = [4, 4, 4];
        // (0,0,0) and (1,1,1) share a corner only; (3,3,3) is apart.
        let m = grid(dims, &[[0, 0, 0], [1, 1, 1], [3, 3, 3]]);
        let c26 = components(dims, &m, Connectivity::TwentySix);
        assert_eq!(c26.len(), 2);
        assert_eq!(c26.get(0), &[0, 21]);
        assert_eq!(c26.get(1), &[63]);
        let c6 = components(dims, &m, Connectivity::Six);
        assert_eq!(c6.len(), 3);
        assert_eq!(c6.get(1), &[21]);
    }

    #[test]
    fn empty_grid_and_wrong_length_give_nothing() {
        let dims = [3, 3, 3];
        assert!(components(dims, &vec![false; 27], Connectivity::TwentySix).is_empty());
        assert!(components(dims, &vec![true; 26], Connectivity::TwentySix).is_empty());
    }

    #[test]
    fn component_touching_every_border_and_a_full_grid() {
        let dims = [3, 4, 5];
        let full = components(dims, &vec![true; 60], Connectivity::Six);
        assert_eq!(full.len(), 1);
        assert_eq!(full.get(0), (0..60).collect::<Vec<u32>>().as_slice());
        // An L along the x = 2 and z = 4 borders, plus a lone voxel in the far corner.
        let m = grid(
            dims,
            &[[2, 0, 4], [2, 1, 4], [2, 2, 4], [1, 2, 4], [0, 0, 0]],
        );
        let c = components(dims, &m, Connectivity::TwentySix);
        assert_eq!(c.len(), 2);
        assert_eq!(c.get(0), &[0]);
        let idx = |x: usize, y: usize, z: usize| ((x * 4 + y) * 5 + z) as u32;
        assert_eq!(
            c.get(1),
            &[idx(1, 2, 4), idx(2, 0, 4), idx(2, 1, 4), idx(2, 2, 4)]
        );
        assert_eq!(c.total_voxels(), 5);
    }
}
