//! The camera the released lift part uses: which matrices the view transform and the
//! pseudo-LiDAR take, per [`CalibrationSource`] (docs/released-sgn.md quirks 2 and 3, sec. 4).
//!
//! SemanticKITTI's loader reads the sequence's `calib.txt`: P2's 3 x 3 block projects, Tr maps
//! velodyne to camera 0, and the pseudo-LiDAR back-projects with P0's intrinsics and the exact
//! rigid inverse of Tr. The released KITTI-360 loader ignores calibration files: it projects
//! with camera 00's hard-coded matrix and the inverse of a hard-coded camera-to-velodyne
//! matrix, and its pseudo-LiDAR uses those two matrices directly.

use super::config::CalibrationSource;
use super::parts::Calibration;

/// The hard-coded camera-00 matrix of the released KITTI-360 loader and preprocessing
/// (3 x 4, no translation).
pub const KITTI360_P: [[f64; 4]; 3] = [
    [552.554261, 0.0, 682.049453, 0.0],
    [0.0, 552.554261, 238.769549, 0.0],
    [0.0, 0.0, 1.0, 0.0],
];

/// The hard-coded camera-to-velodyne matrix of the released KITTI-360 code (3 x 4).
pub const KITTI360_CAM_TO_VELO: [[f64; 4]; 3] = [
    [0.04307104361, -0.08829286498, 0.995162929, 0.8043914418],
    [-0.999004371, 0.007784614041, 0.04392796942, 0.2993489574],
    [-0.01162548558, -0.9960641394, -0.08786966659, -0.1770225824],
];

/// Velodyne to camera as the released KITTI-360 loader computes it: the first three rows of
/// the general (LU) inverse of `[KITTI360_CAM_TO_VELO; 0 0 0 1]` in float64. The values are
/// that inverse as numpy 2.x prints it, so the projection is bit-equal to the released one
/// (a rigid inverse agrees to about 1e-16; see the unit test).
pub const KITTI360_VELO_TO_CAM: [[f64; 4]; 3] = [
    [
        0.04307104361409124,
        -0.9990043710100727,
        -0.011625485582612508,
        0.26234696454785045,
    ],
    [
        -0.0882928649736657,
        0.0077846140388720024,
        -0.9960641393796895,
        -0.1076341373285042,
    ],
    [
        0.9951629289402036,
        0.04392796941355016,
        -0.08786966658919294,
        -0.8292052503750127,
    ],
];

/// The matrices the lift part computes with, resolved from a [`Calibration`] and the
/// configured [`CalibrationSource`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReleasedCamera {
    /// Projection of the view transform; only its 3 x 3 block is used (quirk 2).
    pub p2: [[f64; 4]; 3],
    /// Velodyne to camera 0 (the view transform's `cam = Tr [p, 1]`).
    pub velo_to_cam: [[f64; 4]; 3],
    /// Intrinsics of the pseudo-LiDAR back-projection (P0 as released, quirk 3).
    pub p0: [[f64; 4]; 3],
    /// Camera to velodyne of the pseudo-LiDAR.
    pub cam_to_velo: [[f64; 4]; 3],
}

impl ReleasedCamera {
    /// The camera the released loaders use for `calib` under `source`.
    pub fn resolve(calib: &Calibration, source: CalibrationSource) -> ReleasedCamera {
        match source {
            CalibrationSource::File => ReleasedCamera {
                p2: calib.p2,
                velo_to_cam: calib.tr,
                p0: calib.p0,
                cam_to_velo: rigid_inverse(&calib.tr),
            },
            // RELEASED: the KITTI-360 loader and preprocessing ignore the calibration file.
            CalibrationSource::Kitti360Released => ReleasedCamera {
                p2: KITTI360_P,
                velo_to_cam: KITTI360_VELO_TO_CAM,
                p0: KITTI360_P,
                cam_to_velo: KITTI360_CAM_TO_VELO,
            },
        }
    }
}

/// `[R | t] -> [R^T | -R^T t]` in float64, as the released preprocessing inverts Tr
/// (`np.dot(-R.T, t)`, summed as [`dot`] does).
pub fn rigid_inverse(m: &[[f64; 4]; 3]) -> [[f64; 4]; 3] {
    let mut out = [[0.0; 4]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = m[j][i];
        }
        out[i][3] = dot(
            &[-m[0][i], -m[1][i], -m[2][i]],
            &[m[0][3], m[1][3], m[2][3]],
        );
    }
    out
}

/// A float64 dot product summed the way numpy's `np.dot` does with its BLAS on x86-64
/// (OpenBLAS with FMA kernels): `a0 b0`, then a fused multiply-add per further term, in
/// index order. Measured bit-equal on the released matrix products (the view transform's
/// `Tr [p, 1]` and `K cam`, the pseudo-LiDAR's `[x, y, z, 1] M^T`, `-R^T t`); a plain sum
/// differs in the last bit in about 15 % of the values (which then almost never changes
/// a float32 point or an integer pixel).
pub(crate) fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    let mut acc = a[0] * b[0];
    for k in 1..N {
        acc = a[k].mul_add(b[k], acc);
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)] // matrix indices read clearer here
    fn kitti360_constants_are_inverses() {
        // The hard-coded matrix is (nearly) rigid, so its rigid inverse must agree with the
        // stored general inverse to float64 noise.
        let rigid = rigid_inverse(&KITTI360_CAM_TO_VELO);
        for i in 0..3 {
            for j in 0..4 {
                let d = (rigid[i][j] - KITTI360_VELO_TO_CAM[i][j]).abs();
                assert!(
                    d < 1e-8,
                    "[{i}][{j}]: rigid {} vs stored {}",
                    rigid[i][j],
                    KITTI360_VELO_TO_CAM[i][j]
                );
            }
        }
        // Composition is the identity.
        for (i, row) in KITTI360_VELO_TO_CAM.iter().enumerate() {
            for j in 0..4 {
                let translation = if j == 3 { row[3] } else { 0.0 };
                let s: f64 = translation
                    + (0..3)
                        .map(|k| row[k] * KITTI360_CAM_TO_VELO[k][j])
                        .sum::<f64>();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((s - want).abs() < 1e-12, "[{i}][{j}] = {s}");
            }
        }
    }

    #[test]
    fn file_source_inverts_tr() {
        let tr = [
            [0.0, -1.0, 0.0, 0.1],
            [0.0, 0.0, -1.0, -0.2],
            [1.0, 0.0, 0.0, -0.3],
        ];
        let calib = Calibration {
            p0: KITTI360_P,
            p2: KITTI360_P,
            tr,
        };
        let cam = ReleasedCamera::resolve(&calib, CalibrationSource::File);
        assert_eq!(cam.velo_to_cam, tr);
        assert_eq!(
            cam.cam_to_velo,
            [
                [0.0, 0.0, 1.0, 0.3],
                [-1.0, 0.0, 0.0, 0.1],
                [0.0, -1.0, 0.0, -0.2]
            ]
        );
        let k = ReleasedCamera::resolve(&calib, CalibrationSource::Kitti360Released);
        assert_eq!((k.p2, k.cam_to_velo), (KITTI360_P, KITTI360_CAM_TO_VELO));
    }
}
