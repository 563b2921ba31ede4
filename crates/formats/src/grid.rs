//! Voxel grid geometry (x forward, y left, z up; flattened in C order, z fastest) and the
//! 1:2 label downsampling rule of the SSC code bases.

use serde::{Deserialize, Serialize};

/// A voxel grid in the velodyne frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Edge length of a voxel in metres.
    pub voxel_size: f32,
    /// Velodyne-frame position of the outer corner of voxel (0, 0, 0), metres.
    pub origin: [f32; 3],
}

impl GridSpec {
    /// The SemanticKITTI grid: 256 x 256 x 32 voxels of 0.2 m from (0, -25.6, -2.0).
    pub fn semantic_kitti() -> Self {
        GridSpec {
            dims: [256, 256, 32],
            voxel_size: 0.2,
            origin: [0.0, -25.6, -2.0],
        }
    }

    /// A grid of `dims` voxels covering the same extent as SemanticKITTI's.
    pub fn kitti_extent(dims: [usize; 3]) -> Self {
        let base = Self::semantic_kitti();
        GridSpec {
            dims,
            voxel_size: base.voxel_size * 256.0 / dims[0] as f32,
            origin: base.origin,
        }
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// True when the grid has no voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Flat C-order index of voxel (x, y, z).
    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (x * self.dims[1] + y) * self.dims[2] + z
    }

    /// Voxel (x, y, z) of a flat index.
    #[inline]
    pub fn coords(&self, index: usize) -> [usize; 3] {
        let z = index % self.dims[2];
        let xy = index / self.dims[2];
        [xy / self.dims[1], xy % self.dims[1], z]
    }

    /// Velodyne-frame centre of voxel (x, y, z): origin + size * (index + 0.5).
    #[inline]
    pub fn centre(&self, x: usize, y: usize, z: usize) -> [f32; 3] {
        let s = self.voxel_size;
        [
            self.origin[0] + s * (x as f32 + 0.5),
            self.origin[1] + s * (y as f32 + 0.5),
            self.origin[2] + s * (z as f32 + 0.5),
        ]
    }

    /// The voxel containing a velodyne-frame point, if inside the grid.
    #[inline]
    pub fn voxel_of(&self, point_in_velo: [f32; 3]) -> Option<[usize; 3]> {
        let mut v = [0usize; 3];
        for a in 0..3 {
            let f = (point_in_velo[a] - self.origin[a]) / self.voxel_size;
            if !(f >= 0.0 && f < self.dims[a] as f32) {
                return None;
            }
            v[a] = f as usize;
        }
        Some(v)
    }

    /// The grid of half resolution over the same extent (the `_1_2` labels).
    pub fn halved(&self) -> GridSpec {
        GridSpec {
            dims: [self.dims[0] / 2, self.dims[1] / 2, self.dims[2] / 2],
            voxel_size: self.voxel_size * 2.0,
            origin: self.origin,
        }
    }

    /// "256x256x32".
    pub fn dims_string(&self) -> String {
        format!("{}x{}x{}", self.dims[0], self.dims[1], self.dims[2])
    }
}

/// 1:2 downsampling of training-id labels over 2x2x2 blocks, as the SSC preprocessing does:
/// if more than 95 % of the block (i.e. all 8 voxels, since 7/8 = 87.5 %) is 0 or 255 the
/// result is 0 if 0 is strictly more frequent than 255, else 255 (so a 4:4 tie gives 255, as
/// the released preprocessing's comparison does), otherwise the most
/// frequent label among 1..=254 (the smallest id on a tie).
///
/// `dims` are the full-resolution dims; odd dims drop the last plane, as integer division
/// of the released preprocessing does.
pub fn downsample_1_2(labels: &[u8], dims: [usize; 3]) -> Vec<u8> {
    let out = [dims[0] / 2, dims[1] / 2, dims[2] / 2];
    let mut result = vec![0u8; out[0] * out[1] * out[2]];
    let idx = |x: usize, y: usize, z: usize| (x * dims[1] + y) * dims[2] + z;
    for ox in 0..out[0] {
        for oy in 0..out[1] {
            for oz in 0..out[2] {
                let mut counts = [0u16; 256];
                for dx in 0..2 {
                    for dy in 0..2 {
                        for dz in 0..2 {
                            counts[labels[idx(2 * ox + dx, 2 * oy + dy, 2 * oz + dz)] as usize] +=
                                1;
                        }
                    }
                }
                let empty_or_ignored = counts[0] + counts[255];
                let value = if f32::from(empty_or_ignored) > 0.95 * 8.0 {
                    if counts[0] > counts[255] { 0 } else { 255 }
                } else {
                    let mut best = 1usize;
                    for id in 1..255 {
                        if counts[id] > counts[best] {
                            best = id;
                        }
                    }
                    best as u8
                };
                result[(ox * out[1] + oy) * out[2] + oz] = value;
            }
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_and_coords_round_trip() {
        let g = GridSpec {
            dims: [5, 7, 3],
            voxel_size: 0.2,
            origin: [0.0, 0.0, 0.0],
        };
        for i in 0..g.len() {
            let [x, y, z] = g.coords(i);
            assert_eq!(g.index(x, y, z), i);
        }
        assert_eq!(g.index(0, 0, 1), 1, "z is fastest");
        assert_eq!(g.index(0, 1, 0), 3);
        assert_eq!(g.index(1, 0, 0), 21);
    }

    #[test]
    fn centres_follow_the_kitti_origin() {
        let g = GridSpec::semantic_kitti();
        let c = g.centre(0, 0, 0);
        assert!(
            (c[0] - 0.1).abs() < 1e-6 && (c[1] + 25.5).abs() < 1e-5 && (c[2] + 1.9).abs() < 1e-6
        );
        assert_eq!(g.voxel_of([51.1, 25.5, 4.3]), Some([255, 255, 31]));
        assert_eq!(g.voxel_of([-0.01, 0.0, 0.0]), None);
        assert_eq!(g.voxel_of([51.2, 0.0, 0.0]), None);
    }

    #[test]
    fn downsampling_follows_the_95_percent_rule() {
        // Four blocks along x of a 8x2x2 grid.
        let dims = [8, 2, 2];
        let mut l = vec![0u8; 32];
        let set = |l: &mut Vec<u8>, bx: usize, vals: [u8; 8]| {
            let mut k = 0;
            for dx in 0..2 {
                for y in 0..2 {
                    for z in 0..2 {
                        l[((2 * bx + dx) * 2 + y) * 2 + z] = vals[k];
                        k += 1;
                    }
                }
            }
        };
        set(&mut l, 0, [0, 0, 0, 0, 255, 255, 255, 0]); // all empty/ignored, 0 wins 5:3
        set(&mut l, 1, [255, 255, 255, 255, 255, 0, 0, 0]); // 255 wins 5:3
        set(&mut l, 2, [0, 0, 0, 0, 0, 0, 0, 9]); // one labelled voxel: 7/8 < 95 % -> 9
        set(&mut l, 3, [13, 13, 9, 9, 0, 255, 0, 0]); // tie 13:9 -> smallest id, 9
        assert_eq!(downsample_1_2(&l, dims), vec![0, 255, 9, 9]);
        set(&mut l, 0, [0, 0, 0, 0, 255, 255, 255, 255]); // 4:4 tie of 0 and 255 -> 255
        assert_eq!(downsample_1_2(&l, dims)[0], 255);
    }
}
