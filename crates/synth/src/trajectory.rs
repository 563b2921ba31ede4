//! The ego vehicle's path: along the street (world +x) at about 1 m per frame with a slowly
//! varying speed, drifting gently within its lane (a sinusoidal lateral offset of at most
//! 0.35 m, the heading following the path's tangent). Defined for any frame index,
//! negative and beyond the sequence too, because visibility uses nearby virtual frames.
//! Also the KITTI `poses.txt` convention: camera-0 poses in the first frame's camera-0
//! coordinates.

use crate::math::{Pose2, inv_affine, mat4_from_34, mat4_mul, mat34_from_4};
use crate::rng::Rng;

/// A deterministic path along the street.
#[derive(Debug, Clone)]
pub struct Trajectory {
    speed: f64,
    speed_amp: f64,
    speed_w: f64,
    speed_phase: f64,
    lat_amp: f64,
    lat_k: f64,
    lat_phase: f64,
}

impl Trajectory {
    /// The path of stream `key`.
    pub fn new(key: u64) -> Trajectory {
        let mut r = Rng::new(key);
        Trajectory {
            speed: f64::from(r.range(0.9, 1.1)),
            speed_amp: f64::from(r.range(0.03, 0.12)),
            speed_w: f64::from(r.range(0.05, 0.2)),
            speed_phase: f64::from(r.range(0.0, std::f32::consts::TAU)),
            lat_amp: f64::from(r.range(0.08, 0.35)),
            lat_k: std::f64::consts::TAU / f64::from(r.range(60.0, 140.0)),
            lat_phase: f64::from(r.range(0.0, std::f32::consts::TAU)),
        }
    }

    /// Distance along the street at frame `t` (0 at frame 0, increasing).
    pub fn along(&self, t: f64) -> f64 {
        let (w, p) = (self.speed_w, self.speed_phase);
        self.speed * t - self.speed_amp / w * ((w * t + p).cos() - p.cos())
    }

    /// The velodyne pose at frame `t` in the world frame.
    pub fn pose(&self, t: i64) -> Pose2 {
        let x = self.along(t as f64);
        let y = self.lat_amp * ((self.lat_k * x + self.lat_phase).sin() - self.lat_phase.sin());
        let slope = self.lat_amp * self.lat_k * (self.lat_k * x + self.lat_phase).cos();
        Pose2 {
            x,
            y,
            yaw: slope.atan(),
        }
    }

    /// `poses.txt` rows for frames 0..n: camera-0 pose of frame i in the camera-0 frame of
    /// frame 0, `Tr W0^-1 Wi Tr^-1` with W the world-from-velodyne poses.
    pub fn kitti_poses(&self, n: usize, tr: &[f64; 12]) -> Vec<[f64; 12]> {
        let tr4 = mat4_from_34(tr);
        let Some(tr_inv) = inv_affine(&tr4) else {
            return vec![[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]; n];
        };
        let w0 = self.pose(0).matrix();
        let w0_inv = inv_affine(&w0).unwrap_or(w0);
        (0..n)
            .map(|i| {
                let wi = self.pose(i as i64).matrix();
                mat34_from_4(&mat4_mul(&mat4_mul(&tr4, &mat4_mul(&w0_inv, &wi)), &tr_inv))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proood_formats::calib::Calib;

    #[test]
    fn advances_about_a_metre_a_frame_and_stays_in_lane() {
        let t = Trajectory::new(42);
        let mut prev = t.pose(0);
        assert_eq!((prev.x, prev.y), (0.0, 0.0));
        for i in 1..300 {
            let p = t.pose(i);
            let step = p.x - prev.x;
            assert!((0.7..1.3).contains(&step), "step {step} at {i}");
            assert!(p.y.abs() < 0.75 && p.yaw.abs() < 0.05);
            prev = p;
        }
        assert!(t.pose(-5).x < 0.0);
    }

    #[test]
    fn kitti_poses_start_at_identity_and_move_along_camera_z() {
        let t = Trajectory::new(3);
        let tr = Calib::kitti_odometry_00().tr;
        let poses = t.kitti_poses(10, &tr);
        let id = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        for i in 0..12 {
            assert!((poses[0][i] - id[i]).abs() < 1e-9);
        }
        // Camera z is the driving direction: after 9 frames ~9 m forward, little sideways;
        // camera y follows Tr's slight pitch (its row 1, column 0 times the forward motion).
        let last = poses[9];
        let forward = t.pose(9).x - t.pose(0).x;
        assert!(
            (last[11] - forward).abs() < 0.1,
            "z {} vs {forward}",
            last[11]
        );
        assert!(last[3].abs() < 0.8, "{last:?}");
        assert!((last[7] - tr[4] * forward).abs() < 0.01, "{last:?}");
    }
}
