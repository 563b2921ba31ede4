//! Solid primitives in an object's local frame (x forward, y left, z up from the ground
//! under the object) and the placed object that owns a list of them. A voxel belongs to an
//! object when its centre lies inside one of the object's parts; the first part that
//! contains it gives the voxel its cell (so parts listed first win where parts overlap).

use crate::material::Cell;
use crate::math::V3;
use crate::noise::{value2, value3};

/// Thin parts are thickened to at least this half-width so that voxelising them at 0.2 m
/// (centre sampling) never leaves holes: a line's nearest voxel centre is at most
/// 0.1 * sqrt(2) = 0.141 m away.
pub const MIN_HALF: f32 = 0.145;

/// A solid in an object's local frame. Field names: `c` centre, `h` half extents, `r`
/// radius (or radii), `base` bottom centre, `a`/`b` end points (capsules) or half axes
/// (sheets), `amp` relative noise amplitude, `freq` noise frequency, `salt` noise key.
#[derive(Debug, Clone)]
#[allow(missing_docs)]
pub enum Shape {
    /// Axis-aligned box: centre and half extents.
    Box { c: V3, h: V3 },
    /// Oriented box: centre, half extents along the three orthonormal `axes`.
    OBox { c: V3, h: V3, axes: [V3; 3] },
    /// Vertical cylinder standing on `base` (x, y centre; z bottom).
    CylZ { base: V3, r: f32, height: f32 },
    /// Cylinder along local y (wheels seen from the side).
    CylY { c: V3, r: f32, half_len: f32 },
    /// Cylinder along local x (round sign plates facing the traffic).
    CylX { c: V3, r: f32, half_len: f32 },
    /// Ellipsoid with radii `r`.
    Ellipsoid { c: V3, r: V3 },
    /// An ellipsoid whose surface is displaced by value noise (crowns, bushes, blobs).
    Blob {
        c: V3,
        r: V3,
        amp: f32,
        freq: f32,
        salt: u64,
    },
    /// All points within `r` of the segment a-b.
    Capsule { a: V3, b: V3, r: f32 },
    /// A flat, irregular sheet lying on the ground (clothing, tarpaulins): outline an
    /// ellipse of half axes (a, b) with a noisy rim; thickness between 0.6 and 1.4 `thick`.
    Sheet {
        c: V3,
        a: f32,
        b: f32,
        thick: f32,
        amp: f32,
        salt: u64,
    },
    /// A box whose top and sides are displaced by noise (hedges).
    Hedge { c: V3, h: V3, amp: f32, salt: u64 },
}

impl Shape {
    /// True when local point `p` is inside.
    pub fn contains(&self, p: V3) -> bool {
        match *self {
            Shape::Box { c, h } => {
                (p.x - c.x).abs() <= h.x && (p.y - c.y).abs() <= h.y && (p.z - c.z).abs() <= h.z
            }
            Shape::OBox { c, h, axes } => {
                let d = p - c;
                d.dot(axes[0]).abs() <= h.x
                    && d.dot(axes[1]).abs() <= h.y
                    && d.dot(axes[2]).abs() <= h.z
            }
            Shape::CylZ { base, r, height } => {
                let (dx, dy) = (p.x - base.x, p.y - base.y);
                p.z >= base.z && p.z <= base.z + height && dx * dx + dy * dy <= r * r
            }
            Shape::CylY { c, r, half_len } => {
                let (dx, dz) = (p.x - c.x, p.z - c.z);
                (p.y - c.y).abs() <= half_len && dx * dx + dz * dz <= r * r
            }
            Shape::CylX { c, r, half_len } => {
                let (dy, dz) = (p.y - c.y, p.z - c.z);
                (p.x - c.x).abs() <= half_len && dy * dy + dz * dz <= r * r
            }
            Shape::Ellipsoid { c, r } => {
                let d = p - c;
                (d.x / r.x).powi(2) + (d.y / r.y).powi(2) + (d.z / r.z).powi(2) <= 1.0
            }
            Shape::Blob {
                c,
                r,
                amp,
                freq,
                salt,
            } => {
                let d = p - c;
                let s = (d.x / r.x).powi(2) + (d.y / r.y).powi(2) + (d.z / r.z).powi(2);
                if s > (1.0 + amp) * (1.0 + amp) {
                    return false;
                }
                let n = value3([d.x * freq, d.y * freq, d.z * freq], salt) - 0.5;
                s.sqrt() <= 1.0 + 2.0 * amp * n
            }
            Shape::Capsule { a, b, r } => {
                let ab = b - a;
                let l2 = ab.dot(ab);
                let t = if l2 > 0.0 {
                    ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let q = a + ab * t - p;
                q.dot(q) <= r * r
            }
            Shape::Sheet {
                c,
                a,
                b,
                thick,
                amp,
                salt,
            } => {
                let d = p - c;
                let e = ((d.x / a).powi(2) + (d.y / b).powi(2)).sqrt();
                if e > 1.0 + amp || d.z < 0.0 {
                    return false;
                }
                let rim = 1.0 + 2.0 * amp * (value2(d.x * 2.5, d.y * 2.5, salt) - 0.5);
                let top = thick * (0.6 + 0.8 * value2(d.x * 1.7 + 11.0, d.y * 1.7, salt));
                e <= rim && d.z <= top
            }
            Shape::Hedge { c, h, amp, salt } => {
                let d = p - c;
                if d.x.abs() > h.x || d.z < -h.z {
                    return false;
                }
                let side = h.y * (1.0 + 2.0 * amp * (value2(d.x * 1.3, d.z * 1.3, salt) - 0.5));
                let top = h.z
                    * (1.0 + 2.0 * amp * (value2(d.x * 0.9, d.y * 0.9 + 5.0, salt ^ 0x55) - 0.5));
                d.y.abs() <= side && d.z <= top
            }
        }
    }

    /// The same shape moved up by `dz`.
    pub fn lifted(&self, dz: f32) -> Shape {
        let up = V3::new(0.0, 0.0, dz);
        let mut s = self.clone();
        match &mut s {
            Shape::Box { c, .. }
            | Shape::OBox { c, .. }
            | Shape::CylY { c, .. }
            | Shape::CylX { c, .. }
            | Shape::Ellipsoid { c, .. }
            | Shape::Blob { c, .. }
            | Shape::Sheet { c, .. }
            | Shape::Hedge { c, .. } => *c = *c + up,
            Shape::CylZ { base, .. } => *base = *base + up,
            Shape::Capsule { a, b, .. } => {
                *a = *a + up;
                *b = *b + up;
            }
        }
        s
    }

    /// A local bounding box (min, max) containing every point of the shape.
    pub fn bounds(&self) -> (V3, V3) {
        match *self {
            Shape::Box { c, h } => (c - h, c + h),
            Shape::OBox { c, h, axes } => {
                let e = V3::new(
                    h.x * axes[0].x.abs() + h.y * axes[1].x.abs() + h.z * axes[2].x.abs(),
                    h.x * axes[0].y.abs() + h.y * axes[1].y.abs() + h.z * axes[2].y.abs(),
                    h.x * axes[0].z.abs() + h.y * axes[1].z.abs() + h.z * axes[2].z.abs(),
                );
                (c - e, c + e)
            }
            Shape::CylZ { base, r, height } => (
                V3::new(base.x - r, base.y - r, base.z),
                V3::new(base.x + r, base.y + r, base.z + height),
            ),
            Shape::CylY { c, r, half_len } => {
                (c - V3::new(r, half_len, r), c + V3::new(r, half_len, r))
            }
            Shape::CylX { c, r, half_len } => {
                (c - V3::new(half_len, r, r), c + V3::new(half_len, r, r))
            }
            Shape::Ellipsoid { c, r } => (c - r, c + r),
            Shape::Blob { c, r, amp, .. } => (c - r * (1.0 + amp), c + r * (1.0 + amp)),
            Shape::Capsule { a, b, r } => (a.min(b) - V3::splat(r), a.max(b) + V3::splat(r)),
            Shape::Sheet {
                c,
                a,
                b,
                thick,
                amp,
                ..
            } => (
                V3::new(c.x - a * (1.0 + amp), c.y - b * (1.0 + amp), c.z),
                V3::new(
                    c.x + a * (1.0 + amp),
                    c.y + b * (1.0 + amp),
                    c.z + 1.4 * thick,
                ),
            ),
            Shape::Hedge { c, h, amp, .. } => (
                c - V3::new(h.x, h.y * (1.0 + amp), h.z),
                c + V3::new(h.x, h.y * (1.0 + amp), h.z * (1.0 + amp)),
            ),
        }
    }
}

/// A shape with the cell it paints.
#[derive(Debug, Clone)]
pub struct Part {
    /// The solid.
    pub shape: Shape,
    /// The cell of its voxels.
    pub cell: Cell,
}

impl Part {
    /// A part.
    pub fn new(shape: Shape, cell: Cell) -> Part {
        Part { shape, cell }
    }
}

/// How high `parts` reach above their local z = 0 (0 for nothing above it).
pub fn top_of(parts: &[Part]) -> f32 {
    parts
        .iter()
        .map(|q| q.shape.bounds().1.z)
        .fold(0.0f32, f32::max)
}

/// What an object is (for placement rules and the summary).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A building.
    Building,
    /// Trees, bushes, hedges.
    Plant,
    /// Fences and garden walls.
    Fence,
    /// Street lamps and sign posts.
    Pole,
    /// Cars, trucks, buses, trailers.
    Vehicle,
    /// Parked bicycles and motorcycles.
    TwoWheeler,
    /// Pedestrians.
    Person,
    /// Bicyclists and motorcyclists.
    Rider,
    /// A planted anomaly.
    Anomaly,
}

/// An object placed in the world: parts in its local frame, a position (x, y of the local
/// origin; z of the ground it stands on) and a heading.
#[derive(Debug, Clone)]
pub struct Object {
    /// What it is.
    pub kind: Kind,
    /// World position of the local origin.
    pub pos: V3,
    /// Heading about z, radians.
    pub yaw: f32,
    cos: f32,
    sin: f32,
    /// Its parts; the first part containing a point wins.
    pub parts: Vec<Part>,
    lo: V3,
    hi: V3,
}

impl Object {
    /// An object of `parts` at `pos` with heading `yaw`.
    pub fn new(kind: Kind, pos: V3, yaw: f32, parts: Vec<Part>) -> Object {
        let mut lo = V3::splat(f32::INFINITY);
        let mut hi = V3::splat(f32::NEG_INFINITY);
        for p in &parts {
            let (a, b) = p.shape.bounds();
            lo = lo.min(a);
            hi = hi.max(b);
        }
        if parts.is_empty() {
            lo = V3::splat(0.0);
            hi = V3::splat(0.0);
        }
        Object {
            kind,
            pos,
            yaw,
            cos: yaw.cos(),
            sin: yaw.sin(),
            parts,
            lo,
            hi,
        }
    }

    /// The local bounding box.
    pub fn local_bounds(&self) -> (V3, V3) {
        (self.lo, self.hi)
    }

    /// The world-frame axis-aligned bounding box.
    pub fn world_bounds(&self) -> (V3, V3) {
        let mut lo = V3::splat(f32::INFINITY);
        let mut hi = V3::splat(f32::NEG_INFINITY);
        for &(x, y) in &[
            (self.lo.x, self.lo.y),
            (self.hi.x, self.lo.y),
            (self.lo.x, self.hi.y),
            (self.hi.x, self.hi.y),
        ] {
            let w = V3::new(x, y, 0.0).rot_z(self.cos, self.sin) + self.pos;
            lo = lo.min(w);
            hi = hi.max(w);
        }
        lo.z = self.pos.z + self.lo.z;
        hi.z = self.pos.z + self.hi.z;
        (lo, hi)
    }

    /// The cell at world point `p`, if the object occupies it.
    #[inline]
    pub fn sample(&self, p: V3) -> Option<Cell> {
        let d = p - self.pos;
        let q = V3::new(
            self.cos * d.x + self.sin * d.y,
            -self.sin * d.x + self.cos * d.y,
            d.z,
        );
        if q.x < self.lo.x
            || q.y < self.lo.y
            || q.z < self.lo.z
            || q.x > self.hi.x
            || q.y > self.hi.y
            || q.z > self.hi.z
        {
            return None;
        }
        self.parts
            .iter()
            .find(|part| part.shape.contains(q))
            .map(|part| part.cell)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::{Material, cell};

    #[test]
    fn primitives_contain_what_they_should() {
        let b = Shape::Box {
            c: V3::new(1.0, 0.0, 0.5),
            h: V3::new(0.5, 0.2, 0.5),
        };
        assert!(b.contains(V3::new(1.4, 0.1, 0.9)) && !b.contains(V3::new(1.6, 0.0, 0.5)));
        let cz = Shape::CylZ {
            base: V3::new(0.0, 0.0, 0.0),
            r: 0.3,
            height: 2.0,
        };
        assert!(
            cz.contains(V3::new(0.2, 0.2, 1.0))
                && !cz.contains(V3::new(0.25, 0.25, 1.0))
                && !cz.contains(V3::new(0.0, 0.0, 2.1))
        );
        let cap = Shape::Capsule {
            a: V3::new(0.0, 0.0, 0.0),
            b: V3::new(1.0, 0.0, 0.0),
            r: 0.1,
        };
        assert!(
            cap.contains(V3::new(0.5, 0.09, 0.0))
                && cap.contains(V3::new(1.05, 0.0, 0.0))
                && !cap.contains(V3::new(0.5, 0.11, 0.0))
        );
        let rot = std::f32::consts::FRAC_1_SQRT_2;
        let ob = Shape::OBox {
            c: V3::splat(0.0),
            h: V3::new(1.0, 0.1, 0.1),
            axes: [
                V3::new(rot, rot, 0.0),
                V3::new(-rot, rot, 0.0),
                V3::new(0.0, 0.0, 1.0),
            ],
        };
        assert!(ob.contains(V3::new(0.6, 0.6, 0.0)) && !ob.contains(V3::new(0.6, -0.6, 0.0)));
        // Every shape's points lie within its bounds.
        let shapes = [
            Shape::Blob {
                c: V3::splat(0.0),
                r: V3::new(1.0, 0.5, 0.8),
                amp: 0.3,
                freq: 2.0,
                salt: 1,
            },
            Shape::Sheet {
                c: V3::splat(0.0),
                a: 0.8,
                b: 0.5,
                thick: 0.2,
                amp: 0.3,
                salt: 2,
            },
            Shape::Hedge {
                c: V3::splat(0.0),
                h: V3::new(2.0, 0.5, 0.7),
                amp: 0.2,
                salt: 3,
            },
            ob,
        ];
        for s in &shapes {
            let (lo, hi) = s.bounds();
            for i in 0..20_000 {
                let p = V3::new(
                    ((i * 7919) % 97) as f32 / 24.0 - 2.0,
                    ((i * 104_729) % 89) as f32 / 22.0 - 2.0,
                    ((i * 31) % 83) as f32 / 20.0 - 2.0,
                );
                if s.contains(p) {
                    assert!(
                        p.x >= lo.x
                            && p.y >= lo.y
                            && p.z >= lo.z
                            && p.x <= hi.x
                            && p.y <= hi.y
                            && p.z <= hi.z,
                        "{s:?} {p:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn objects_rotate_and_first_part_wins() {
        let a = cell(Material::Car, 1);
        let b = cell(Material::Car, 2);
        let o = Object::new(
            Kind::Vehicle,
            V3::new(10.0, 5.0, -1.6),
            std::f32::consts::FRAC_PI_2,
            vec![
                Part::new(
                    Shape::Box {
                        c: V3::new(1.0, 0.0, 0.5),
                        h: V3::new(0.2, 0.2, 0.5),
                    },
                    a,
                ),
                Part::new(
                    Shape::Box {
                        c: V3::new(0.0, 0.0, 0.5),
                        h: V3::new(2.0, 0.5, 0.5),
                    },
                    b,
                ),
            ],
        );
        // Local +x points to world +y after a quarter turn.
        assert_eq!(o.sample(V3::new(10.0, 6.0, -1.0)), Some(a));
        assert_eq!(o.sample(V3::new(10.0, 4.0, -1.0)), Some(b));
        assert_eq!(o.sample(V3::new(11.0, 5.0, -1.0)), None);
        let (lo, hi) = o.world_bounds();
        assert!(
            (lo.x - 9.5).abs() < 1e-5 && (hi.y - 7.0).abs() < 1e-5 && (lo.z + 1.6).abs() < 1e-6
        );
    }
}
