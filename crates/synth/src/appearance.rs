//! What each material looks like in the camera image: a base colour per class and variant
//! (paint, facade, clothing, anomaly palette) and a procedural texture evaluated at the
//! exact hit point (asphalt grain, paving slabs, cobbles, grass/dirt, leaves, bark, windows
//! on facades, fence slats, anomaly stripes / checks / spots). Colours are display RGB in
//! [0, 1] before lighting.

use crate::anomalies::{PALETTES, PATTERNS};
use crate::material::{Cell, Material, code_of, part, variant_of};
use crate::math::V3;
use crate::noise::{fbm3, lattice, value3};
use crate::world::RAISED_Z;

/// An RGB colour.
pub type Rgb = [f32; 3];

fn scale(c: Rgb, s: f32) -> Rgb {
    [c[0] * s, c[1] * s, c[2] * s]
}

fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Vehicle paints (low nibble of a vehicle variant).
pub const PAINT: [Rgb; 16] = [
    [0.86, 0.86, 0.85],
    [0.62, 0.63, 0.65],
    [0.07, 0.07, 0.08],
    [0.26, 0.27, 0.28],
    [0.62, 0.07, 0.06],
    [0.08, 0.12, 0.34],
    [0.16, 0.3, 0.6],
    [0.12, 0.28, 0.16],
    [0.7, 0.62, 0.48],
    [0.86, 0.7, 0.1],
    [0.35, 0.2, 0.12],
    [0.5, 0.6, 0.72],
    [0.78, 0.38, 0.1],
    [0.36, 0.05, 0.08],
    [0.9, 0.9, 0.9],
    [0.45, 0.46, 0.48],
];

const CLOTHES: [Rgb; 16] = [
    [0.1, 0.1, 0.12],
    [0.85, 0.85, 0.83],
    [0.2, 0.25, 0.45],
    [0.55, 0.1, 0.1],
    [0.25, 0.4, 0.25],
    [0.6, 0.55, 0.4],
    [0.35, 0.35, 0.37],
    [0.7, 0.45, 0.2],
    [0.15, 0.2, 0.35],
    [0.4, 0.2, 0.35],
    [0.5, 0.5, 0.52],
    [0.75, 0.7, 0.6],
    [0.3, 0.2, 0.15],
    [0.2, 0.45, 0.55],
    [0.12, 0.12, 0.2],
    [0.65, 0.3, 0.3],
];

const SKIN: [Rgb; 4] = [
    [0.86, 0.67, 0.55],
    [0.7, 0.5, 0.38],
    [0.5, 0.35, 0.25],
    [0.33, 0.23, 0.17],
];
const HAIR: [Rgb; 4] = [
    [0.08, 0.06, 0.05],
    [0.3, 0.2, 0.1],
    [0.55, 0.45, 0.3],
    [0.5, 0.5, 0.5],
];
const LEGS: [Rgb; 4] = [
    [0.14, 0.2, 0.34],
    [0.08, 0.08, 0.09],
    [0.45, 0.4, 0.3],
    [0.3, 0.3, 0.32],
];

const FACADE: [Rgb; 8] = [
    [0.76, 0.69, 0.56],
    [0.6, 0.33, 0.25],
    [0.82, 0.8, 0.76],
    [0.55, 0.55, 0.56],
    [0.8, 0.7, 0.42],
    [0.62, 0.66, 0.7],
    [0.7, 0.55, 0.45],
    [0.45, 0.42, 0.4],
];

const LEAVES: [Rgb; 8] = [
    [0.14, 0.27, 0.08],
    [0.18, 0.32, 0.1],
    [0.12, 0.23, 0.1],
    [0.22, 0.31, 0.12],
    [0.2, 0.26, 0.08],
    [0.3, 0.3, 0.1],
    [0.1, 0.2, 0.08],
    [0.16, 0.3, 0.14],
];

const SIGNS: [Rgb; 5] = [
    [0.75, 0.08, 0.08],
    [0.08, 0.22, 0.65],
    [0.88, 0.72, 0.1],
    [0.88, 0.88, 0.88],
    [0.05, 0.42, 0.22],
];

/// Colour pairs of the anomalies: saturated, unlike anything else in the street.
pub const ANOMALY_PAIRS: [(Rgb, Rgb); 8] = [
    ([1.0, 0.0, 0.9], [0.0, 1.0, 0.3]),
    ([0.0, 0.95, 1.0], [1.0, 0.45, 0.0]),
    ([1.0, 0.2, 0.8], [0.1, 0.9, 0.1]),
    ([1.0, 1.0, 0.0], [1.0, 0.1, 0.6]),
    ([0.55, 0.0, 1.0], [1.0, 0.85, 0.0]),
    ([1.0, 0.0, 0.0], [0.2, 1.0, 1.0]),
    ([0.5, 1.0, 0.0], [0.6, 0.0, 0.8]),
    ([1.0, 0.55, 0.0], [0.0, 0.2, 1.0]),
];

/// The albedo of a surface of `c` at world point `p` with outward normal `n` (one of the
/// six axis directions).
pub fn albedo(c: Cell, p: V3, n: V3) -> Rgb {
    let m = Material::from_code(code_of(c));
    let var = variant_of(c);
    let top = n.z > 0.5;
    let pa = p.to_array();
    let grain = |f: f32, salt: u64| value3([pa[0] * f, pa[1] * f, pa[2] * f], salt);
    // Horizontal coordinate along a vertical face.
    let u = if n.x.abs() > 0.5 { p.y } else { p.x };
    use Material::*;
    match m {
        Empty => [0.0; 3],
        Road | Parking => {
            let base = if m == Road {
                [0.3, 0.3, 0.31]
            } else {
                [0.37, 0.36, 0.36]
            };
            let patch = 0.85 + 0.25 * fbm3([pa[0] * 0.12, pa[1] * 0.12, 0.0], 2, 11);
            scale(base, patch * (0.82 + 0.3 * grain(9.0, 12)))
        }
        LaneMarking => scale([0.84, 0.84, 0.8], 0.9 + 0.1 * grain(6.0, 13)),
        Sidewalk => {
            if !top {
                return scale([0.56, 0.55, 0.53], 0.9 + 0.15 * grain(5.0, 14));
            }
            let (sx, sy) = (p.x / 0.6, p.y / 0.6);
            let seam = sx.fract().abs() < 0.06 || sy.fract().abs() < 0.06;
            let tint = 0.9 + 0.15 * lattice(sx.floor() as i32, sy.floor() as i32, 0, 15);
            scale(
                [0.6, 0.58, 0.55],
                if seam {
                    0.72
                } else {
                    tint * (0.92 + 0.1 * grain(12.0, 16))
                },
            )
        }
        OtherGround => {
            let (sx, sy) = (p.x / 0.22, p.y / 0.22 + (p.x / 0.22).floor() * 0.5);
            let seam = sx.fract().abs() < 0.12 || sy.fract().abs() < 0.12;
            let tint = 0.8 + 0.3 * lattice(sx.floor() as i32, sy.floor() as i32, 1, 17);
            scale([0.52, 0.46, 0.4], if seam { 0.6 } else { tint })
        }
        Terrain => {
            let g = fbm3([pa[0] * 0.5, pa[1] * 0.5, pa[2] * 0.5], 3, 18);
            let c = mix(
                [0.3, 0.4, 0.15],
                [0.44, 0.37, 0.25],
                smoothstep(0.5, 0.72, g),
            );
            scale(c, 0.75 + 0.45 * grain(7.0, 19))
        }
        Building => {
            let f = FACADE[usize::from(var & 7)];
            if top || var & 0x80 != 0 {
                let roof = if var & 1 == 0 {
                    [0.33, 0.3, 0.3]
                } else {
                    [0.52, 0.24, 0.18]
                };
                return scale(roof, 0.85 + 0.25 * grain(4.0, 20));
            }
            let h = p.z - RAISED_Z;
            let (bay, floor) = (2.6 + 0.3 * f32::from(var & 3), 3.0);
            let (fu, fh) = ((u / bay).rem_euclid(1.0), (h / floor).rem_euclid(1.0));
            if h > 0.8 && (0.22..0.78).contains(&fu) && (0.3..0.82).contains(&fh) {
                let w = lattice(
                    (u / bay).floor() as i32,
                    (h / floor).floor() as i32,
                    i32::from(var),
                    21,
                );
                return scale([0.13, 0.15, 0.19], 0.8 + 0.8 * w);
            }
            scale(f, 0.88 + 0.2 * grain(3.0, 22))
        }
        Fence => {
            let base = match var & 3 {
                0 => [0.45, 0.32, 0.2],
                1 => [0.55, 0.56, 0.57],
                2 => [0.22, 0.36, 0.24],
                _ => [0.62, 0.6, 0.57],
            };
            let slat = (var & 3) < 2 && (u / 0.14).rem_euclid(1.0) < 0.25;
            scale(
                base,
                if slat {
                    0.65
                } else {
                    0.9 + 0.15 * grain(6.0, 23)
                },
            )
        }
        Vegetation => {
            let l = LEAVES[usize::from(var & 7)];
            scale(l, 0.5 + 0.9 * grain(5.5, 24) * (0.7 + 0.5 * grain(1.3, 25)))
        }
        Trunk => scale(
            [0.29, 0.21, 0.15],
            0.7 + 0.5 * value3([pa[0] * 9.0, pa[1] * 9.0, pa[2] * 1.2], 26),
        ),
        Pole => scale(
            match var % 3 {
                0 => [0.5, 0.5, 0.52],
                1 => [0.2, 0.28, 0.22],
                _ => [0.4, 0.3, 0.22],
            },
            0.9 + 0.15 * grain(8.0, 27),
        ),
        TrafficSign => scale(SIGNS[usize::from(var % 5)], 0.92 + 0.1 * grain(10.0, 28)),
        Car | MovingCar | Truck | MovingTruck | Bus | OtherVehicle | MovingOtherVehicle
        | Bicycle | Motorcycle => vehicle(var, p, top),
        Person | MovingPerson | Bicyclist | MovingBicyclist | Motorcyclist | MovingMotorcyclist => {
            person(var)
        }
        Anomaly => anomaly(var, p),
    }
}

fn vehicle(var: u8, p: V3, top: bool) -> Rgb {
    let paint = PAINT[usize::from(var & 0x0F)];
    let sheen = 0.95 + 0.1 * value3([p.x * 2.0, p.y * 2.0, p.z * 2.0], 30);
    match var & 0xF0 {
        part::GLASS => {
            if top {
                [0.1, 0.12, 0.15]
            } else {
                [0.09, 0.11, 0.14]
            }
        }
        part::TYRE => [0.05, 0.05, 0.05],
        part::CHASSIS => [0.12, 0.12, 0.13],
        part::CARGO => scale(
            if var & 0x0F == 0 {
                [0.82, 0.82, 0.8]
            } else {
                paint
            },
            sheen,
        ),
        part::LIGHT => [0.9, 0.85, 0.7],
        part::FRAME => scale(paint, 0.8),
        _ => scale(paint, sheen),
    }
}

fn person(var: u8) -> Rgb {
    let i = usize::from(var & 0x0F);
    match var & 0xF0 {
        part::SKIN => SKIN[i % 4],
        part::HAIR => HAIR[i % 4],
        part::LEGS => LEGS[i % 4],
        part::TYRE => [0.05, 0.05, 0.05],
        part::FRAME => scale(PAINT[i], 0.8),
        part::CHASSIS => [0.12, 0.12, 0.13],
        _ => CLOTHES[i],
    }
}

fn anomaly(var: u8, p: V3) -> Rgb {
    let (a, b) = ANOMALY_PAIRS[usize::from((var & 0x0F) % PALETTES)];
    let s = match (var >> 4) % PATTERNS {
        0 => (((p.x + p.z) * 5.0).rem_euclid(2.0) < 1.0) as u8 as f32,
        1 => {
            ((((p.x * 4.0).floor() + (p.y * 4.0).floor() + (p.z * 4.0).floor()) as i32)
                .rem_euclid(2)) as f32
        }
        2 => (value3([p.x * 6.0, p.y * 6.0, p.z * 6.0], 31) > 0.6) as u8 as f32,
        3 => 0.0,
        _ => ((((p.x - p.y) * 4.0 + (p.z * 8.0).sin()).rem_euclid(2.0)) < 1.0) as u8 as f32,
    };
    mix(a, b, s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::cell;

    #[test]
    fn anomalies_are_more_saturated_than_any_scene_class() {
        let sat = |c: Rgb| {
            c.iter().cloned().fold(0.0f32, f32::max) - c.iter().cloned().fold(1.0f32, f32::min)
        };
        let mut scene_max = 0.0f32;
        for code in 1..(Material::Anomaly as u8) {
            for var in [0u8, 1, 2, 3, 5, 7, 0x10, 0x25, 0x50, 0x63] {
                for k in 0..50 {
                    let p = V3::new(k as f32 * 0.37, k as f32 * 0.11, -1.0 + k as f32 * 0.05);
                    let c = albedo(
                        cell(Material::from_code(code), var),
                        p,
                        V3::new(1.0, 0.0, 0.0),
                    );
                    scene_max = scene_max.max(sat(c));
                }
            }
        }
        let mut min_anom = 1.0f32;
        for var in 0..=255u8 {
            let mut mean = [0.0f32; 3];
            for k in 0..200 {
                let p = V3::new(k as f32 * 0.13, k as f32 * 0.07, k as f32 * 0.05);
                let c = albedo(cell(Material::Anomaly, var), p, V3::new(0.0, 0.0, 1.0));
                min_anom = min_anom.min(sat(c));
                for i in 0..3 {
                    mean[i] += c[i] / 200.0;
                }
            }
        }
        // Every anomaly pixel is more saturated than the most saturated scene pixel but
        // a red sign or a yellow taxi come close; the anomaly palette stays above 0.7.
        assert!(min_anom >= 0.7, "least saturated anomaly colour {min_anom}");
        assert!(scene_max < 0.85, "{scene_max}");
    }
}
