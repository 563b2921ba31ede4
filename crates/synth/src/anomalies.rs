//! Planted anomalies for the OOD sequences: objects whose shapes and looks never occur in
//! the training sequences (animals = ellipsoid body + legs + neck + head + tail, debris =
//! tumbled irregular boxes and blobs, clothing-like flat deformed sheets, piles of crates,
//! tangles of pipes), 0.4 m to 2 m across, on the road (ego and oncoming lane, parking
//! strip) and on sidewalks, painted in saturated colours with stripes, checks or spots.
//! Their voxels carry raw id 2, which the synthetic descriptor maps to the OOD id 20.

use crate::material::{Cell, Material, cell};
use crate::math::V3;
use crate::populate::{Attempt, EGO_LANE_MAX_HEIGHT, Populator, along_street};
use crate::rng::Rng;
use crate::shapes::{Kind, MIN_HALF, Part, Shape, top_of};
use crate::world::{Parking, ROAD_LEFT, lateral};
use std::f32::consts::PI;

/// Number of colour pairs of the anomaly palette (low nibble of the variant).
pub const PALETTES: u8 = 8;
/// Number of surface patterns (high nibble of the variant).
pub const PATTERNS: u8 = 5;

/// The shape family of an anomaly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnomalyKind {
    /// A four-legged animal.
    Animal,
    /// Irregular blobs and boxes.
    Debris,
    /// A flat, deformed sheet (clothing, tarpaulin).
    Cloth,
    /// A pile of tumbled crates.
    Crates,
    /// A tangle of pipes.
    Tangle,
}

/// The kinds, for drawing.
pub const KINDS: [AnomalyKind; 5] = [
    AnomalyKind::Animal,
    AnomalyKind::Debris,
    AnomalyKind::Cloth,
    AnomalyKind::Crates,
    AnomalyKind::Tangle,
];

fn v(x: f32, y: f32, z: f32) -> V3 {
    V3::new(x, y, z)
}

/// An orthonormal frame rotated by yaw about z, then tilted about x and y.
fn tilted_axes(yaw: f32, tilt_x: f32, tilt_y: f32) -> [V3; 3] {
    let (sy, cy) = yaw.sin_cos();
    let (sa, ca) = tilt_x.sin_cos();
    let (sb, cb) = tilt_y.sin_cos();
    // R = Rz(yaw) Ry(tilt_y) Rx(tilt_x); the axes are its columns.
    let col = |x: V3| {
        let x = V3::new(x.x, ca * x.y - sa * x.z, sa * x.y + ca * x.z);
        let x = V3::new(cb * x.x + sb * x.z, x.y, -sb * x.x + cb * x.z);
        V3::new(cy * x.x - sy * x.y, sy * x.x + cy * x.y, x.z)
    };
    [
        col(v(1.0, 0.0, 0.0)),
        col(v(0.0, 1.0, 0.0)),
        col(v(0.0, 0.0, 1.0)),
    ]
}

/// The parts of an anomaly of `kind` and overall size `s` (metres across), all painted `c`,
/// lifted so that nothing reaches below the ground it stands on.
pub fn build(rng: &mut Rng, kind: AnomalyKind, s: f32, c: Cell) -> Vec<Part> {
    let parts = build_raw(rng, kind, s, c);
    let lowest = parts
        .iter()
        .map(|p| p.shape.bounds().0.z)
        .fold(f32::INFINITY, f32::min);
    if lowest < 0.0 {
        parts
            .into_iter()
            .map(|p| Part::new(p.shape.lifted(-lowest), p.cell))
            .collect()
    } else {
        parts
    }
}

fn build_raw(rng: &mut Rng, kind: AnomalyKind, s: f32, c: Cell) -> Vec<Part> {
    let t = |r: f32| r.max(MIN_HALF);
    match kind {
        AnomalyKind::Animal => {
            let hl = 0.3 * s;
            let body = v(0.0, 0.0, hl + 0.13 * s);
            let mut parts = vec![
                Part::new(
                    Shape::Ellipsoid {
                        c: v(0.43 * s, 0.0, hl + 0.34 * s),
                        r: v(t(0.09 * s), t(0.06 * s), t(0.06 * s)),
                    },
                    c,
                ),
                Part::new(
                    Shape::Capsule {
                        a: v(0.25 * s, 0.0, hl + 0.15 * s),
                        b: v(0.38 * s, 0.0, hl + 0.32 * s),
                        r: t(0.05 * s),
                    },
                    c,
                ),
                Part::new(
                    Shape::Ellipsoid {
                        c: body,
                        r: v(t(0.3 * s), t(0.12 * s), t(0.13 * s)),
                    },
                    c,
                ),
                Part::new(
                    Shape::Capsule {
                        a: v(-0.28 * s, 0.0, hl + 0.18 * s),
                        b: v(-0.45 * s, 0.0, hl + 0.02 * s),
                        r: t(0.025 * s),
                    },
                    c,
                ),
            ];
            for &(lx, ly) in &[(0.2, 0.08), (0.2, -0.08), (-0.2, 0.08), (-0.2, -0.08)] {
                let swing = rng.range(-0.06, 0.06) * s;
                parts.push(Part::new(
                    Shape::Capsule {
                        a: v(lx * s, ly * s, hl + 0.05 * s),
                        b: v(lx * s + swing, ly * s * 1.1, 0.02),
                        r: t(0.035 * s),
                    },
                    c,
                ));
            }
            parts
        }
        AnomalyKind::Debris => {
            let n = 3 + rng.below(5);
            (0..n)
                .map(|_| {
                    let ctr = v(
                        rng.range(-0.3, 0.3) * s,
                        rng.range(-0.3, 0.3) * s,
                        rng.range(0.05, 0.25) * s,
                    );
                    if rng.chance(0.5) {
                        let h = v(
                            t(rng.range(0.08, 0.25) * s),
                            t(rng.range(0.08, 0.25) * s),
                            t(rng.range(0.05, 0.2) * s),
                        );
                        let axes = tilted_axes(
                            rng.range(0.0, 2.0 * PI),
                            rng.range(-0.6, 0.6),
                            rng.range(-0.6, 0.6),
                        );
                        Part::new(Shape::OBox { c: ctr, h, axes }, c)
                    } else {
                        let r = rng.range(0.1, 0.25) * s;
                        Part::new(
                            Shape::Blob {
                                c: ctr,
                                r: v(t(r), t(r * rng.range(0.6, 1.2)), t(r * 0.7)),
                                amp: 0.35,
                                freq: 3.0 / s.max(0.4),
                                salt: rng.next_u64(),
                            },
                            c,
                        )
                    }
                })
                .collect()
        }
        AnomalyKind::Cloth => vec![Part::new(
            Shape::Sheet {
                c: v(0.0, 0.0, 0.0),
                a: s / 2.0,
                b: s / 2.0 * rng.range(0.45, 0.9),
                thick: rng.range(0.16, 0.32),
                amp: 0.25,
                salt: rng.next_u64(),
            },
            c,
        )],
        AnomalyKind::Crates => {
            let n = 1 + rng.below(4);
            let mut parts = Vec::new();
            for k in 0..n {
                let e = rng.range(0.3, 0.5) * s;
                let on_top = k > 0 && rng.chance(0.4);
                let ctr = if on_top {
                    v(rng.range(-0.1, 0.1) * s, rng.range(-0.1, 0.1) * s, e * 1.5)
                } else {
                    v(rng.range(-0.3, 0.3) * s, rng.range(-0.3, 0.3) * s, e / 2.0)
                };
                let axes = tilted_axes(
                    rng.range(0.0, 2.0 * PI),
                    rng.range(-0.25, 0.25),
                    rng.range(-0.25, 0.25),
                );
                parts.push(Part::new(
                    Shape::OBox {
                        c: ctr,
                        h: V3::splat(t(e / 2.0)),
                        axes,
                    },
                    c,
                ));
            }
            parts
        }
        AnomalyKind::Tangle => {
            let n = 5 + rng.below(5);
            let mut a = v(
                rng.range(-0.4, 0.4) * s,
                rng.range(-0.4, 0.4) * s,
                rng.range(0.05, 0.3) * s,
            );
            let mut parts = Vec::new();
            for _ in 0..n {
                let b = v(
                    (a.x + rng.range(-0.45, 0.45) * s).clamp(-0.5 * s, 0.5 * s),
                    (a.y + rng.range(-0.45, 0.45) * s).clamp(-0.5 * s, 0.5 * s),
                    (a.z + rng.range(-0.25, 0.25) * s).clamp(0.05, 0.5 * s),
                );
                parts.push(Part::new(
                    Shape::Capsule {
                        a,
                        b,
                        r: t(0.05 * s),
                    },
                    c,
                ));
                a = b;
            }
            parts
        }
    }
}

/// Plants anomalies along world x in [x0, x1), one every 5-11 m, into `p`. Returns how
/// many were planted.
pub fn plant(p: &mut Populator<'_>, seq_key: u64, x0: f32, x1: f32) -> usize {
    let mut rng = Rng::derive(&[seq_key, 0xA60A]);
    along_street(&mut rng, (x0, x1), 4.0, (5.0, 11.0), 10, |rng, x| {
        let kind = KINDS[rng.weighted(&[0.3, 0.25, 0.15, 0.15, 0.15])];
        let s = rng.range(0.4, 2.0);
        let style =
            rng.below(usize::from(PALETTES)) as u8 | (rng.below(usize::from(PATTERNS)) as u8) << 4;
        let parts = build(rng, kind, s, cell(Material::Anomaly, style));
        let height = top_of(&parts);
        let Some(seg) = p.layout().segment_at(x).cloned() else {
            return Attempt::GiveUp;
        };
        let side = rng.below(2);
        let sd = seg.sides[side];
        let (y, margin) = match rng.weighted(&[0.3, 0.25, 0.15, 0.3]) {
            // The ego lane: only objects low enough for the car to pass over.
            0 if height <= EGO_LANE_MAX_HEIGHT => (rng.range(-1.2, 1.2), 0.3),
            1 => (rng.range(2.4, ROAD_LEFT - 0.6), 0.3),
            2 if sd.parking != Parking::None => (lateral(side, sd.parking_w / 2.0), 0.3),
            _ => {
                let e = rng.range(
                    sd.sidewalk_start() + 0.3,
                    (sd.verge_start() - 0.3).max(sd.sidewalk_start() + 0.4),
                );
                (lateral(side, e), 0.2)
            }
        };
        if seg.in_cross(x, side) && y.abs() > 6.0 {
            return Attempt::Retry;
        }
        let jitter = rng.range(-1.5, 1.5);
        // Anomalies may reach into the ego corridor (the ego lane's are low enough to pass over).
        if p.place_on_road(
            Kind::Anomaly,
            parts,
            x + jitter,
            y,
            rng.range(0.0, 2.0 * PI),
            margin,
        ) {
            Attempt::Placed
        } else {
            Attempt::Retry
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::Object;

    #[test]
    fn every_kind_has_the_requested_size_and_stands_on_the_ground() {
        let mut rng = Rng::new(1);
        let c = cell(Material::Anomaly, 0);
        for kind in KINDS {
            for &s in &[0.4f32, 1.0, 2.0] {
                let o = Object::new(
                    Kind::Anomaly,
                    V3::splat(0.0),
                    0.0,
                    build(&mut rng, kind, s, c),
                );
                let (lo, hi) = o.local_bounds();
                let across = (hi.x - lo.x).max(hi.y - lo.y);
                assert!(
                    across >= 0.25 && across <= 2.0 * s + 0.6,
                    "{kind:?} {s}: {across}"
                );
                assert!(
                    hi.z <= 2.2 && lo.z >= -1e-4,
                    "{kind:?} {s}: z {lo:?} {hi:?}"
                );
            }
        }
    }
}
