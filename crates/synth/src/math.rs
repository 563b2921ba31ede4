//! Small vector maths: an f32 3-vector for voxel work, 3x3 matrices and the planar vehicle
//! pose (x, y, yaw) with its transforms, in f64 where poses are written to files.

use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector of f32.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct V3 {
    /// x (forward in the street frame).
    pub x: f32,
    /// y (left).
    pub y: f32,
    /// z (up).
    pub z: f32,
}

impl V3 {
    /// (x, y, z).
    #[inline]
    pub const fn new(x: f32, y: f32, z: f32) -> V3 {
        V3 { x, y, z }
    }

    /// The same value in all three components.
    #[inline]
    pub const fn splat(v: f32) -> V3 {
        V3 { x: v, y: v, z: v }
    }

    /// Dot product.
    #[inline]
    pub fn dot(self, o: V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// Cross product.
    #[inline]
    pub fn cross(self, o: V3) -> V3 {
        V3::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    /// Euclidean length.
    #[inline]
    pub fn len(self) -> f32 {
        self.dot(self).sqrt()
    }

    /// Unit vector (zero stays zero).
    #[inline]
    pub fn normalized(self) -> V3 {
        let l = self.len();
        if l > 0.0 { self * (1.0 / l) } else { self }
    }

    /// Component-wise product.
    #[inline]
    pub fn mul_elem(self, o: V3) -> V3 {
        V3::new(self.x * o.x, self.y * o.y, self.z * o.z)
    }

    /// Component-wise minimum.
    #[inline]
    pub fn min(self, o: V3) -> V3 {
        V3::new(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }

    /// Component-wise maximum.
    #[inline]
    pub fn max(self, o: V3) -> V3 {
        V3::new(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }

    /// Component `axis` (0 = x, 1 = y, 2 = z).
    #[inline]
    pub fn get(self, axis: usize) -> f32 {
        match axis {
            0 => self.x,
            1 => self.y,
            _ => self.z,
        }
    }

    /// As an array.
    #[inline]
    pub fn to_array(self) -> [f32; 3] {
        [self.x, self.y, self.z]
    }

    /// From an array.
    #[inline]
    pub fn from_array(a: [f32; 3]) -> V3 {
        V3::new(a[0], a[1], a[2])
    }

    /// Rotation about z by an angle with the given cosine and sine.
    #[inline]
    pub fn rot_z(self, c: f32, s: f32) -> V3 {
        V3::new(c * self.x - s * self.y, s * self.x + c * self.y, self.z)
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl Sub for V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl Mul<f32> for V3 {
    type Output = V3;
    #[inline]
    fn mul(self, s: f32) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
}

impl Neg for V3 {
    type Output = V3;
    #[inline]
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}

/// A 3x3 matrix, row-major.
pub type M3 = [[f64; 3]; 3];

/// `m @ v`.
#[inline]
pub fn mat_vec(m: &M3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// The determinant.
pub fn det3(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// The inverse, or `None` for a (near-)singular matrix.
pub fn inv3(m: &M3) -> Option<M3> {
    let d = det3(m);
    if !d.is_finite() || d.abs() < 1e-12 {
        return None;
    }
    let c =
        |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    Some([
        [c(1, 1, 2, 2) / d, -c(0, 1, 2, 2) / d, c(0, 1, 1, 2) / d],
        [-c(1, 0, 2, 2) / d, c(0, 0, 2, 2) / d, -c(0, 0, 1, 2) / d],
        [c(1, 0, 2, 1) / d, -c(0, 0, 2, 1) / d, c(0, 0, 1, 1) / d],
    ])
}

/// A 4x4 rigid transform, row-major.
pub type M4 = [[f64; 4]; 4];

/// `a @ b`.
pub fn mat4_mul(a: &M4, b: &M4) -> M4 {
    let mut out = [[0.0; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            out[r][c] = (0..4).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    out
}

/// A 3x4 row-major matrix as a 4x4 with the row (0 0 0 1) appended.
pub fn mat4_from_34(m: &[f64; 12]) -> M4 {
    [
        [m[0], m[1], m[2], m[3]],
        [m[4], m[5], m[6], m[7]],
        [m[8], m[9], m[10], m[11]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// The top three rows of a 4x4 as a 3x4 row-major matrix.
pub fn mat34_from_4(m: &M4) -> [f64; 12] {
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..4 {
            out[r * 4 + c] = m[r][c];
        }
    }
    out
}

/// The inverse of an affine 4x4 (general 3x3 block), or `None` if singular.
pub fn inv_affine(m: &M4) -> Option<M4> {
    let r = [
        [m[0][0], m[0][1], m[0][2]],
        [m[1][0], m[1][1], m[1][2]],
        [m[2][0], m[2][1], m[2][2]],
    ];
    let ri = inv3(&r)?;
    let t = mat_vec(&ri, [m[0][3], m[1][3], m[2][3]]);
    Some([
        [ri[0][0], ri[0][1], ri[0][2], -t[0]],
        [ri[1][0], ri[1][1], ri[1][2], -t[1]],
        [ri[2][0], ri[2][1], ri[2][2], -t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ])
}

/// The vehicle's planar pose in the street (world) frame: `world_from_velo(p) = R(yaw) p +
/// (x, y, 0)`. The velodyne stays at world height 0 (the road surface is 1.6 m below it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// World x of the velodyne, metres.
    pub x: f64,
    /// World y of the velodyne, metres.
    pub y: f64,
    /// Heading about z, radians (0 = along the street).
    pub yaw: f64,
}

impl Pose2 {
    /// The identity pose.
    pub const IDENTITY: Pose2 = Pose2 {
        x: 0.0,
        y: 0.0,
        yaw: 0.0,
    };

    /// A velodyne-frame point in the world frame.
    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw.sin_cos();
        [
            c * p[0] - s * p[1] + self.x,
            s * p[0] + c * p[1] + self.y,
            p[2],
        ]
    }

    /// A velodyne-frame direction in the world frame.
    #[inline]
    pub fn rotate(&self, d: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw.sin_cos();
        [c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]]
    }

    /// A world point in this pose's velodyne frame.
    #[inline]
    pub fn inverse_apply(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (p[0] - self.x, p[1] - self.y);
        [c * dx + s * dy, -s * dx + c * dy, p[2]]
    }

    /// `other` expressed in this pose's velodyne frame: `self.apply(rel.apply(p)) ==
    /// other.apply(p)`.
    pub fn relative(&self, other: &Pose2) -> Pose2 {
        let t = self.inverse_apply([other.x, other.y, 0.0]);
        Pose2 {
            x: t[0],
            y: t[1],
            yaw: other.yaw - self.yaw,
        }
    }

    /// As a 4x4 world-from-velodyne matrix.
    pub fn matrix(&self) -> M4 {
        let (s, c) = self.yaw.sin_cos();
        [
            [c, -s, 0.0, self.x],
            [s, c, 0.0, self.y],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trips_and_relative_composes() {
        let a = Pose2 {
            x: 3.0,
            y: -1.0,
            yaw: 0.3,
        };
        let b = Pose2 {
            x: 7.5,
            y: 0.4,
            yaw: -0.1,
        };
        let p = [1.0, 2.0, -0.5];
        let w = a.apply(p);
        let back = a.inverse_apply(w);
        for i in 0..3 {
            assert!((back[i] - p[i]).abs() < 1e-12);
        }
        let rel = a.relative(&b);
        let via = a.apply(rel.apply(p));
        let direct = b.apply(p);
        for i in 0..3 {
            assert!((via[i] - direct[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn inverses_are_inverses() {
        let m: M3 = [[2.0, 1.0, 0.0], [0.0, 1.0, 3.0], [1.0, 0.0, 1.0]];
        let i = inv3(&m).unwrap();
        for r in 0..3 {
            for c in 0..3 {
                let v: f64 = (0..3).map(|k| m[r][k] * i[k][c]).sum();
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(inv3(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
        let p = Pose2 {
            x: 1.0,
            y: 2.0,
            yaw: 0.7,
        }
        .matrix();
        let pi = inv_affine(&p).unwrap();
        let id = mat4_mul(&p, &pi);
        for r in 0..4 {
            for c in 0..4 {
                assert!((id[r][c] - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }
}
