//! Lighting and background of a sequence: the sun (direction, colour), sky light, haze, and
//! what rays that leave the voxelised world see: the ground plane continuing the street
//! beyond the window, a hazy skyline of distant buildings and trees just above the horizon,
//! and a sky gradient with a sun glow and procedural clouds.

use crate::appearance::{Rgb, albedo};
use crate::material::cell;
use crate::math::V3;
use crate::noise::{fbm2, value2};
use crate::rng::{Rng, key};
use crate::world::{ROAD_Z, StreetLayout};

/// Lighting of one sequence.
#[derive(Debug, Clone)]
pub struct Environment {
    /// Unit vector towards the sun (world frame).
    pub sun: V3,
    /// Direct light colour.
    pub sun_colour: Rgb,
    /// Sky (ambient) light colour.
    pub ambient: Rgb,
    /// Sky colour at the zenith.
    pub zenith: Rgb,
    /// Sky colour at the horizon (also the haze colour).
    pub horizon: Rgb,
    /// Haze distance, metres (contrast halves at ~0.7 of it).
    pub fog_dist: f32,
    /// Cloud cover in [0, 1].
    pub clouds: f32,
    /// Exposure multiplier.
    pub exposure: f32,
    salt: u64,
}

impl Environment {
    /// The lighting of stream `seq_key`.
    pub fn new(seq_key: u64) -> Environment {
        let mut r = Rng::derive(&[seq_key, 0x5C1]);
        let az = r.range(0.0, std::f32::consts::TAU);
        let el = r.range(0.45, 1.05);
        let sun = V3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let clouds = r.range(0.0, 0.8);
        let dim = 1.0 - 0.35 * clouds;
        Environment {
            sun,
            sun_colour: [0.78 * dim, 0.75 * dim, 0.68 * dim],
            ambient: [0.42, 0.45, 0.5],
            zenith: [0.3 + 0.2 * clouds, 0.48 + 0.15 * clouds, 0.82],
            horizon: [0.78, 0.82, 0.88],
            fog_dist: r.range(160.0, 320.0),
            clouds,
            exposure: r.range(0.95, 1.1),
            salt: key(&[seq_key, 0x5C2]),
        }
    }

    /// Blends `c` seen at distance `dist` towards the haze colour.
    #[inline]
    pub fn haze(&self, c: Rgb, dist: f32) -> Rgb {
        let f = 1.0 - (-dist / self.fog_dist).exp();
        [
            c[0] + (self.horizon[0] - c[0]) * f,
            c[1] + (self.horizon[1] - c[1]) * f,
            c[2] + (self.horizon[2] - c[2]) * f,
        ]
    }

    /// The sky seen along unit direction `d`.
    pub fn sky(&self, d: V3) -> Rgb {
        let el = d.z.clamp(-1.0, 1.0).asin().max(0.0);
        let t = (el / 0.9).clamp(0.0, 1.0).powf(0.6);
        let mut c: Rgb =
            std::array::from_fn(|i| self.horizon[i] + (self.zenith[i] - self.horizon[i]) * t);
        let glow =
            d.dot(self.sun).max(0.0).powi(48) * 0.6 + d.dot(self.sun).max(0.0).powi(6) * 0.12;
        if d.z > 0.02 {
            let (px, py) = (d.x / d.z * 0.35, d.y / d.z * 0.35);
            let n = fbm2(px, py, 4, self.salt);
            let cover =
                ((n - (0.75 - 0.35 * self.clouds)) / 0.15).clamp(0.0, 1.0) * (d.z * 6.0).min(1.0);
            let grey = 0.9 - 0.25 * value2(px * 3.0, py * 3.0, self.salt ^ 1) * self.clouds;
            for ci in c.iter_mut() {
                *ci += (grey - *ci) * cover;
            }
        }
        [c[0] + glow, c[1] + glow * 0.95, c[2] + glow * 0.8]
    }

    /// Elevation (radians) of the distant skyline at world azimuth `az`.
    pub fn skyline(&self, az: f32) -> f32 {
        0.004 + 0.05 * fbm2(az * 5.0, 0.0, 3, self.salt ^ 7).powi(2)
    }

    /// A ray that left the world window: (colour, depth z if it hit the distant ground).
    /// `o` and `d` are world-frame (d not necessarily unit, camera-z parametrised);
    /// `t_exit` is where it left the window.
    pub fn background(
        &self,
        layout: &StreetLayout,
        o: V3,
        d: V3,
        t_exit: f32,
    ) -> (Rgb, Option<f32>) {
        let len = d.len();
        let u = d * (1.0 / len);
        if d.z < 0.0 {
            let t = (ROAD_Z - o.z) / d.z;
            if t >= t_exit * 0.999 {
                let p = o + d * t;
                let (m, _) = layout.ground(p.x, p.y);
                let base = albedo(cell(m, 0), p, V3::new(0.0, 0.0, 1.0));
                let lit = self.ambient[0] + self.sun_colour[0] * self.sun.z.max(0.0);
                let c = [base[0] * lit, base[1] * lit, base[2] * lit];
                return (self.haze(c, t * len), Some(t));
            }
        }
        let az = u.y.atan2(u.x);
        let el = u.z.clamp(-1.0, 1.0).asin();
        if el < self.skyline(az) {
            let tone = 0.25 + 0.15 * value2(az * 40.0, el * 60.0, self.salt ^ 9);
            let base = [tone * 0.8, tone, tone * 0.85];
            return (self.haze(base, 900.0), None);
        }
        (self.sky(u), None)
    }
}
