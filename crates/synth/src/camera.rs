//! The pinhole model of a rectified KITTI camera built from its projection and `Tr`
//! (velodyne to camera 0): `P2 = K [I | t2]`, so a velodyne point projects as
//! `P2 @ [Tr; 0 0 0 1]`; the same for camera 3 with P3 (the stereo pair's right camera).
//! Rays are cast through pixel centres at integer coordinates (the OpenCV / KITTI
//! convention: pixel (u, v) is centred at (u, v)), parametrised so that the ray parameter
//! equals the camera-frame depth z.

use crate::SynthError;
use crate::math::{M3, det3, inv3, mat_vec};

/// A pinhole camera and where it sits in the velodyne frame.
#[derive(Debug, Clone)]
pub struct Camera {
    /// Image columns.
    pub width: u32,
    /// Image rows.
    pub height: u32,
    k: M3,
    k_inv: M3,
    /// Rotation velodyne -> camera 2.
    r: M3,
    r_inv: M3,
    /// Translation velodyne -> camera 2 (`Tr`'s translation plus camera 2's offset).
    t: [f64; 3],
    centre_velo: [f64; 3],
}

impl Camera {
    /// The camera of P2 (3x4 row-major) and Tr (3x4 row-major, velodyne to camera 0).
    pub fn new(
        p2: &[f64; 12],
        tr: &[f64; 12],
        width: u32,
        height: u32,
    ) -> Result<Camera, SynthError> {
        if width == 0 || height == 0 {
            return Err(SynthError::Calibration(format!(
                "image size {width}x{height} has no pixels"
            )));
        }
        let m: M3 = [
            [p2[0], p2[1], p2[2]],
            [p2[4], p2[5], p2[6]],
            [p2[8], p2[9], p2[10]],
        ];
        if m[2][0].abs() > 1e-6 || m[2][1].abs() > 1e-6 || (m[2][2] - 1.0).abs() > 1e-6 {
            return Err(SynthError::Calibration(format!(
                "P2's third row must be (0 0 1 tz) for a rectified camera, found ({} {} {})",
                m[2][0], m[2][1], m[2][2]
            )));
        }
        if !(m[0][0] > 0.0 && m[1][1] > 0.0) {
            return Err(SynthError::Calibration(format!(
                "P2 focal lengths must be positive, found fx={} fy={}",
                m[0][0], m[1][1]
            )));
        }
        let k_inv =
            inv3(&m).ok_or_else(|| SynthError::Calibration("P2's 3x3 block is singular".into()))?;
        let t2 = mat_vec(&k_inv, [p2[3], p2[7], p2[11]]);
        let r: M3 = [
            [tr[0], tr[1], tr[2]],
            [tr[4], tr[5], tr[6]],
            [tr[8], tr[9], tr[10]],
        ];
        if (det3(&r) - 1.0).abs() > 1e-3 {
            return Err(SynthError::Calibration(format!(
                "Tr's rotation must be a rotation (det 1), found det {}",
                det3(&r)
            )));
        }
        let r_inv =
            inv3(&r).ok_or_else(|| SynthError::Calibration("Tr's rotation is singular".into()))?;
        let t = [tr[3] + t2[0], tr[7] + t2[1], tr[11] + t2[2]];
        let c = mat_vec(&r_inv, t);
        Ok(Camera {
            width,
            height,
            k: m,
            k_inv,
            r,
            r_inv,
            t,
            centre_velo: [-c[0], -c[1], -c[2]],
        })
    }

    /// Horizontal focal length in pixels.
    pub fn fx(&self) -> f64 {
        self.k[0][0]
    }

    /// The optical centre in the velodyne frame.
    pub fn centre_velo(&self) -> [f64; 3] {
        self.centre_velo
    }

    /// The velodyne-frame direction of the ray through image point (u, v), scaled so that
    /// moving one unit along it increases the camera-frame depth by one metre.
    #[inline]
    pub fn ray_velo(&self, u: f64, v: f64) -> [f64; 3] {
        let d = mat_vec(&self.k_inv, [u, v, 1.0]);
        let d = [d[0] / d[2], d[1] / d[2], 1.0];
        mat_vec(&self.r_inv, d)
    }

    /// A velodyne point in the camera-2 frame.
    #[inline]
    pub fn cam_from_velo(&self, p: [f64; 3]) -> [f64; 3] {
        let q = mat_vec(&self.r, p);
        [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]]
    }

    /// `K (R p + t)`: the homogeneous image point (u z, v z, z) of a velodyne point.
    #[inline]
    pub fn image_from_velo(&self, p: [f64; 3]) -> [f64; 3] {
        mat_vec(&self.k, self.cam_from_velo(p))
    }

    /// The image point (u, v) and depth z of a velodyne point; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64, f64)> {
        let c = self.cam_from_velo(p);
        if c[2] <= 1e-6 {
            return None;
        }
        let q = mat_vec(&self.k, c);
        Some((q[0] / q[2], q[1] / q[2], c[2]))
    }

    /// The velodyne point at depth z on the ray of pixel (u, v) (back-projection).
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        let d = self.ray_velo(u, v);
        [
            self.centre_velo[0] + z * d[0],
            self.centre_velo[1] + z * d[1],
            self.centre_velo[2] + z * d[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proood_formats::calib::{Calib, project};

    #[test]
    fn rays_agree_with_the_kitti_projection() {
        let c = Calib::kitti_odometry_00();
        let cam = Camera::new(&c.p[2], &c.tr, 1226, 370).unwrap();
        let m = c.cam2_from_velo();
        for p in [[12.0, 3.0, -1.0], [40.0, -8.0, 1.5], [5.0, 0.2, -1.6]] {
            let (u, v, z) = project(&m, p);
            let (u2, v2, z2) = cam.project(p).unwrap();
            assert!(
                (u - u2).abs() < 1e-6 && (v - v2).abs() < 1e-6 && (z - z2).abs() < 1e-9,
                "{u} {v} {z} vs {u2} {v2} {z2}"
            );
            let back = cam.back_project(u, v, z);
            for a in 0..3 {
                assert!((back[a] - p[a]).abs() < 1e-6, "{back:?} vs {p:?}");
            }
        }
        // The optical centre projects nowhere and sits ~0.27 m ahead of the velodyne.
        let o = cam.centre_velo();
        assert!(
            (o[0] - 0.27).abs() < 0.03 && o[1].abs() < 0.1 && (o[2] + 0.08).abs() < 0.05,
            "{o:?}"
        );
        assert!(cam.project(o).is_none());
    }

    #[test]
    fn bad_calibrations_are_refused() {
        let c = Calib::kitti_odometry_00();
        let mut p2 = c.p[2];
        p2[10] = 0.0;
        assert!(
            Camera::new(&p2, &c.tr, 10, 10)
                .unwrap_err()
                .to_string()
                .contains("third row")
        );
        let mut tr = c.tr;
        tr[0] = 5.0;
        assert!(
            Camera::new(&c.p[2], &tr, 10, 10)
                .unwrap_err()
                .to_string()
                .contains("det")
        );
        assert!(Camera::new(&c.p[2], &c.tr, 0, 10).is_err());
    }
}
