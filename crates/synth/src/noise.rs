//! Procedural value noise (lattice hashes, smooth trilinear interpolation, fractal sums),
//! used for class textures in the images, irregular vegetation and debris shapes, and
//! terrain bumps. Stateless: the same point and salt always give the same value.

use crate::rng::{mix64, unit};

/// The hash of an integer lattice point, uniform in [0, 1).
#[inline]
pub fn lattice(x: i32, y: i32, z: i32, salt: u64) -> f32 {
    let h = (x as u32 as u64).wrapping_mul(0x8CB9_2BA7_2F3D_8DD7)
        ^ (y as u32 as u64)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .rotate_left(21)
        ^ (z as u32 as u64)
            .wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            .rotate_left(42)
        ^ salt;
    unit(mix64(h))
}

/// `floor` as an integer, without the slow software `floorf` of the baseline x86-64 target.
#[inline]
pub fn ifloor(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x { i - 1 } else { i }
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Smooth value noise in [0, 1) at a 3-D point (lattice spacing 1).
pub fn value3(p: [f32; 3], salt: u64) -> f32 {
    let (x, y, z) = (ifloor(p[0]), ifloor(p[1]), ifloor(p[2]));
    let f = [x as f32, y as f32, z as f32];
    let t = [
        smooth(p[0] - f[0]),
        smooth(p[1] - f[1]),
        smooth(p[2] - f[2]),
    ];
    let c = |dx: i32, dy: i32, dz: i32| lattice(x + dx, y + dy, z + dz, salt);
    let x00 = lerp(c(0, 0, 0), c(1, 0, 0), t[0]);
    let x10 = lerp(c(0, 1, 0), c(1, 1, 0), t[0]);
    let x01 = lerp(c(0, 0, 1), c(1, 0, 1), t[0]);
    let x11 = lerp(c(0, 1, 1), c(1, 1, 1), t[0]);
    lerp(lerp(x00, x10, t[1]), lerp(x01, x11, t[1]), t[2])
}

/// Smooth value noise in [0, 1) at a 2-D point.
pub fn value2(px: f32, py: f32, salt: u64) -> f32 {
    let (x, y) = (ifloor(px), ifloor(py));
    let (fx, fy) = (x as f32, y as f32);
    let (tx, ty) = (smooth(px - fx), smooth(py - fy));
    let a = lerp(lattice(x, y, 0, salt), lattice(x + 1, y, 0, salt), tx);
    let b = lerp(
        lattice(x, y + 1, 0, salt),
        lattice(x + 1, y + 1, 0, salt),
        tx,
    );
    lerp(a, b, ty)
}

/// Fractal sum of `octaves` octaves of [`value3`], normalised to [0, 1).
pub fn fbm3(p: [f32; 3], octaves: u32, salt: u64) -> f32 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp
            * value3(
                [p[0] * freq, p[1] * freq, p[2] * freq],
                salt.wrapping_add(u64::from(o).wrapping_mul(0x632B_E59B_D9B4_E019)),
            );
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    if norm > 0.0 { sum / norm } else { 0.0 }
}

/// Fractal sum of `octaves` octaves of [`value2`], normalised to [0, 1).
pub fn fbm2(px: f32, py: f32, octaves: u32, salt: u64) -> f32 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp
            * value2(
                px * freq,
                py * freq,
                salt.wrapping_add(u64::from(o).wrapping_mul(0x632B_E59B_D9B4_E019)),
            );
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    if norm > 0.0 { sum / norm } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_interpolates_the_lattice_and_stays_in_range() {
        // At integer points value noise equals the lattice hash.
        assert_eq!(value3([3.0, -2.0, 5.0], 9), lattice(3, -2, 5, 9));
        assert_eq!(value2(-4.0, 7.0, 1), lattice(-4, 7, 0, 1));
        let mut lo = 1.0f32;
        let mut hi = 0.0f32;
        for i in 0..2000 {
            let p = [i as f32 * 0.137, i as f32 * -0.071, i as f32 * 0.029];
            let v = fbm3(p, 3, 4);
            assert!((0.0..1.0).contains(&v));
            lo = lo.min(v);
            hi = hi.max(v);
            // Continuity: a tiny step changes the value a little.
            let w = value3([p[0] + 1e-3, p[1], p[2]], 4);
            assert!((w - value3(p, 4)).abs() < 0.01);
        }
        assert!(hi - lo > 0.3, "noise has contrast: {lo}..{hi}");
    }
}
