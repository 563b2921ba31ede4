//! Builders of the in-distribution objects, one function per kind, in the object's local
//! frame (x forward, y left, z up from the ground under it): vehicles with cabins, glass and
//! wheels; two-wheelers; pedestrians and riders; trees (trunk + noisy crown), bushes,
//! hedges; fences; buildings; street lamps and sign posts. Thin parts are kept at least
//! [`MIN_HALF`] thick so they survive voxelisation at 0.2 m.

use crate::material::{Cell, Material, cell, part};
use crate::math::V3;
use crate::rng::Rng;
use crate::shapes::{MIN_HALF, Part, Shape};

/// Number of vehicle paint colours (see the renderer's palette).
pub const PAINTS: usize = 16;

fn bx(c: V3, h: V3, cell: Cell) -> Part {
    Part::new(Shape::Box { c, h }, cell)
}

fn v(x: f32, y: f32, z: f32) -> V3 {
    V3::new(x, y, z)
}

fn wheel(x: f32, y: f32, r: f32, half: f32, c: Cell) -> Part {
    Part::new(
        Shape::CylY {
            c: v(x, y, r),
            r,
            half_len: half.max(MIN_HALF * 0.75),
        },
        c,
    )
}

fn tube(a: V3, b: V3, r: f32, c: Cell) -> Part {
    Part::new(
        Shape::Capsule {
            a,
            b,
            r: r.max(MIN_HALF),
        },
        c,
    )
}

/// A car: lower body, glass cabin with a roof, four wheels. Length 3.8-4.8 m.
pub fn car(rng: &mut Rng, m: Material) -> Vec<Part> {
    let l = rng.range(3.8, 4.8);
    let w = rng.range(1.65, 1.9);
    let h = rng.range(1.38, 1.62);
    let paint = rng.below(PAINTS) as u8;
    let body = cell(m, part::BODY | paint);
    let glass = cell(m, part::GLASS | paint);
    let tyre = cell(m, part::TYRE);
    let wx = l / 2.0 - 0.8;
    let cab_c = -0.1 * l;
    let cab_h = 0.27 * l;
    vec![
        wheel(wx, w / 2.0 - 0.15, 0.32, 0.15, tyre),
        wheel(wx, -(w / 2.0 - 0.15), 0.32, 0.15, tyre),
        wheel(-wx, w / 2.0 - 0.15, 0.32, 0.15, tyre),
        wheel(-wx, -(w / 2.0 - 0.15), 0.32, 0.15, tyre),
        bx(
            v(cab_c, 0.0, h - 0.1),
            v(cab_h - 0.1, w / 2.0 - 0.15, 0.1),
            body,
        ),
        bx(
            v(cab_c, 0.0, (0.95 + h) / 2.0),
            v(cab_h, w / 2.0 - 0.1, (h - 0.95) / 2.0),
            glass,
        ),
        bx(v(0.0, 0.0, 0.6), v(l / 2.0, w / 2.0, 0.35), body),
    ]
}

/// A truck: cab with windscreen, cargo box, chassis and three axles. Length 6.1-9.1 m.
pub fn truck(rng: &mut Rng, m: Material) -> Vec<Part> {
    let lc = 2.3;
    let lb = rng.range(3.5, 6.5);
    let l = lc + lb + 0.3;
    let w = 2.45;
    let hc = rng.range(2.7, 3.1);
    let hb = rng.range(3.0, 3.6);
    let paint = rng.below(PAINTS) as u8;
    let cargo_paint = if rng.chance(0.6) {
        0
    } else {
        rng.below(PAINTS) as u8
    };
    let body = cell(m, part::BODY | paint);
    let glass = cell(m, part::GLASS | paint);
    let cargo = cell(m, part::CARGO | cargo_paint);
    let tyre = cell(m, part::TYRE);
    let dark = cell(m, part::CHASSIS);
    let front = l / 2.0;
    let mut parts = Vec::new();
    for &x in &[front - 1.3, -front + 1.5, -front + 2.6] {
        parts.push(wheel(x, w / 2.0 - 0.2, 0.5, 0.2, tyre));
        parts.push(wheel(x, -(w / 2.0 - 0.2), 0.5, 0.2, tyre));
    }
    parts.push(bx(
        v(front - 0.15, 0.0, (1.6 + hc - 0.2) / 2.0),
        v(0.15, w / 2.0 - 0.1, (hc - 0.2 - 1.6) / 2.0),
        glass,
    ));
    parts.push(bx(
        v(front - lc / 2.0, 0.0, (0.5 + hc) / 2.0),
        v(lc / 2.0, w / 2.0, (hc - 0.5) / 2.0),
        body,
    ));
    let box_front = front - lc - 0.3;
    parts.push(bx(
        v((box_front - front) / 2.0, 0.0, (0.95 + hb) / 2.0),
        v((box_front + front) / 2.0, w / 2.0 + 0.05, (hb - 0.95) / 2.0),
        cargo,
    ));
    parts.push(bx(v(0.0, 0.0, 0.7), v(l / 2.0, w / 2.0 - 0.2, 0.25), dark));
    parts
}

/// A bus: long box with a window band and three axles. Length 10-12.5 m.
pub fn bus(rng: &mut Rng, m: Material) -> Vec<Part> {
    let l = rng.range(10.0, 12.5);
    let w = 2.5;
    let h = rng.range(2.9, 3.2);
    let paint = [9u8, 0, 4, 6][rng.below(4)];
    let body = cell(m, part::BODY | paint);
    let glass = cell(m, part::GLASS | paint);
    let tyre = cell(m, part::TYRE);
    let mut parts = Vec::new();
    for &x in &[l / 2.0 - 2.3, -l / 2.0 + 2.8] {
        parts.push(wheel(x, w / 2.0 - 0.2, 0.5, 0.2, tyre));
        parts.push(wheel(x, -(w / 2.0 - 0.2), 0.5, 0.2, tyre));
    }
    parts.push(bx(
        v(0.0, 0.0, 1.95),
        v(l / 2.0 - 0.25, w / 2.0 + 0.02, 0.55),
        glass,
    ));
    parts.push(bx(
        v(l / 2.0 - 0.1, 0.0, 1.75),
        v(0.1, w / 2.0 - 0.1, 0.75),
        glass,
    ));
    parts.push(bx(
        v(0.0, 0.0, (0.35 + h) / 2.0),
        v(l / 2.0, w / 2.0, (h - 0.35) / 2.0),
        body,
    ));
    parts
}

/// A trailer or caravan on two wheels with a drawbar. Length 4-6 m.
pub fn trailer(rng: &mut Rng, m: Material) -> Vec<Part> {
    let l = rng.range(4.0, 6.0);
    let w = rng.range(2.0, 2.3);
    let h = rng.range(2.2, 2.7);
    let paint = [0u8, 1, 8, 11][rng.below(4)];
    let body = cell(m, part::BODY | paint);
    let glass = cell(m, part::GLASS | paint);
    let tyre = cell(m, part::TYRE);
    let dark = cell(m, part::CHASSIS);
    vec![
        wheel(0.0, w / 2.0 - 0.15, 0.35, 0.15, tyre),
        wheel(0.0, -(w / 2.0 - 0.15), 0.35, 0.15, tyre),
        bx(v(0.3, 0.0, 1.5), v(0.6, w / 2.0 + 0.02, 0.3), glass),
        bx(
            v(0.0, 0.0, (0.45 + h) / 2.0),
            v(l / 2.0, w / 2.0, (h - 0.45) / 2.0),
            body,
        ),
        tube(v(l / 2.0, 0.0, 0.45), v(l / 2.0 + 1.0, 0.0, 0.4), 0.1, dark),
    ]
}

/// A bicycle: two wheels and a frame, facing +x. About 1.75 m long, 1.05 m high.
pub fn bicycle(rng: &mut Rng, m: Material) -> Vec<Part> {
    let paint = rng.below(PAINTS) as u8;
    bicycle_parts(m, paint)
}

fn bicycle_parts(m: Material, paint: u8) -> Vec<Part> {
    let frame = cell(m, part::FRAME | paint);
    let tyre = cell(m, part::TYRE);
    let (rear, front) = (v(-0.53, 0.0, 0.34), v(0.53, 0.0, 0.34));
    let (seat, bb, head) = (v(-0.18, 0.0, 0.88), v(0.0, 0.0, 0.32), v(0.4, 0.0, 0.9));
    vec![
        wheel(-0.53, 0.0, 0.34, 0.08, tyre),
        wheel(0.53, 0.0, 0.34, 0.08, tyre),
        tube(rear, seat, 0.03, frame),
        tube(seat, bb, 0.03, frame),
        tube(bb, head, 0.03, frame),
        tube(seat, head, 0.03, frame),
        tube(head, front, 0.03, frame),
        tube(v(0.4, -0.25, 1.02), v(0.4, 0.25, 1.02), 0.03, frame),
    ]
}

/// A motorcycle: wheels, body, tank, seat, fork and handlebar. About 2 m long.
pub fn motorcycle(rng: &mut Rng, m: Material) -> Vec<Part> {
    let paint = rng.below(PAINTS) as u8;
    motorcycle_parts(m, paint)
}

fn motorcycle_parts(m: Material, paint: u8) -> Vec<Part> {
    let body = cell(m, part::BODY | paint);
    let frame = cell(m, part::CHASSIS);
    let tyre = cell(m, part::TYRE);
    vec![
        wheel(-0.7, 0.0, 0.31, 0.1, tyre),
        wheel(0.7, 0.0, 0.31, 0.1, tyre),
        Part::new(
            Shape::Ellipsoid {
                c: v(0.2, 0.0, 0.9),
                r: v(0.32, 0.2, 0.17),
            },
            body,
        ),
        Part::new(
            Shape::Ellipsoid {
                c: v(-0.05, 0.0, 0.62),
                r: v(0.62, 0.22, 0.24),
            },
            frame,
        ),
        bx(v(-0.3, 0.0, 0.88), v(0.32, 0.15, 0.08), frame),
        tube(v(0.7, 0.0, 0.31), v(0.5, 0.0, 1.02), 0.05, frame),
        tube(v(0.48, -0.36, 1.07), v(0.48, 0.36, 1.07), 0.03, frame),
    ]
}

/// Pose of a pedestrian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gait {
    /// Standing still.
    Standing,
    /// Mid-stride.
    Walking,
}

/// A pedestrian facing +x: legs, torso, arms, head with hair. 1.55-1.9 m tall.
pub fn person(rng: &mut Rng, m: Material, gait: Gait) -> Vec<Part> {
    let s = rng.range(1.55, 1.9) / 1.75;
    let shirt = cell(m, part::BODY | rng.below(16) as u8);
    let legs = cell(m, part::LEGS | rng.below(16) as u8);
    let skin = cell(m, part::SKIN | rng.below(16) as u8);
    let hair = cell(m, part::HAIR | rng.below(16) as u8);
    let stride = if gait == Gait::Walking {
        0.28 * s
    } else {
        0.03
    };
    let hip = 0.92 * s;
    let sh = 1.42 * s;
    vec![
        Part::new(
            Shape::Ellipsoid {
                c: v(0.0, 0.0, 1.71 * s),
                r: v(0.12, 0.11, 0.07),
            },
            hair,
        ),
        Part::new(
            Shape::Ellipsoid {
                c: v(0.0, 0.0, 1.62 * s),
                r: v(0.12, 0.11, 0.13 * s),
            },
            skin,
        ),
        Part::new(
            Shape::Ellipsoid {
                c: v(0.0, 0.0, 1.18 * s),
                r: v(0.15, 0.22, 0.3 * s),
            },
            shirt,
        ),
        tube(
            v(0.0, 0.24, sh),
            v(-stride * 0.6, 0.28, 0.85 * s),
            0.05,
            shirt,
        ),
        tube(
            v(0.0, -0.24, sh),
            v(stride * 0.6, -0.28, 0.85 * s),
            0.05,
            shirt,
        ),
        tube(v(0.0, 0.1, hip), v(stride, 0.1, 0.06), 0.07, legs),
        tube(v(0.0, -0.1, hip), v(-stride, -0.1, 0.06), 0.07, legs),
    ]
}

/// A rider (seated person) on a bicycle (`motor` false) or motorcycle, facing +x; the whole
/// object carries the rider's material (SemanticKITTI labels the rider class on both).
pub fn rider(rng: &mut Rng, m: Material, motor: bool) -> Vec<Part> {
    let shirt = cell(m, part::BODY | rng.below(16) as u8);
    let legs = cell(m, part::LEGS | rng.below(16) as u8);
    let skin = cell(m, part::SKIN | rng.below(16) as u8);
    let hair = cell(m, part::HAIR | rng.below(16) as u8);
    let seat_z = if motor { 0.92 } else { 0.95 };
    let (seat_x, bar_x, bar_z) = if motor {
        (-0.3, 0.48, 1.07)
    } else {
        (-0.18, 0.4, 1.02)
    };
    let lean = if motor { 0.15 } else { 0.22 };
    let torso_c = v(seat_x + lean, 0.0, seat_z + 0.33);
    let head_c = v(seat_x + 2.0 * lean + 0.05, 0.0, seat_z + 0.78);
    let mut parts = vec![
        Part::new(
            Shape::Ellipsoid {
                c: head_c + v(0.0, 0.0, 0.06),
                r: v(0.14, 0.13, 0.12),
            },
            hair,
        ),
        Part::new(
            Shape::Ellipsoid {
                c: head_c,
                r: v(0.12, 0.11, 0.13),
            },
            skin,
        ),
        Part::new(
            Shape::Ellipsoid {
                c: torso_c,
                r: v(0.16, 0.21, 0.28),
            },
            shirt,
        ),
        tube(
            torso_c + v(0.05, 0.22, 0.18),
            v(bar_x, 0.26, bar_z),
            0.05,
            shirt,
        ),
        tube(
            torso_c + v(0.05, -0.22, 0.18),
            v(bar_x, -0.26, bar_z),
            0.05,
            shirt,
        ),
        tube(
            v(seat_x, 0.12, seat_z),
            v(seat_x + 0.35, 0.16, seat_z - 0.2),
            0.07,
            legs,
        ),
        tube(
            v(seat_x + 0.35, 0.16, seat_z - 0.2),
            v(seat_x + 0.2, 0.16, 0.3),
            0.07,
            legs,
        ),
        tube(
            v(seat_x, -0.12, seat_z),
            v(seat_x + 0.35, -0.16, seat_z - 0.2),
            0.07,
            legs,
        ),
        tube(
            v(seat_x + 0.35, -0.16, seat_z - 0.2),
            v(seat_x + 0.2, -0.16, 0.3),
            0.07,
            legs,
        ),
    ];
    let paint = rng.below(PAINTS) as u8;
    parts.extend(if motor {
        motorcycle_parts(m, paint)
    } else {
        bicycle_parts(m, paint)
    });
    parts
}

/// How far a tree's crown reaches from its trunk, per metre of crown radius.
pub const CROWN_REACH: f32 = 1.65;

/// A deciduous tree: trunk and a crown of one to three noisy blobs, 3.5-11 m tall, whose
/// crown reaches at most `max_reach` metres sideways from the trunk.
pub fn tree(rng: &mut Rng, max_reach: f32) -> Vec<Part> {
    let trunk_r = rng.range(0.12, 0.26);
    let base = rng.range(1.6, 3.2);
    let rc = rng.range(1.4, 3.2).min((max_reach / CROWN_REACH).max(0.6));
    let rz = rng.range(1.3, 3.0);
    let hue = rng.below(8) as u8;
    let leaves = cell(Material::Vegetation, hue);
    let bark = cell(Material::Trunk, rng.below(4) as u8);
    let mut parts = vec![Part::new(
        Shape::CylZ {
            base: v(0.0, 0.0, -0.2),
            r: trunk_r,
            height: base + rz * 0.6,
        },
        bark,
    )];
    parts.push(Part::new(
        Shape::Blob {
            c: v(0.0, 0.0, base + rz),
            r: v(rc, rc * rng.range(0.85, 1.15), rz),
            amp: 0.3,
            freq: 1.1,
            salt: rng.next_u64(),
        },
        leaves,
    ));
    for _ in 0..rng.below(3) {
        let off = v(
            rng.range(-0.6, 0.6) * rc,
            rng.range(-0.6, 0.6) * rc,
            rng.range(0.2, 0.9) * rz,
        );
        let r = rc * rng.range(0.45, 0.75);
        parts.push(Part::new(
            Shape::Blob {
                c: v(0.0, 0.0, base + rz) + off,
                r: v(r, r, r * rng.range(0.7, 1.0)),
                amp: 0.3,
                freq: 1.4,
                salt: rng.next_u64(),
            },
            leaves,
        ));
    }
    parts
}

/// A bush: one noisy blob on the ground, 0.5-1.4 m in radius.
pub fn bush(rng: &mut Rng) -> Vec<Part> {
    let r = rng.range(0.5, 1.4);
    let rz = rng.range(0.4, 1.0);
    vec![Part::new(
        Shape::Blob {
            c: v(0.0, 0.0, rz * 0.7),
            r: v(r, r * rng.range(0.7, 1.2), rz),
            amp: 0.3,
            freq: 1.6,
            salt: rng.next_u64(),
        },
        cell(Material::Vegetation, rng.below(8) as u8),
    )]
}

/// A hedge along local x: `len` long, `width` wide, `height` tall with a noisy surface.
pub fn hedge(rng: &mut Rng, len: f32, width: f32, height: f32) -> Vec<Part> {
    vec![Part::new(
        Shape::Hedge {
            c: v(0.0, 0.0, height / 2.0 - 0.1),
            h: v(len / 2.0, width / 2.0, height / 2.0 + 0.1),
            amp: 0.15,
            salt: rng.next_u64(),
        },
        cell(Material::Vegetation, rng.below(8) as u8),
    )]
}

/// A fence along local x with posts every 2.4 m. Styles: 0 wood, 1 metal, 2 mesh, 3 wall.
pub fn fence(len: f32, height: f32, style: u8) -> Vec<Part> {
    let c = cell(Material::Fence, style);
    let half_w = if style == 3 { 0.16 } else { 0.1 };
    let mut parts = Vec::new();
    let n = (len / 2.4).floor().max(1.0) as i32;
    for i in 0..=n {
        let x = -len / 2.0 + len * i as f32 / n as f32;
        parts.push(Part::new(
            Shape::CylZ {
                base: v(x, 0.0, -0.2),
                r: MIN_HALF,
                height: height + 0.3,
            },
            c,
        ));
    }
    parts.push(bx(
        v(0.0, 0.0, (height - 0.2) / 2.0),
        v(len / 2.0, half_w, (height + 0.2) / 2.0),
        c,
    ));
    parts
}

/// A building: a block `l` x `d` x `h` (facade towards local -y), optionally with a
/// stepped roof; reaches 0.6 m below the ground so it replaces the ground under it.
pub fn building(rng: &mut Rng, l: f32, d: f32, h: f32, style: u8) -> Vec<Part> {
    let c = cell(Material::Building, style);
    let mut parts = Vec::new();
    if rng.chance(0.35) {
        // A pitched roof approximated by three receding slabs.
        for k in 0..3 {
            let kf = k as f32;
            parts.push(bx(
                v(0.0, 0.0, h + 0.45 * kf + 0.225),
                v(l / 2.0 - 0.1, d / 2.0 - 0.3 - kf * d * 0.14, 0.225),
                cell(Material::Building, style | 0x80),
            ));
        }
    }
    parts.push(bx(
        v(0.0, 0.0, (h - 0.6) / 2.0),
        v(l / 2.0, d / 2.0, (h + 0.6) / 2.0),
        c,
    ));
    parts
}

/// A street lamp `h` tall whose arm reaches `arm` metres along local +y.
pub fn street_lamp(h: f32, arm: f32, style: u8) -> Vec<Part> {
    let arm = arm.max(0.0);
    let c = cell(Material::Pole, style);
    vec![
        bx(v(0.0, arm, h + 0.05), v(0.3, 0.18, MIN_HALF), c),
        tube(v(0.0, 0.0, h - 0.3), v(0.0, arm, h + 0.05), 0.05, c),
        Part::new(
            Shape::CylZ {
                base: v(0.0, 0.0, -0.2),
                r: 0.17,
                height: h + 0.2,
            },
            c,
        ),
    ]
}

/// A sign post `h` tall with one or two plates facing local +x. Plate styles 0-4 (colours);
/// shape: 0 round, 1 square, 2 wide direction sign.
pub fn sign_post(rng: &mut Rng, h: f32) -> Vec<Part> {
    let pole = cell(Material::Pole, 0);
    let mut parts = Vec::new();
    let plates = if rng.chance(0.3) { 2 } else { 1 };
    for k in 0..plates {
        let z = h - 0.75 * k as f32;
        let c = cell(Material::TrafficSign, rng.below(5) as u8);
        match rng.below(3) {
            0 => parts.push(Part::new(
                Shape::CylX {
                    c: v(0.12, 0.0, z),
                    r: rng.range(0.3, 0.4),
                    half_len: 0.1,
                },
                c,
            )),
            1 => parts.push(bx(v(0.12, 0.0, z), v(0.1, 0.32, 0.32), c)),
            _ => parts.push(bx(
                v(0.12, 0.0, z + 0.1),
                v(0.1, rng.range(0.6, 0.9), 0.35),
                c,
            )),
        }
    }
    parts.push(Part::new(
        Shape::CylZ {
            base: v(0.0, 0.0, -0.2),
            r: MIN_HALF * 0.8,
            height: h + 0.3,
        },
        pole,
    ));
    parts
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::code_of;
    use crate::shapes::{Kind, Object};

    /// Voxelises an object at 0.2 m around the origin and counts its cells by material.
    fn voxel_count(parts: Vec<Part>, m: Material) -> usize {
        let o = Object::new(Kind::Vehicle, V3::new(0.05, 0.07, 0.0), 0.3, parts);
        let mut n = 0;
        for ix in -40..40 {
            for iy in -40..40 {
                for iz in -5..80 {
                    let p = V3::new(
                        ix as f32 * 0.2 + 0.1,
                        iy as f32 * 0.2 + 0.1,
                        iz as f32 * 0.2 + 0.1,
                    );
                    if o.sample(p).is_some_and(|c| code_of(c) == m as u8) {
                        n += 1;
                    }
                }
            }
        }
        n
    }

    #[test]
    fn objects_have_plausible_voxel_counts() {
        let mut r = Rng::new(5);
        let car = voxel_count(car(&mut r, Material::Car), Material::Car);
        // ~4.3 x 1.8 x 1.5 m with a cabin: some 800-1700 voxels of 0.2 m.
        assert!((600..2200).contains(&car), "car {car}");
        let bike = voxel_count(bicycle(&mut r, Material::Bicycle), Material::Bicycle);
        assert!((15..200).contains(&bike), "bicycle {bike}");
        let p = voxel_count(
            person(&mut r, Material::Person, Gait::Walking),
            Material::Person,
        );
        assert!((25..260).contains(&p), "person {p}");
        // A thin lamp post survives voxelisation along its whole height.
        let lamp = street_lamp(6.0, 1.5, 0);
        let o = Object::new(Kind::Pole, V3::new(0.03, 0.11, 0.0), 0.0, lamp);
        for iz in 0..29 {
            let z = iz as f32 * 0.2 + 0.1;
            let hit = (-2..=2).any(|ix| {
                (-2..=2).any(|iy| {
                    o.sample(V3::new(ix as f32 * 0.2 + 0.1, iy as f32 * 0.2 + 0.1, z))
                        .is_some()
                })
            });
            assert!(hit, "lamp post has a hole at z {z}");
        }
    }
}
