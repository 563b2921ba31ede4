//! The street layout of a sequence's world: a straight street along world +x made of
//! segments, each with a cross-section per side (right = -y, left = +y) of bands going
//! outwards from the road edge: parking lane or bay, sidewalk, verge (grass, paving or
//! hedge), and the frontage (buildings, park, yard, parking lot or plaza). Gives the ground
//! material and surface height at any (x, y), which the voxeliser fills column by column.
//!
//! Heights (world z = velodyne z): the road surface is at -1.65 m (1.65 m under the sensor,
//! inside voxel layer 1 of the SemanticKITTI grid, [-1.8, -1.6)); kerbs, sidewalks and lawns
//! are one voxel higher (-1.45 m, inside layer 2). The world lattice starts at
//! `WORLD_LATTICE_Z` so that every horizontal surface lies three quarters up a label voxel,
//! the voxel that is labelled with it (see there).

use crate::material::Material;
use crate::noise::fbm2;
use crate::rng::{Rng, key};

/// Right edge of the road (the ego lane is [-1.9, 1.7]).
pub const ROAD_RIGHT: f32 = -1.9;
/// Left edge of the road (the oncoming lane is [1.7, 5.3]).
pub const ROAD_LEFT: f32 = 5.3;
/// The dashed centre line.
pub const LANE_LINE: f32 = 1.7;
/// Road surface height.
pub const ROAD_Z: f32 = -1.65;
/// Kerb / sidewalk / lawn height.
pub const RAISED_Z: f32 = -1.45;
/// World z of the bottom of the world's voxel lattice: 0.05 m under the label grids' floor
/// (the SemanticKITTI origin, -2.0 m). The world is voxelised, and rendered, on this
/// lattice, so every horizontal surface (road, sidewalk, roof, the top of an object) lies at
/// -2.0 + (k + 0.75) x 0.2 m: inside the label voxel whose centre is inside the surface's
/// cell, hence labelled with it, with 0.05 m to spare for the depth noise. Real labels behave
/// so: they are voxelised from the LiDAR points on the surfaces. A lattice aligned with the
/// label grid put every horizontal surface on a label-voxel face, and the noisy depth of the
/// road fell half into the empty voxels above it, which taught the network to ignore the
/// depth there, where the planted anomalies stand.
pub const WORLD_LATTICE_Z: f32 = -2.05;

/// The parking strip next to the road, if any.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parking {
    /// None: the sidewalk starts at the road edge.
    None,
    /// A parking lane of road surface (cars parked on the road).
    Lane,
    /// A parking bay (SemanticKITTI "parking").
    Bay,
}

/// The strip between sidewalk and frontage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verge {
    /// None.
    None,
    /// A lawn with street trees.
    Grass,
    /// Paving (other-ground).
    Paved,
    /// A hedge on a lawn.
    Hedge,
}

/// What lines the street beyond the verge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frontage {
    /// A row of buildings set back from the verge.
    Buildings,
    /// A park: lawn, trees, bushes.
    Park,
    /// Fenced gardens with houses.
    Yard,
    /// A parking lot with rows of cars.
    Lot,
    /// A paved square (other-ground).
    Plaza,
}

/// One side's cross-section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Side {
    /// Parking strip kind.
    pub parking: Parking,
    /// Its width (0 for none).
    pub parking_w: f32,
    /// Sidewalk width.
    pub sidewalk_w: f32,
    /// Verge kind.
    pub verge: Verge,
    /// Its width (0 for none).
    pub verge_w: f32,
    /// Frontage kind.
    pub frontage: Frontage,
    /// Distance from the frontage start to building facades.
    pub setback: f32,
    /// A side street joins here (the side is road over the segment's middle).
    pub cross: bool,
}

impl Side {
    /// Distance from the road edge to where the sidewalk starts.
    pub fn sidewalk_start(&self) -> f32 {
        self.parking_w
    }

    /// Distance from the road edge to where the verge starts.
    pub fn verge_start(&self) -> f32 {
        self.parking_w + self.sidewalk_w
    }

    /// Distance from the road edge to where the frontage starts.
    pub fn frontage_start(&self) -> f32 {
        self.parking_w + self.sidewalk_w + self.verge_w
    }

    fn random(rng: &mut Rng, cross: bool) -> Side {
        let parking =
            [Parking::None, Parking::Lane, Parking::Bay][rng.weighted(&[0.4, 0.45, 0.12])];
        let parking_w = match parking {
            Parking::None => 0.0,
            Parking::Lane => 2.2,
            Parking::Bay => 2.5,
        };
        let verge = [Verge::None, Verge::Grass, Verge::Paved, Verge::Hedge]
            [rng.weighted(&[0.25, 0.5, 0.03, 0.18])];
        let verge_w = match verge {
            Verge::None => 0.0,
            Verge::Grass => rng.range(1.2, 4.0),
            Verge::Paved => rng.range(1.0, 2.2),
            Verge::Hedge => rng.range(1.0, 1.6),
        };
        let frontage = [
            Frontage::Buildings,
            Frontage::Park,
            Frontage::Yard,
            Frontage::Lot,
            Frontage::Plaza,
        ][rng.weighted(&[0.62, 0.12, 0.21, 0.03, 0.015])];
        let setback = match frontage {
            Frontage::Buildings => {
                if rng.chance(0.3) {
                    0.0
                } else {
                    rng.range(1.0, 4.5)
                }
            }
            _ => 0.0,
        };
        Side {
            parking,
            parking_w,
            sidewalk_w: rng.range(2.2, 4.5),
            verge,
            verge_w,
            frontage,
            setback,
            cross,
        }
    }
}

/// A stretch of street with one cross-section.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Start (world x).
    pub x0: f32,
    /// End (world x).
    pub x1: f32,
    /// Right (index 0, y < 0) and left (index 1, y > 0) sides.
    pub sides: [Side; 2],
    /// Whether the dashed centre line is painted.
    pub centre_line: bool,
    /// Driveways (paved, other-ground) crossing verge and front yard, per side: x ranges.
    pub driveways: [Vec<(f32, f32)>; 2],
}

/// The x-range of a side street inside a segment with `cross` set.
pub const CROSS_KERB: f32 = 2.5;

impl Segment {
    /// True when (x, side) lies in a side street's opening.
    pub fn in_cross(&self, x: f32, side: usize) -> bool {
        self.sides[side].cross && x > self.x0 + CROSS_KERB && x < self.x1 - CROSS_KERB
    }
}

/// Distance outwards from the road edge of `side` at lateral position `y`
/// (negative on the road).
#[inline]
pub fn outward(side: usize, y: f32) -> f32 {
    if side == 0 {
        ROAD_RIGHT - y
    } else {
        y - ROAD_LEFT
    }
}

/// Lateral position of distance `e` outwards from the road edge of `side`.
#[inline]
pub fn lateral(side: usize, e: f32) -> f32 {
    if side == 0 {
        ROAD_RIGHT - e
    } else {
        ROAD_LEFT + e
    }
}

/// The street of one sequence.
#[derive(Debug, Clone)]
pub struct StreetLayout {
    /// Segments in x order, contiguous.
    pub segments: Vec<Segment>,
    salt: u64,
}

impl StreetLayout {
    /// The layout of stream `seq_key` covering world x in [x_start, x_end).
    pub fn generate(seq_key: u64, x_start: f32, x_end: f32) -> StreetLayout {
        let mut segments: Vec<Segment> = Vec::new();
        let mut x = x_start;
        let mut i = 0u64;
        while x < x_end {
            let mut rng = Rng::derive(&[seq_key, 0x5E6, i]);
            let prev_cross = segments
                .last()
                .is_some_and(|s: &Segment| s.sides.iter().any(|d| d.cross));
            let cross = !prev_cross && i > 0 && rng.chance(0.12);
            let len = if cross {
                rng.range(14.0, 18.0)
            } else {
                rng.range(25.0, 70.0)
            };
            let cross_sides = if cross {
                [[true, false], [false, true], [true, true]][rng.below(3)]
            } else {
                [false, false]
            };
            let sides = [
                Side::random(&mut rng, cross_sides[0]),
                Side::random(&mut rng, cross_sides[1]),
            ];
            let centre_line = rng.chance(0.6);
            let mut driveways: [Vec<(f32, f32)>; 2] = [Vec::new(), Vec::new()];
            for (side, d) in sides.iter().enumerate() {
                if d.cross
                    || !matches!(d.frontage, Frontage::Buildings | Frontage::Yard)
                    || d.verge == Verge::Hedge
                {
                    continue;
                }
                let mut dx = x + rng.range(3.0, 15.0);
                while dx < x + len - 4.0 {
                    if rng.chance(0.15) {
                        driveways[side].push((dx, dx + rng.range(2.0, 2.6)));
                    }
                    dx += rng.range(12.0, 30.0);
                }
            }
            segments.push(Segment {
                x0: x,
                x1: x + len,
                sides,
                centre_line,
                driveways,
            });
            x += len;
            i += 1;
        }
        StreetLayout {
            segments,
            salt: key(&[seq_key, 0x6E0]),
        }
    }

    /// Makes sure the street just ahead of `x_view` (where the first frame's grid starts)
    /// has a parking bay and a paved driveway, so that even a short sequence shows the
    /// rare ground classes "parking" and "other-ground".
    pub fn guarantee_ground_classes(&mut self, x_view: f32) {
        let (lo, hi) = (x_view + 8.0, x_view + 40.0);
        let Some(i) = (0..self.segments.len()).find(|&i| {
            let s = &self.segments[i];
            s.x1 > lo + 12.0 && s.x0 < hi && !s.sides.iter().any(|d| d.cross)
        }) else {
            return;
        };
        let seg = &mut self.segments[i];
        if !seg.sides.iter().any(|d| d.parking == Parking::Bay) {
            seg.sides[0].parking = Parking::Bay;
            seg.sides[0].parking_w = 2.5;
        }
        let x = seg.x0.max(lo) + 2.0;
        let has = seg
            .driveways
            .iter()
            .flatten()
            .any(|&(a, b)| b > lo && a < hi);
        if !has && x + 3.0 < seg.x1 {
            seg.driveways[1].push((x, x + 2.4));
            seg.sides[1].verge = if seg.sides[1].verge == Verge::Hedge {
                Verge::Grass
            } else {
                seg.sides[1].verge
            };
        }
    }

    /// The segment containing world x (the first or last one outside the covered range).
    pub fn segment_at(&self, x: f32) -> Option<&Segment> {
        let i = self.segments.partition_point(|s| s.x1 <= x);
        self.segments
            .get(i.min(self.segments.len().saturating_sub(1)))
    }

    /// Ground material and surface height at (x, y).
    pub fn ground(&self, x: f32, y: f32) -> (Material, f32) {
        let Some(seg) = self.segment_at(x) else {
            return (Material::Terrain, RAISED_Z);
        };
        if (ROAD_RIGHT..=ROAD_LEFT).contains(&y) {
            if seg.centre_line && (y - LANE_LINE).abs() < 0.1 && (x.rem_euclid(9.0)) < 3.0 {
                return (Material::LaneMarking, ROAD_Z);
            }
            return (Material::Road, ROAD_Z);
        }
        let side = if y < ROAD_RIGHT { 0 } else { 1 };
        let s = &seg.sides[side];
        if seg.in_cross(x, side) {
            return (Material::Road, ROAD_Z);
        }
        let e = outward(side, y);
        if e < s.sidewalk_start() {
            return (
                if s.parking == Parking::Bay {
                    Material::Parking
                } else {
                    Material::Road
                },
                ROAD_Z,
            );
        }
        if e < s.verge_start() {
            return (Material::Sidewalk, RAISED_Z);
        }
        if e < s.frontage_start() + s.setback.max(4.0)
            && seg.driveways[side].iter().any(|&(a, b)| x >= a && x < b)
        {
            return (Material::OtherGround, RAISED_Z);
        }
        if e < s.frontage_start() {
            return match s.verge {
                Verge::Paved => (Material::OtherGround, RAISED_Z),
                _ => (Material::Terrain, self.lawn_z(x, y)),
            };
        }
        match s.frontage {
            Frontage::Lot => (Material::Parking, ROAD_Z),
            Frontage::Plaza => (Material::OtherGround, RAISED_Z),
            _ => (Material::Terrain, self.lawn_z(x, y)),
        }
    }

    /// Lawn height: mostly kerb height with gentle bumps and dips.
    fn lawn_z(&self, x: f32, y: f32) -> f32 {
        let n = fbm2(x * 0.15, y * 0.15, 2, self.salt);
        if n > 0.68 {
            RAISED_Z + 0.2
        } else if n < 0.3 {
            ROAD_Z
        } else {
            RAISED_Z
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_contiguous_and_bands_are_ordered() {
        let l = StreetLayout::generate(11, -50.0, 800.0);
        assert!(l.segments[0].x0 == -50.0 && l.segments.last().unwrap().x1 >= 800.0);
        for w in l.segments.windows(2) {
            assert_eq!(w[0].x1, w[1].x0);
        }
        assert!(
            l.segments.iter().any(|s| s.sides.iter().any(|d| d.cross)),
            "some side streets"
        );
        for s in &l.segments {
            let x = (s.x0 + s.x1) / 2.0;
            assert_eq!(l.ground(x, 0.0), (Material::Road, ROAD_Z));
            for side in 0..2 {
                let d = &s.sides[side];
                if d.cross {
                    continue;
                }
                let mid_sidewalk = lateral(side, d.sidewalk_start() + d.sidewalk_w / 2.0);
                assert_eq!(l.ground(x, mid_sidewalk), (Material::Sidewalk, RAISED_Z));
                if d.parking == Parking::Bay {
                    assert_eq!(l.ground(x, lateral(side, 1.0)).0, Material::Parking);
                }
            }
        }
        // Lane markings: dashed, on the centre line only.
        let marked = l
            .segments
            .iter()
            .find(|s| s.centre_line && s.x0 > 0.0)
            .unwrap();
        let x0 = (marked.x0 / 9.0).ceil() * 9.0 + 1.0;
        if x0 < marked.x1 {
            assert_eq!(l.ground(x0, LANE_LINE).0, Material::LaneMarking);
            assert_eq!(l.ground(x0 + 4.0, LANE_LINE).0, Material::Road);
        }
    }
}
