//! Places the in-distribution objects along the street: first the rare ("tail") classes
//! at stratified positions, so every stretch of street of a few tens of metres has
//! pedestrians, two-wheelers, riders, trucks and other vehicles (as the real data's small
//! but non-zero shares need), then oncoming traffic, parked cars, lamps and signs,
//! buildings, fences, hedges and trees. Objects never overlap (2-D footprints are checked)
//! and nothing stands in the ego lane, which the ego vehicle drives through.

use crate::material::Material;
use crate::math::V3;
use crate::objects::{self, Gait};
use crate::rng::Rng;
use crate::shapes::{Kind, Object, Part};
use crate::world::{Frontage, Parking, ROAD_LEFT, Segment, Side, StreetLayout, Verge, lateral};
use std::collections::HashMap;
use std::f32::consts::{FRAC_PI_2, PI};

/// Half-width of the corridor kept free for the ego vehicle (|y| below it).
pub const EGO_CORRIDOR: f32 = 1.35;

/// Tallest object allowed in the ego lane (metres above the road): the ego vehicle passes
/// over it (low anomalies and road clutter).
pub const EGO_LANE_MAX_HEIGHT: f32 = 1.0;

/// Half-size of the square kept free around a tree trunk.
const TRUNK_CLEARANCE: f32 = 0.6;

/// A 2-D axis-aligned rectangle in the world xy plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Minimum x.
    pub x0: f32,
    /// Minimum y.
    pub y0: f32,
    /// Maximum x.
    pub x1: f32,
    /// Maximum y.
    pub y1: f32,
}

impl Rect {
    fn overlaps(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }

    fn grown(&self, m: f32) -> Rect {
        Rect {
            x0: self.x0 - m,
            y0: self.y0 - m,
            x1: self.x1 + m,
            y1: self.y1 + m,
        }
    }
}

/// The footprints of everything placed, bucketed along x for fast overlap queries.
#[derive(Debug, Default, Clone)]
pub struct Footprints {
    buckets: HashMap<i32, Vec<Rect>>,
    ego: Option<(f32, f32)>,
}

const BUCKET: f32 = 8.0;

impl Footprints {
    fn range(r: &Rect) -> std::ops::RangeInclusive<i32> {
        ((r.x0 / BUCKET).floor() as i32)..=((r.x1 / BUCKET).floor() as i32)
    }

    /// True when `r` overlaps nothing placed (the ego corridor counts unless `allow_ego`).
    pub fn is_free(&self, r: &Rect, allow_ego: bool) -> bool {
        if !allow_ego && self.ego.is_some() && r.y0 < EGO_CORRIDOR && r.y1 > -EGO_CORRIDOR {
            return false;
        }
        Self::range(r).all(|b| {
            self.buckets
                .get(&b)
                .is_none_or(|v| v.iter().all(|o| !o.overlaps(r)))
        })
    }

    /// Records a footprint.
    pub fn insert(&mut self, r: Rect) {
        for b in Self::range(&r) {
            self.buckets.entry(b).or_default().push(r);
        }
    }
}

/// The footprint of an object (its world bounding box in xy).
pub fn footprint(o: &Object) -> Rect {
    let (lo, hi) = o.world_bounds();
    Rect {
        x0: lo.x,
        y0: lo.y,
        x1: hi.x,
        y1: hi.y,
    }
}

/// Objects and their footprints.
pub struct Populator<'a> {
    layout: &'a StreetLayout,
    /// Everything placed so far.
    pub objects: Vec<Object>,
    /// Their footprints.
    pub footprints: Footprints,
}

impl<'a> Populator<'a> {
    /// An empty street with the ego corridor reserved.
    pub fn new(layout: &'a StreetLayout) -> Self {
        let footprints = Footprints {
            ego: Some((-EGO_CORRIDOR, EGO_CORRIDOR)),
            ..Default::default()
        };
        Populator {
            layout,
            objects: Vec::new(),
            footprints,
        }
    }

    /// Places `parts` at (x, y) on the ground with heading `yaw` if its footprint, grown
    /// by `margin`, is free and outside the ego corridor. Returns whether it was placed.
    pub fn place(
        &mut self,
        kind: Kind,
        parts: Vec<Part>,
        x: f32,
        y: f32,
        yaw: f32,
        margin: f32,
    ) -> bool {
        self.place_where(kind, parts, x, y, yaw, margin, false)
    }

    /// As [`Populator::place`], but the ego corridor may be used too (anomalies, and road
    /// clutter low enough for the ego vehicle to pass over).
    pub fn place_on_road(
        &mut self,
        kind: Kind,
        parts: Vec<Part>,
        x: f32,
        y: f32,
        yaw: f32,
        margin: f32,
    ) -> bool {
        self.place_where(kind, parts, x, y, yaw, margin, true)
    }

    #[allow(clippy::too_many_arguments)]
    fn place_where(
        &mut self,
        kind: Kind,
        parts: Vec<Part>,
        x: f32,
        y: f32,
        yaw: f32,
        margin: f32,
        allow_ego: bool,
    ) -> bool {
        let z = self.layout.ground(x, y).1;
        let o = Object::new(kind, V3::new(x, y, z), yaw, parts);
        let r = footprint(&o);
        if !self.footprints.is_free(&r.grown(margin), allow_ego) {
            return false;
        }
        self.footprints.insert(r);
        self.objects.push(o);
        true
    }

    /// Places a tree (heading 0: crowns are round): only the ground around its trunk must be free and is reserved, so
    /// crowns may overlap each other, buildings and the sidewalk.
    pub fn place_tree(&mut self, rng: &mut Rng, x: f32, y: f32) -> bool {
        // Crowns may overhang the road but not the ego corridor.
        let parts = objects::tree(rng, (y.abs() - EGO_CORRIDOR - 0.2).max(0.0));
        let r = Rect {
            x0: x - TRUNK_CLEARANCE,
            y0: y - TRUNK_CLEARANCE,
            x1: x + TRUNK_CLEARANCE,
            y1: y + TRUNK_CLEARANCE,
        };
        if !self.footprints.is_free(&r, false) {
            return false;
        }
        let z = self.layout.ground(x, y).1;
        self.footprints.insert(r);
        self.objects
            .push(Object::new(Kind::Plant, V3::new(x, y, z), 0.0, parts));
        true
    }

    fn segment(&self, x: f32) -> Option<Segment> {
        self.layout.segment_at(x).cloned()
    }

    /// The street layout.
    pub fn layout(&self) -> &'a StreetLayout {
        self.layout
    }
}

/// The rare classes, each placed once per `spacing` metres (at a random offset).
const RARE: [(Rare, f32); 7] = [
    (Rare::Truck, 600.0),
    (Rare::OtherVehicle, 400.0),
    (Rare::Motorcyclist, 120.0),
    (Rare::Bicyclist, 55.0),
    (Rare::Motorcycle, 100.0),
    (Rare::Bicycle, 45.0),
    (Rare::Person, 20.0),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rare {
    Person,
    Bicycle,
    Motorcycle,
    Bicyclist,
    Motorcyclist,
    Truck,
    OtherVehicle,
}

/// Populates the street of `layout` over world x in [x0, x1). `x_view` is where the
/// first frame's grid starts: every rare class appears once between 8 and 40 m beyond it
/// (trucks and other vehicles, large, between 42 and 58 m, near the far edge of the
/// first grids, to keep their share small), so that even a short sequence has every
/// class; then about once per the class's spacing.
pub fn populate(
    layout: &StreetLayout,
    seq_key: u64,
    x0: f32,
    x1: f32,
    x_view: f32,
) -> Populator<'_> {
    let mut p = Populator::new(layout);
    for (ci, &(what, spacing)) in RARE.iter().enumerate() {
        let mut rng = Rng::derive(&[seq_key, 0x7A11, ci as u64]);
        let big = matches!(what, Rare::Truck | Rare::OtherVehicle);
        let mut base = x_view
            + if big {
                rng.range(42.0, 58.0)
            } else {
                rng.range(8.0, 40.0)
            };
        while base < x1 {
            for attempt in 0..24 {
                let x = base + rng.range(-1.0, 1.0) * (attempt as f32 * 0.6).min(12.0);
                if place_rare(&mut p, &mut rng, what, x, attempt % 2 == 1) {
                    break;
                }
            }
            base += spacing * rng.range(0.6, 1.4);
        }
    }
    oncoming_traffic(&mut p, &mut Rng::derive(&[seq_key, 0x0C0]), x0, x1);
    let segments: Vec<Segment> = layout
        .segments
        .iter()
        .filter(|s| s.x1 > x0 - 30.0 && s.x0 < x1 + 30.0)
        .cloned()
        .collect();
    for seg in &segments {
        for side in 0..2 {
            let mut rng =
                Rng::derive(&[seq_key, 0xCA2, (seg.x0 * 10.0) as i64 as u64, side as u64]);
            parked(&mut p, &mut rng, seg, side);
        }
    }
    poles(&mut p, seq_key, x0 - 30.0, x1 + 30.0);
    for seg in &segments {
        for side in 0..2 {
            let mut rng =
                Rng::derive(&[seq_key, 0xF20, (seg.x0 * 10.0) as i64 as u64, side as u64]);
            if !seg.sides[side].cross {
                frontage(&mut p, &mut rng, seg, side);
                verge(&mut p, &mut rng, seg, side);
            }
        }
    }
    p
}

/// What one placement attempt of [`along_street`] came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attempt {
    /// Placed: go on to the next spot.
    Placed,
    /// Not placed: try again at this spot.
    Retry,
    /// Nothing can go at this spot: go on to the next.
    GiveUp,
}

/// Walks world x from `x0` (plus up to `start` metres) to `x1`, a spot every `gap` metres
/// (drawn), and makes up to `attempts` calls of `place(rng, x)` at each spot until one
/// places something. Returns how many were placed.
pub fn along_street(
    rng: &mut Rng,
    (x0, x1): (f32, f32),
    start: f32,
    gap: (f32, f32),
    attempts: usize,
    mut place: impl FnMut(&mut Rng, f32) -> Attempt,
) -> usize {
    let mut x = x0 + rng.range(0.0, start);
    let mut placed = 0;
    while x < x1 {
        for _ in 0..attempts {
            match place(rng, x) {
                Attempt::Placed => {
                    placed += 1;
                    break;
                }
                Attempt::Retry => {}
                Attempt::GiveUp => break,
            }
        }
        x += rng.range(gap.0, gap.1);
    }
    placed
}

/// Heading that makes local +x point along the street (0) or against it (pi).
fn along(rng: &mut Rng) -> f32 {
    (if rng.chance(0.5) { 0.0 } else { PI }) + rng.range(-0.05, 0.05)
}

fn sidewalk_e(rng: &mut Rng, s: &Side, inset: f32) -> f32 {
    let lo = s.sidewalk_start() + inset;
    let hi = (s.verge_start() - inset).max(lo);
    rng.range(lo, hi)
}

/// Places one object of a rare class near x; `alternative` picks the second-choice spot
/// (a parking strip instead of the oncoming lane) for riders and large vehicles.
fn place_rare(p: &mut Populator<'_>, rng: &mut Rng, what: Rare, x: f32, alternative: bool) -> bool {
    let Some(seg) = p.segment(x) else {
        return false;
    };
    let mut side = rng.below(2);
    if seg.in_cross(x, side) {
        side = 1 - side;
        if seg.in_cross(x, side) {
            return false;
        }
    }
    let s = seg.sides[side];
    match what {
        Rare::Person => {
            let walking = rng.chance(0.6);
            let m = if walking && rng.chance(0.6) {
                Material::MovingPerson
            } else {
                Material::Person
            };
            let parts = objects::person(
                rng,
                m,
                if walking {
                    Gait::Walking
                } else {
                    Gait::Standing
                },
            );
            let yaw = if walking {
                along(rng)
            } else {
                rng.range(0.0, 2.0 * PI)
            };
            let ok = p.place(
                Kind::Person,
                parts,
                x,
                lateral(side, sidewalk_e(rng, &s, 0.4)),
                yaw,
                0.1,
            );
            if ok && rng.chance(0.3) {
                // A companion walking alongside.
                let parts = objects::person(
                    rng,
                    m,
                    if walking {
                        Gait::Walking
                    } else {
                        Gait::Standing
                    },
                );
                let dx = rng.range(0.7, 1.2);
                p.place(
                    Kind::Person,
                    parts,
                    x + dx,
                    lateral(side, sidewalk_e(rng, &s, 0.4)),
                    yaw,
                    0.1,
                );
            }
            ok
        }
        Rare::Bicycle => {
            let parts = objects::bicycle(rng, Material::Bicycle);
            let (e, yaw) = if rng.chance(0.5) {
                (s.verge_start() - 0.5, along(rng) + rng.range(-0.2, 0.2))
            } else {
                (
                    s.sidewalk_start() + 0.9,
                    FRAC_PI_2 * rng.sign() + rng.range(-0.2, 0.2),
                )
            };
            p.place(
                Kind::TwoWheeler,
                parts,
                x,
                lateral(side, e.max(0.5)),
                yaw,
                0.1,
            )
        }
        Rare::Motorcycle => {
            let parts = objects::motorcycle(rng, Material::Motorcycle);
            let e = if s.parking != Parking::None {
                s.parking_w / 2.0
            } else {
                s.sidewalk_start() + 0.6
            };
            p.place(
                Kind::TwoWheeler,
                parts,
                x,
                lateral(side, e),
                along(rng),
                0.15,
            )
        }
        Rare::Bicyclist => {
            let m = if rng.chance(0.7) {
                Material::MovingBicyclist
            } else {
                Material::Bicyclist
            };
            let parts = objects::rider(rng, m, false);
            let choice = rng.below(3);
            let (y, yaw) = match choice {
                0 => (lateral(side, sidewalk_e(rng, &s, 0.5)), along(rng)),
                1 if seg.sides[0].parking == Parking::Lane => {
                    (lateral(0, 1.0), rng.range(-0.05, 0.05))
                }
                _ => (ROAD_LEFT - 0.7, PI + rng.range(-0.05, 0.05)),
            };
            p.place(Kind::Rider, parts, x, y, yaw, 0.2)
        }
        Rare::Motorcyclist => {
            let m = if rng.chance(0.7) {
                Material::MovingMotorcyclist
            } else {
                Material::Motorcyclist
            };
            let parts = objects::rider(rng, m, true);
            if alternative && s.parking != Parking::None {
                p.place(
                    Kind::Rider,
                    parts,
                    x,
                    lateral(side, s.parking_w / 2.0),
                    along(rng),
                    0.3,
                )
            } else {
                p.place(
                    Kind::Rider,
                    parts,
                    x,
                    3.5 + rng.range(-0.4, 0.4),
                    PI + rng.range(-0.05, 0.05),
                    0.3,
                )
            }
        }
        Rare::Truck => {
            if (rng.chance(0.5) && !alternative) || s.parking == Parking::None {
                let parts = objects::truck(rng, Material::MovingTruck);
                p.place(
                    Kind::Vehicle,
                    parts,
                    x,
                    3.5,
                    PI + rng.range(-0.02, 0.02),
                    0.4,
                )
            } else {
                let parts = objects::truck(rng, Material::Truck);
                p.place(
                    Kind::Vehicle,
                    parts,
                    x,
                    lateral(side, s.parking_w / 2.0),
                    along(rng),
                    0.3,
                )
            }
        }
        Rare::OtherVehicle => {
            if (rng.chance(0.5) && !alternative) || s.parking == Parking::None {
                let parts = objects::bus(rng, Material::Bus);
                p.place(
                    Kind::Vehicle,
                    parts,
                    x,
                    3.5,
                    PI + rng.range(-0.02, 0.02),
                    0.4,
                )
            } else {
                let m = if rng.chance(0.8) {
                    Material::OtherVehicle
                } else {
                    Material::MovingOtherVehicle
                };
                let parts = objects::trailer(rng, m);
                p.place(
                    Kind::Vehicle,
                    parts,
                    x,
                    lateral(side, s.parking_w / 2.0),
                    along(rng),
                    0.3,
                )
            }
        }
    }
}

fn oncoming_traffic(p: &mut Populator<'_>, rng: &mut Rng, x0: f32, x1: f32) {
    let mut x = x0 - 20.0 + rng.range(0.0, 20.0);
    while x < x1 + 20.0 {
        let parts = objects::car(rng, Material::MovingCar);
        p.place(
            Kind::Vehicle,
            parts,
            x,
            3.5 + rng.range(-0.25, 0.25),
            PI + rng.range(-0.03, 0.03),
            0.5,
        );
        x += 12.0 - 45.0 * (1.0 - rng.f32()).max(1e-6).ln();
    }
}

fn parked(p: &mut Populator<'_>, rng: &mut Rng, seg: &Segment, side: usize) {
    let s = seg.sides[side];
    if s.parking == Parking::None {
        return;
    }
    let mut x = seg.x0 + rng.range(0.5, 3.0);
    while x < seg.x1 - 3.0 {
        if seg.in_cross(x, side) || seg.in_cross(x + 5.0, side) {
            x += 2.0;
            continue;
        }
        if rng.chance(0.6) {
            let parts = objects::car(rng, Material::Car);
            let len = parts_len(&parts);
            let y = lateral(side, s.parking_w / 2.0 + rng.range(-0.15, 0.15));
            p.place(Kind::Vehicle, parts, x + len / 2.0, y, along(rng), 0.2);
            x += len + rng.range(0.6, 2.5);
        } else {
            x += rng.range(3.0, 8.0);
        }
    }
}

fn parts_len(parts: &[Part]) -> f32 {
    let o = Object::new(Kind::Vehicle, V3::splat(0.0), 0.0, parts.to_vec());
    let (lo, hi) = o.local_bounds();
    hi.x - lo.x
}

fn poles(p: &mut Populator<'_>, seq_key: u64, x0: f32, x1: f32) {
    let mut rng = Rng::derive(&[seq_key, 0x9013]);
    let mut x = x0 + rng.range(0.0, 20.0);
    let mut side = rng.below(2);
    while x < x1 {
        if let Some(seg) = p.segment(x)
            && !seg.in_cross(x, side)
        {
            let s = seg.sides[side];
            let h = rng.range(5.5, 8.0);
            let y = lateral(side, s.sidewalk_start() + 0.35);
            // The lamp head (0.18 m half-width) stays clear of the ego corridor.
            let arm = rng.range(1.2, 2.0).min(y.abs() - EGO_CORRIDOR - 0.3);
            let parts = objects::street_lamp(h, arm, rng.below(3) as u8);
            let yaw = if side == 0 { 0.0 } else { PI };
            p.place(Kind::Pole, parts, x, y, yaw, 0.2);
        }
        x += rng.range(14.0, 22.0);
        side = 1 - side;
    }
    let mut rng = Rng::derive(&[seq_key, 0x5167]);
    let mut x = x0 + rng.range(0.0, 15.0);
    while x < x1 {
        let side = rng.below(2);
        if let Some(seg) = p.segment(x)
            && !seg.in_cross(x, side)
        {
            let s = seg.sides[side];
            let h = rng.range(2.3, 2.9);
            let parts = objects::sign_post(&mut rng, h);
            let yaw = if side == 0 { 0.0 } else { PI };
            p.place(
                Kind::Pole,
                parts,
                x,
                lateral(side, s.sidewalk_start() + 0.3),
                yaw,
                0.2,
            );
        }
        x += rng.range(8.0, 18.0);
    }
}

/// Heading that turns a building's facade (local -y) towards the road.
fn facing_road(side: usize) -> f32 {
    if side == 0 { PI } else { 0.0 }
}

fn frontage(p: &mut Populator<'_>, rng: &mut Rng, seg: &Segment, side: usize) {
    let s = seg.sides[side];
    let f0 = s.frontage_start();
    let len = seg.x1 - seg.x0;
    match s.frontage {
        Frontage::Buildings => {
            if s.setback > 1.5 && rng.chance(0.6) {
                let what = if rng.chance(0.6) {
                    Line::Fence
                } else {
                    Line::Hedge
                };
                line_of(p, rng, seg, side, f0 + 0.3, what);
            }
            buildings(p, rng, seg, side, f0 + s.setback, (5.0, 13.0), (8.0, 16.0));
            if s.setback > 1.5 {
                scatter(
                    p,
                    rng,
                    seg,
                    side,
                    (f0 + 1.0, f0 + s.setback - 0.8),
                    len / 12.0,
                    Plant::Bush,
                );
            }
        }
        Frontage::Park => {
            if rng.chance(0.5) {
                let what = if rng.chance(0.5) {
                    Line::Fence
                } else {
                    Line::Hedge
                };
                line_of(p, rng, seg, side, f0 + 0.5, what);
            }
            let area = len * 22.0;
            scatter(
                p,
                rng,
                seg,
                side,
                (f0 + 1.5, f0 + 24.0),
                area / 40.0,
                Plant::Tree,
            );
            scatter(
                p,
                rng,
                seg,
                side,
                (f0 + 1.0, f0 + 24.0),
                area / 60.0,
                Plant::Bush,
            );
        }
        Frontage::Yard => {
            line_of(p, rng, seg, side, f0 + 0.2, Line::Fence);
            let back = f0 + rng.range(4.0, 8.0);
            buildings(p, rng, seg, side, back, (4.5, 7.5), (8.0, 12.0));
            scatter(
                p,
                rng,
                seg,
                side,
                (f0 + 1.0, back - 0.8),
                len / 10.0,
                Plant::Bush,
            );
            scatter(
                p,
                rng,
                seg,
                side,
                (f0 + 1.5, back - 1.0),
                len / 14.0,
                Plant::Tree,
            );
        }
        Frontage::Lot => {
            for row in [f0 + 3.0, f0 + 8.5] {
                let mut x = seg.x0 + 1.5;
                while x < seg.x1 - 1.5 {
                    if rng.chance(0.65) {
                        let parts = objects::car(rng, Material::Car);
                        let yaw = FRAC_PI_2 * rng.sign() + rng.range(-0.06, 0.06);
                        p.place(Kind::Vehicle, parts, x, lateral(side, row), yaw, 0.1);
                    }
                    x += rng.range(2.5, 2.9);
                }
            }
            line_of(p, rng, seg, side, f0 + 12.5, Line::Fence);
            buildings(p, rng, seg, side, f0 + 15.0, (5.0, 10.0), (10.0, 16.0));
        }
        Frontage::Plaza => {
            let mut x = seg.x0 + rng.range(2.0, 6.0);
            while x < seg.x1 - 2.0 {
                p.place_tree(rng, x, lateral(side, f0 + 3.0));
                x += rng.range(8.0, 12.0);
            }
            let back = f0 + rng.range(8.0, 14.0);
            buildings(p, rng, seg, side, back, (6.0, 13.0), (10.0, 16.0));
        }
    }
}

fn buildings(
    p: &mut Populator<'_>,
    rng: &mut Rng,
    seg: &Segment,
    side: usize,
    facade_e: f32,
    h: (f32, f32),
    d: (f32, f32),
) {
    let mut x = seg.x0 + rng.range(0.0, 3.0);
    while x < seg.x1 - 5.0 {
        let l = rng.range(8.0, 28.0).min(seg.x1 - x);
        let depth = rng.range(d.0, d.1);
        let height = rng.range(h.0, h.1).min(12.0);
        let style = rng.below(8) as u8;
        let parts = objects::building(rng, l, depth, height, style);
        p.place(
            Kind::Building,
            parts,
            x + l / 2.0,
            lateral(side, facade_e + depth / 2.0),
            facing_road(side),
            0.0,
        );
        let gap = rng.range(0.0, 7.0);
        if gap > 2.0 && rng.chance(0.75) {
            let parts = objects::fence(gap - 0.4, rng.range(1.2, 2.0), rng.below(4) as u8);
            p.place(
                Kind::Fence,
                parts,
                x + l + gap / 2.0,
                lateral(side, facade_e + 0.3),
                0.0,
                0.0,
            );
        }
        x += l + gap;
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Line {
    Fence,
    Hedge,
}

/// A fence or hedge along the street at distance `e`, in pieces with gaps.
fn line_of(p: &mut Populator<'_>, rng: &mut Rng, seg: &Segment, side: usize, e: f32, what: Line) {
    let style = rng.below(4) as u8;
    let height = match what {
        Line::Fence => rng.range(1.0, 1.9),
        Line::Hedge => rng.range(0.9, 1.9),
    };
    let width = rng.range(0.7, 1.3);
    let mut x = seg.x0 + rng.range(0.3, 2.0);
    while x < seg.x1 - 2.0 {
        let l = rng.range(8.0, 20.0).min(seg.x1 - x - 0.3);
        if l < 1.5 {
            break;
        }
        let parts = match what {
            Line::Fence => objects::fence(l, height, style),
            Line::Hedge => objects::hedge(rng, l, width, height),
        };
        let off = if what == Line::Hedge {
            width / 2.0
        } else {
            0.0
        };
        p.place(
            if what == Line::Fence {
                Kind::Fence
            } else {
                Kind::Plant
            },
            parts,
            x + l / 2.0,
            lateral(side, e + off),
            0.0,
            0.05,
        );
        x += l + rng.range(0.8, 2.5);
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Plant {
    Tree,
    Bush,
}

/// `count` plants at random spots of the band [e.0, e.1] of the segment side.
fn scatter(
    p: &mut Populator<'_>,
    rng: &mut Rng,
    seg: &Segment,
    side: usize,
    e: (f32, f32),
    count: f32,
    what: Plant,
) {
    if e.1 <= e.0 {
        return;
    }
    let n = count.floor() as usize + usize::from(rng.f32() < count.fract());
    for _ in 0..n {
        let x = rng.range(seg.x0 + 0.5, seg.x1 - 0.5);
        let ee = rng.range(e.0, e.1);
        match what {
            Plant::Tree => {
                p.place_tree(rng, x, lateral(side, ee));
            }
            Plant::Bush => {
                let parts = objects::bush(rng);
                let yaw = rng.range(0.0, 2.0 * PI);
                p.place(Kind::Plant, parts, x, lateral(side, ee), yaw, 0.1);
            }
        }
    }
}

fn verge(p: &mut Populator<'_>, rng: &mut Rng, seg: &Segment, side: usize) {
    let s = seg.sides[side];
    let mid = s.verge_start() + s.verge_w / 2.0;
    match s.verge {
        Verge::None => {}
        Verge::Grass | Verge::Paved => {
            let spacing = if s.verge == Verge::Paved {
                (10.0, 14.0)
            } else {
                (6.0, 11.0)
            };
            let mut x = seg.x0 + rng.range(1.0, spacing.0);
            while x < seg.x1 - 1.0 {
                let big = s.verge_w >= 1.4 || s.verge == Verge::Paved;
                if big {
                    p.place_tree(rng, x, lateral(side, mid));
                } else {
                    let parts = objects::bush(rng);
                    let yaw = rng.range(0.0, 2.0 * PI);
                    p.place(Kind::Plant, parts, x, lateral(side, mid), yaw, 0.05);
                }
                if s.verge == Verge::Grass && rng.chance(0.3) {
                    let parts = objects::bush(rng);
                    p.place(
                        Kind::Plant,
                        parts,
                        x + spacing.0 / 2.0,
                        lateral(side, mid),
                        0.0,
                        0.05,
                    );
                }
                x += rng.range(spacing.0, spacing.1);
            }
        }
        Verge::Hedge => line_of(p, rng, seg, side, s.verge_start() + 0.1, Line::Hedge),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_rare_class_appears_early_in_every_sequence() {
        use Material::*;
        let groups: [&[Material]; 7] = [
            &[Truck, MovingTruck],
            &[Bus, OtherVehicle, MovingOtherVehicle],
            &[Motorcyclist, MovingMotorcyclist],
            &[Bicyclist, MovingBicyclist],
            &[Motorcycle],
            &[Bicycle],
            &[Person, MovingPerson],
        ];
        for seed in 0..40u64 {
            let layout = StreetLayout::generate(seed, -70.0, 200.0);
            let p = populate(&layout, seed, -40.0, 160.0, 0.0);
            for g in groups {
                let found = p.objects.iter().any(|o| {
                    o.pos.x > 5.0
                        && o.pos.x < 70.0
                        && o.parts.iter().any(|q| {
                            g.iter()
                                .any(|m| crate::material::code_of(q.cell) == *m as u8)
                        })
                });
                assert!(found, "seed {seed}: none of {g:?} within 5..70 m");
            }
        }
    }

    #[test]
    fn every_rare_class_is_placed_and_nothing_blocks_the_ego_lane() {
        let layout = StreetLayout::generate(9, -60.0, 400.0);
        let p = populate(&layout, 9, -40.0, 300.0, 0.0);
        let mut have = std::collections::BTreeSet::new();
        for o in &p.objects {
            for part in &o.parts {
                have.insert(crate::material::code_of(part.cell));
            }
            let r = footprint(o);
            assert!(
                !(r.y0 < EGO_CORRIDOR && r.y1 > -EGO_CORRIDOR),
                "{:?} at {:?} blocks the ego lane",
                o.kind,
                r
            );
        }
        use Material::*;
        for m in [
            Car,
            Bicycle,
            Motorcycle,
            Person,
            Building,
            Fence,
            Vegetation,
            Trunk,
            Pole,
            TrafficSign,
        ] {
            assert!(have.contains(&(m as u8)), "{m:?} missing");
        }
        assert!(have.contains(&(Truck as u8)) || have.contains(&(MovingTruck as u8)));
        assert!(have.contains(&(Bus as u8)) || have.contains(&(OtherVehicle as u8)));
        assert!(have.contains(&(Bicyclist as u8)) || have.contains(&(MovingBicyclist as u8)));
        assert!(have.contains(&(Motorcyclist as u8)) || have.contains(&(MovingMotorcyclist as u8)));
        // No two footprints of vehicles overlap.
        let cars: Vec<Rect> = p
            .objects
            .iter()
            .filter(|o| o.kind == Kind::Vehicle)
            .map(footprint)
            .collect();
        for i in 0..cars.len() {
            for j in i + 1..cars.len() {
                assert!(!cars[i].overlaps(&cars[j]));
            }
        }
    }
}
