//! The image-space 2D box of a velodyne-frame axis-aligned 3D box, for 2D labelling tools:
//! the 8 corners projected through `image_from_velo = P2 @ [Tr; 0 0 0 1]`
//! (`proood_formats::calib::Calib::cam2_from_velo`). Corners behind the near plane
//! (camera depth < [`NEAR_M`]) are replaced by the points where the box's 12 edges cross
//! that plane, so a box partly behind the camera gets the box of its visible part. The
//! result is clipped to the image; `None` when the box is wholly behind the camera or
//! outside the image.

use proood_formats::calib::Mat34;

/// Near plane in metres of camera depth.
pub const NEAR_M: f64 = 0.1;

/// A 2D box in pixels: columns `u_min..u_max`, rows `v_min..v_max` (continuous pixel
/// coordinates, 0 = the image's left/top edge).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageBox {
    /// Left edge.
    pub u_min: f64,
    /// Top edge.
    pub v_min: f64,
    /// Right edge.
    pub u_max: f64,
    /// Bottom edge.
    pub v_max: f64,
}

fn depth(m: &Mat34, p: [f64; 3]) -> f64 {
    m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11]
}

/// The 2D box of the 3D box `min..max` (velodyne metres) in an image of `size` (width,
/// height) pixels.
pub fn image_box(
    image_from_velo: &Mat34,
    min: [f64; 3],
    max: [f64; 3],
    size: (u32, u32),
) -> Option<ImageBox> {
    let corner = |i: usize| -> [f64; 3] {
        [
            if i & 4 != 0 { max[0] } else { min[0] },
            if i & 2 != 0 { max[1] } else { min[1] },
            if i & 1 != 0 { max[2] } else { min[2] },
        ]
    };
    let mut points: Vec<[f64; 3]> = Vec::with_capacity(20);
    for i in 0..8 {
        let p = corner(i);
        if depth(image_from_velo, p) >= NEAR_M {
            points.push(p);
        }
    }
    if points.len() < 8 {
        // Edges join corners differing in one bit.
        for i in 0..8usize {
            for bit in [1usize, 2, 4] {
                let j = i | bit;
                if j == i {
                    continue;
                }
                let (a, b) = (corner(i), corner(j));
                let (da, db) = (depth(image_from_velo, a), depth(image_from_velo, b));
                if (da < NEAR_M) != (db < NEAR_M) {
                    let t = (NEAR_M - da) / (db - da);
                    points.push([
                        a[0] + t * (b[0] - a[0]),
                        a[1] + t * (b[1] - a[1]),
                        a[2] + t * (b[2] - a[2]),
                    ]);
                }
            }
        }
    }
    if points.is_empty() {
        return None;
    }
    let (mut u0, mut v0, mut u1, mut v1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for p in points {
        let (u, v, _) = proood_formats::calib::project(image_from_velo, p);
        u0 = u0.min(u);
        v0 = v0.min(v);
        u1 = u1.max(u);
        v1 = v1.max(v);
    }
    let (w, h) = (f64::from(size.0), f64::from(size.1));
    let b = ImageBox {
        u_min: u0.max(0.0),
        v_min: v0.max(0.0),
        u_max: u1.min(w),
        v_max: v1.min(h),
    };
    if !(b.u_min < b.u_max && b.v_min < b.v_max) {
        return None;
    }
    Some(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera looking along velodyne +x: u = 100 - 100 y / x + 50, v = 100 - 100 z / x + 50.
    fn camera() -> Mat34 {
        [
            50.0, -100.0, 0.0, 0.0, 50.0, 0.0, -100.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        ]
    }

    #[test]
    fn box_in_front_projects_to_its_corner_extremes() {
        // x in [2, 4], y in [-1, 1], z in [0, 1]: u = 50 - 100 y / x, v = 50 - 100 z / x.
        let b = image_box(&camera(), [2.0, -1.0, 0.0], [4.0, 1.0, 1.0], (1000, 1000)).unwrap();
        assert!((b.u_min - 0.0).abs() < 1e-9 && (b.u_max - 100.0).abs() < 1e-9);
        assert!((b.v_min - 0.0).abs() < 1e-9 && (b.v_max - 50.0).abs() < 1e-9);
        // Clipped to a 80 x 40 image.
        let c = image_box(&camera(), [2.0, -1.0, 0.0], [4.0, 1.0, 1.0], (80, 40)).unwrap();
        assert_eq!((c.u_max, c.v_max), (80.0, 40.0));
    }

    #[test]
    fn box_behind_or_outside_is_none_and_a_straddling_box_is_cut_at_the_near_plane() {
        assert!(image_box(&camera(), [-4.0, -1.0, 0.0], [-2.0, 1.0, 1.0], (1000, 1000)).is_none());
        assert!(
            image_box(
                &camera(),
                [2.0, -100.0, 0.0],
                [4.0, -90.0, 1.0],
                (1000, 1000)
            )
            .is_none()
        );
        // x in [-1, 1]: the visible part starts at x = 0.1, where y = 0.1 gives u = -50.
        let b = image_box(&camera(), [-1.0, 0.1, 0.0], [1.0, 0.2, 0.1], (1000, 1000)).unwrap();
        assert_eq!(b.u_min, 0.0);
        assert!((b.v_max - 50.0).abs() < 1e-9 && (b.v_min - 0.0).abs() < 1e-9);
    }
}
