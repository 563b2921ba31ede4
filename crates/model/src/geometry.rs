//! Camera and voxel-grid geometry shared by the view transform and the depth proposal.
//!
//! `ImageFromVelo` is the 3x4 matrix P2 @ [Tr; 0 0 0 1] of KITTI (camera-2 projection composed
//! with velodyne-to-camera-0): it maps a homogeneous velodyne point to homogeneous pixel
//! coordinates (u w, v w, w), with w the camera-2 depth (the third rows of P2 and of a rigid
//! transform give w = z_cam). Pixel (u, v) = (column, row), pixel centres at integers.

use tch::{Device, Kind, Tensor};

use crate::error::{Result, input_error};

/// The per-frame projection velodyne -> image (3x4, row-major).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageFromVelo(pub [[f64; 4]; 3]);

impl ImageFromVelo {
    /// Composes a camera projection P (3x4) with a velodyne-to-camera transform Tr (3x4):
    /// P @ [Tr; 0 0 0 1].
    pub fn from_p_tr(p: [[f64; 4]; 3], tr: [[f64; 4]; 3]) -> ImageFromVelo {
        let mut out = [[0.0; 4]; 3];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                let mut s = if c == 3 { p[r][3] } else { 0.0 };
                for k in 0..3 {
                    s += p[r][k] * tr[k][c];
                }
                *v = s;
            }
        }
        ImageFromVelo(out)
    }

    /// Checks the matrix is finite and its left 3x3 block invertible (needed to back-project).
    pub fn validate(&self) -> Result<()> {
        if self.0.iter().flatten().any(|v| !v.is_finite()) {
            return Err(input_error(
                "image_from_velo",
                "projection matrix has non-finite entries",
            ));
        }
        if self.velo_from_pixel_depth().is_none() {
            return Err(input_error(
                "image_from_velo",
                "left 3x3 block of the projection is singular; pass P2 @ [Tr; 0 0 0 1]",
            ));
        }
        Ok(())
    }

    /// The projection as a [3, 4] float32 tensor.
    pub fn tensor(&self, device: Device) -> Tensor {
        let flat: Vec<f32> = self.0.iter().flatten().map(|&v| v as f32).collect();
        Tensor::from_slice(&flat).view([3, 4]).to_device(device)
    }

    /// Back-projection: returns (M^-1, p4) with P = [M | p4], so that a pixel (u, v) at depth d
    /// lies at velo = M^-1 (d [u, v, 1] - p4). `None` when M is singular.
    pub fn velo_from_pixel_depth(&self) -> Option<([[f64; 3]; 3], [f64; 3])> {
        let m = [
            [self.0[0][0], self.0[0][1], self.0[0][2]],
            [self.0[1][0], self.0[1][1], self.0[1][2]],
            [self.0[2][0], self.0[2][1], self.0[2][2]],
        ];
        let inv = invert3(m)?;
        Some((inv, [self.0[0][3], self.0[1][3], self.0[2][3]]))
    }
}

fn invert3(m: [[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    let scale = m.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
    if !det.is_finite() || det.abs() <= 1e-12 * scale.powi(3).max(f64::MIN_POSITIVE) {
        return None;
    }
    let inv_det = 1.0 / det;
    Some([
        [
            c00 * inv_det,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * inv_det,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * inv_det,
        ],
        [
            c01 * inv_det,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * inv_det,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * inv_det,
        ],
        [
            c02 * inv_det,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * inv_det,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * inv_det,
        ],
    ])
}

/// Velodyne-frame centres of all voxels of a grid, flattened in C order over (x, y, z):
/// centre = origin + size * (index + 0.5). Returns [N, 3] float32.
pub fn voxel_centres(
    grid: [i64; 3],
    voxel_size: [f64; 3],
    origin: [f64; 3],
    device: Device,
) -> Tensor {
    let opts = (Kind::Float, device);
    let axis = |a: usize| (Tensor::arange(grid[a], opts) + 0.5) * voxel_size[a] + origin[a];
    let (x, y, z) = (axis(0), axis(1), axis(2));
    let grids = Tensor::meshgrid_indexing(&[x, y, z], "ij");
    Tensor::stack(
        &[
            grids[0].flatten(0, -1),
            grids[1].flatten(0, -1),
            grids[2].flatten(0, -1),
        ],
        1,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_and_invert() {
        let p = [
            [700.0, 0.0, 600.0, 45.0],
            [0.0, 700.0, 180.0, -0.3],
            [0.0, 0.0, 1.0, 0.005],
        ];
        // velodyne (x fwd, y left, z up) -> camera (x right, y down, z fwd), small offset
        let tr = [
            [0.0, -1.0, 0.0, 0.1],
            [0.0, 0.0, -1.0, -0.08],
            [1.0, 0.0, 0.0, -0.27],
        ];
        let pm = ImageFromVelo::from_p_tr(p, tr);
        pm.validate().unwrap();
        let velo = [10.0, 2.0, -1.0];
        let h: Vec<f64> = (0..3)
            .map(|r| {
                pm.0[r][0] * velo[0] + pm.0[r][1] * velo[1] + pm.0[r][2] * velo[2] + pm.0[r][3]
            })
            .collect();
        let (u, v, d) = (h[0] / h[2], h[1] / h[2], h[2]);
        let (inv, p4) = pm.velo_from_pixel_depth().unwrap();
        let rhs = [u * d - p4[0], v * d - p4[1], d - p4[2]];
        for r in 0..3 {
            let back = inv[r][0] * rhs[0] + inv[r][1] * rhs[1] + inv[r][2] * rhs[2];
            assert!(
                (back - velo[r]).abs() < 1e-9,
                "axis {r}: {back} vs {}",
                velo[r]
            );
        }
        let singular = ImageFromVelo([
            [1.0, 2.0, 3.0, 0.0],
            [2.0, 4.0, 6.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]);
        assert!(singular.validate().is_err());
    }

    #[test]
    fn centres_in_c_order() {
        let c = voxel_centres([2, 3, 4], [0.2, 0.2, 0.2], [0.0, -25.6, -2.0], Device::Cpu);
        assert_eq!(c.size(), vec![24, 3]);
        // index (1, 2, 3) -> flat 1*12 + 2*4 + 3 = 23
        let v: Vec<f32> = Vec::<f32>::try_from(c.get(23)).unwrap();
        assert!(
            (v[0] - 0.3).abs() < 1e-6 && (v[1] + 25.1).abs() < 1e-5 && (v[2] + 1.3).abs() < 1e-6
        );
    }
}
