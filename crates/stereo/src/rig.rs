//! The stereo rig of a KITTI calibration: cameras 2 (left) and 3 (right) are rectified, so
//! P2 and P3 share K and differ in the first row's last entry, `P_i[0][3] = -f b_i` with
//! `b_i` the camera's x offset in the rectified frame of camera 0. The focal length is
//! `f = P2[0][0]`, the baseline `B = (P2[0][3] - P3[0][3]) / f` (KITTI: 0.532 m, camera 3
//! to the right of camera 2), and a left pixel of disparity d lies at depth `f B / d`.

use crate::StereoError;

/// Focal length and baseline of a rectified pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoRig {
    /// Horizontal focal length, pixels.
    pub focal: f64,
    /// Distance of the right camera to the right of the left one, metres.
    pub baseline: f64,
}

impl StereoRig {
    /// The rig of the 3 x 4 projections `p2` (left) and `p3` (right), row-major; an error
    /// says which entry does not fit a rectified pair with the right camera to the right.
    pub fn from_projections(p2: &[f64; 12], p3: &[f64; 12]) -> Result<StereoRig, StereoError> {
        let f = p2[0];
        if !(f.is_finite() && f > 0.0) {
            return Err(StereoError::Rig(format!(
                "P2's focal length P2[0][0] = {f} must be positive"
            )));
        }
        let tol = 1e-3 * f;
        for (i, what) in [
            (0, "focal length [0][0]"),
            (1, "skew [0][1]"),
            (2, "principal point [0][2]"),
            (5, "focal length [1][1]"),
            (6, "principal point [1][2]"),
        ] {
            if (p3[i] - p2[i]).abs() > tol {
                return Err(StereoError::Rig(format!(
                    "P2 and P3 are not a rectified pair: their {what} differ ({} vs {}); rectify the images and give their projections",
                    p2[i], p3[i]
                )));
            }
        }
        let baseline = (p2[3] - p3[3]) / f;
        if !(baseline.is_finite() && baseline > 1e-3) {
            return Err(StereoError::Rig(format!(
                "P3 is not to the right of P2: the baseline (P2[0][3] - P3[0][3]) / P2[0][0] = {baseline} m must be positive (P3 is the right camera, image_3)"
            )));
        }
        Ok(StereoRig { focal: f, baseline })
    }

    /// Disparity levels that reach from infinity to `min_depth` metres: `f B / min_depth`
    /// rounded up, plus two (the best disparity must lie below the last level, which is
    /// refused as "nearer than the range"), rounded up to a multiple of 16 (at least 16).
    /// More than [`crate::MAX_DISPARITIES`] is refused by the matcher.
    pub fn disparities_for(&self, min_depth: f64) -> usize {
        let d = (self.focal * self.baseline / min_depth.max(1e-3))
            .ceil()
            .min(1e6) as usize
            + 2;
        d.div_ceil(16).saturating_mul(16).max(16)
    }

    /// The depth of disparity `d` in metres; 0 for an invalid or non-positive disparity and
    /// for depths beyond `max_depth`.
    #[inline]
    pub fn depth(&self, d: f32, max_depth: f32) -> f32 {
        if d.is_nan() || d <= 0.0 {
            return 0.0;
        }
        let z = (self.focal * self.baseline / f64::from(d)) as f32;
        if z > max_depth { 0.0 } else { z }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// P2 and P3 of KITTI odometry sequence 00.
    fn kitti() -> ([f64; 12], [f64; 12]) {
        let c = proood_formats::calib::Calib::kitti_odometry_00();
        (c.p[2], c.p[3])
    }

    #[test]
    fn kitti_rig() {
        let (p2, p3) = kitti();
        let r = StereoRig::from_projections(&p2, &p3).unwrap();
        assert!((r.baseline - 0.5323).abs() < 1e-3, "{r:?}");
        assert_eq!(
            r.disparities_for(3.0),
            144,
            "128 px for 3 m, + 2, to a multiple of 16"
        );
        assert_eq!(r.disparities_for(2.5), 160);
        assert_eq!(r.disparities_for(2.0), 208);
        assert_eq!(r.disparities_for(0.1), 3840);
        assert!((r.depth(38.27, 80.0) - 10.0).abs() < 0.01);
        assert_eq!(r.depth(INVALID_D, 80.0), 0.0);
        assert_eq!(r.depth(0.0, 80.0), 0.0);
        assert_eq!(r.depth(1.0, 80.0), 0.0, "beyond 80 m");
        // Swapped cameras, or another principal point, are refused.
        assert!(
            StereoRig::from_projections(&p3, &p2)
                .unwrap_err()
                .to_string()
                .contains("not to the right")
        );
        let mut shifted = p3;
        shifted[2] += 20.0;
        assert!(
            StereoRig::from_projections(&p2, &shifted)
                .unwrap_err()
                .to_string()
                .contains("principal point")
        );
    }

    const INVALID_D: f32 = crate::INVALID;
}
