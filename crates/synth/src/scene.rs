//! The world of one sequence: its street layout and every object placed along it
//! (in-distribution objects, known-class clutter on the road and, for OOD sequences,
//! planted anomalies), generated once up front for the whole stretch of street the
//! sequence's frames can see.

use crate::anomalies;
use crate::clutter;
use crate::populate::populate;
use crate::shapes::{Kind, Object};
use crate::world::StreetLayout;

/// How far beyond the last pose the world extends (what the camera can still resolve).
pub const LOOK_AHEAD: f32 = 110.0;
/// How far behind the first pose the world starts (the visibility casts use earlier
/// virtual camera positions).
pub const LOOK_BEHIND: f32 = 40.0;

/// A sequence's world.
#[derive(Debug, Clone)]
pub struct World {
    /// The street.
    pub layout: StreetLayout,
    /// Every object, in placement order (later objects overwrite earlier ones where they
    /// overlap).
    pub objects: Vec<Object>,
}

impl World {
    /// The world of stream `seq_key` for poses whose world x spans [x_first, x_last];
    /// `ood` plants anomalies from a few metres ahead of the first pose to the far edge of
    /// the last frame's grid (`grid_reach` metres ahead of it).
    pub fn generate(seq_key: u64, x_first: f32, x_last: f32, grid_reach: f32, ood: bool) -> World {
        let x0 = x_first - LOOK_BEHIND;
        let x1 = x_last + LOOK_AHEAD;
        let mut layout = StreetLayout::generate(seq_key, x0 - 30.0, x1 + 30.0);
        layout.guarantee_ground_classes(x_first);
        let mut p = populate(&layout, seq_key, x0, x1, x_first);
        if ood {
            anomalies::plant(
                &mut p,
                seq_key,
                x_first + 6.0,
                x_last + grid_reach.max(8.0) - 2.0,
            );
        }
        // After the anomalies, so that adding clutter leaves where they stand unchanged.
        clutter::scatter_on_road(&mut p, seq_key, x0, x1);
        let objects = p.objects;
        World { layout, objects }
    }

    /// The planted anomalies.
    pub fn anomalies(&self) -> impl Iterator<Item = &Object> {
        self.objects.iter().filter(|o| o.kind == Kind::Anomaly)
    }
}
