//! Road clutter of known classes: bollards (pole), low barriers (fence), planters
//! (vegetation), portable signs (traffic-sign on a pole), pedestrians crossing (person)
//! and bicycles or motorcycles left standing, placed on the road itself (the ego lane, the
//! oncoming lane, the parking strips) in every sequence.
//!
//! Without them nothing but cars ever stands on a training road, so a model learns that
//! whatever sits on the road surface is empty space, and the planted anomalies, which stand
//! there, are never predicted occupied: EchoOOD then has no voxels to score. With them
//! "on the road" no longer means "empty", while the anomalies' shapes and looks stay unseen.
//! Only objects lower than 1 m go into the ego lane (the ego vehicle passes over them, as
//! it does over the low anomalies).

use crate::material::{Material, cell};
use crate::math::V3;
use crate::objects::{self, Gait};
use crate::populate::{Attempt, EGO_LANE_MAX_HEIGHT, Populator, along_street};
use crate::rng::Rng;
use crate::shapes::{Kind, Part, Shape, top_of};
use crate::world::{LANE_LINE, Parking, ROAD_LEFT, lateral};
use std::f32::consts::{FRAC_PI_2, PI};

/// What a piece of clutter is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClutterKind {
    /// One to three bollards in a row (pole).
    Bollards,
    /// A short, low barrier (fence).
    Barrier,
    /// A planter bush (vegetation).
    Planter,
    /// A portable sign on a short post (traffic-sign, pole).
    PortableSign,
    /// A pedestrian crossing the road (person).
    Crossing,
    /// A bicycle or motorcycle left standing (bicycle, motorcycle).
    TwoWheeler,
}

/// The kinds and how often each is drawn.
const KINDS: [(ClutterKind, f32); 6] = [
    (ClutterKind::Bollards, 0.22),
    (ClutterKind::Barrier, 0.22),
    (ClutterKind::Planter, 0.18),
    (ClutterKind::PortableSign, 0.14),
    (ClutterKind::Crossing, 0.14),
    (ClutterKind::TwoWheeler, 0.10),
];

/// The parts of one piece of clutter of `kind` (local frame, standing on z = 0) and the
/// object kind its footprint is booked under.
pub fn build(rng: &mut Rng, kind: ClutterKind) -> (Kind, Vec<Part>) {
    match kind {
        ClutterKind::Bollards => {
            let n = 1 + rng.below(3);
            let (r, h, gap) = (
                rng.range(0.08, 0.13),
                rng.range(0.6, 0.95),
                rng.range(0.9, 1.5),
            );
            let c = cell(Material::Pole, rng.below(3) as u8);
            let parts = (0..n)
                .map(|i| {
                    let y = (i as f32 - (n - 1) as f32 / 2.0) * gap;
                    Part::new(
                        Shape::CylZ {
                            base: V3::new(0.0, y, -0.2),
                            r,
                            height: h + 0.2,
                        },
                        c,
                    )
                })
                .collect();
            (Kind::Pole, parts)
        }
        ClutterKind::Barrier => {
            let style = [0u8, 1, 3][rng.below(3)];
            (
                Kind::Fence,
                objects::fence(rng.range(1.2, 2.6), rng.range(0.6, 0.9), style),
            )
        }
        ClutterKind::Planter => (Kind::Plant, objects::bush(rng)),
        ClutterKind::PortableSign => {
            let h = rng.range(1.1, 1.7);
            (Kind::Pole, objects::sign_post(rng, h))
        }
        ClutterKind::Crossing => {
            let m = if rng.chance(0.7) {
                Material::MovingPerson
            } else {
                Material::Person
            };
            let gait = if rng.chance(0.8) {
                Gait::Walking
            } else {
                Gait::Standing
            };
            (Kind::Person, objects::person(rng, m, gait))
        }
        ClutterKind::TwoWheeler => {
            let parts = if rng.chance(0.6) {
                objects::bicycle(rng, Material::Bicycle)
            } else {
                objects::motorcycle(rng, Material::Motorcycle)
            };
            (Kind::TwoWheeler, parts)
        }
    }
}

/// Places clutter along world x in [x0, x1), one piece every 8-16 m, into `p`. Returns
/// how many pieces were placed.
pub fn scatter_on_road(p: &mut Populator<'_>, seq_key: u64, x0: f32, x1: f32) -> usize {
    let mut rng = Rng::derive(&[seq_key, 0xC1u64 << 8 | 0x77]);
    let weights: Vec<f32> = KINDS.iter().map(|k| k.1).collect();
    along_street(&mut rng, (x0, x1), 8.0, (8.0, 16.0), 8, |rng, x| {
        let what = KINDS[rng.weighted(&weights)].0;
        let (kind, parts) = build(rng, what);
        let low = top_of(&parts) <= EGO_LANE_MAX_HEIGHT;
        let Some(seg) = p.layout().segment_at(x).cloned() else {
            return Attempt::GiveUp;
        };
        let side = rng.below(2);
        let sd = seg.sides[side];
        let y = match rng.weighted(&[0.4, 0.35, 0.25]) {
            0 if low => rng.range(-1.3, 1.3),
            2 if sd.parking != Parking::None => lateral(side, sd.parking_w / 2.0),
            _ => rng.range(LANE_LINE + 0.6, ROAD_LEFT - 0.6),
        };
        if seg.in_cross(x, side) && y.abs() > 6.0 {
            return Attempt::Retry;
        }
        let yaw = match what {
            ClutterKind::Crossing => FRAC_PI_2 * rng.sign() + rng.range(-0.3, 0.3),
            _ => rng.range(0.0, 2.0 * PI),
        };
        let (x, margin) = (x + rng.range(-1.5, 1.5), 0.3);
        // Taller clutter must keep its whole footprint out of the ego corridor.
        let ok = if low {
            p.place_on_road(kind, parts, x, y, yaw, margin)
        } else {
            p.place(kind, parts, x, y, yaw, margin)
        };
        if ok { Attempt::Placed } else { Attempt::Retry }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::code_of;
    use crate::populate::{EGO_CORRIDOR, footprint, populate};
    use crate::world::StreetLayout;
    use std::collections::BTreeSet;

    #[test]
    fn clutter_of_every_kind_stands_on_the_road_and_only_low_clutter_in_the_ego_lane() {
        let mut classes = BTreeSet::new();
        let mut in_ego_lane = 0;
        for seed in [3u64, 9, 21] {
            let layout = StreetLayout::generate(seed, -60.0, 400.0);
            let mut p = populate(&layout, seed, -40.0, 300.0, 0.0);
            let before = p.objects.len();
            let n = scatter_on_road(&mut p, seed, -40.0, 300.0);
            assert_eq!(p.objects.len(), before + n);
            assert!(
                n >= 15,
                "seed {seed}: only {n} pieces of clutter over 340 m"
            );
            use Material::*;
            for o in &p.objects[before..] {
                let r = footprint(o);
                let ground = layout.ground(o.pos.x, o.pos.y).0;
                assert!(
                    matches!(ground, Road | LaneMarking | Parking),
                    "{:?} stands on {ground:?}, not the road",
                    o.kind
                );
                let top = top_of(&o.parts);
                if r.y0 < EGO_CORRIDOR && r.y1 > -EGO_CORRIDOR {
                    in_ego_lane += 1;
                    assert!(
                        top <= EGO_LANE_MAX_HEIGHT,
                        "{:?} {top} m tall in the ego lane",
                        o.kind
                    );
                }
                for q in &o.parts {
                    classes.insert(code_of(q.cell));
                }
            }
        }
        assert!(
            in_ego_lane >= 5,
            "only {in_ego_lane} pieces in the ego lane"
        );
        use Material::*;
        for m in [Pole, Fence, Vegetation, TrafficSign, Bicycle] {
            assert!(
                classes.contains(&(m as u8)),
                "{m:?} never placed as clutter"
            );
        }
        assert!(classes.contains(&(Person as u8)) || classes.contains(&(MovingPerson as u8)));
    }
}
