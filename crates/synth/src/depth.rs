//! Stereo-like depth maps from the exact ray-cast depth: a disparity error of
//! `DISPARITY_SIGMA` pixels on a `BASELINE` stereo rig gives a depth error growing with
//! depth squared (sigma_z = z^2 sigma_d / (f b)); the error is mostly spatially smooth
//! (block matching correlates neighbours) plus a little per-pixel noise. Invalid pixels
//! are 0: sky, depths beyond `MAX_DEPTH`, a sprinkling of random holes, and holes at
//! depth discontinuities (occlusion shadows of stereo matching).

use crate::noise::value2;
use crate::rng::{gauss, key, mix64, unit};
use rayon::prelude::*;

/// Stereo baseline of the KITTI colour cameras, metres.
pub const BASELINE: f64 = 0.54;
/// Disparity noise, pixels.
pub const DISPARITY_SIGMA: f64 = 0.15;
/// Depths beyond this are not reported (0).
pub const MAX_DEPTH: f32 = 80.0;
/// Fraction of random holes.
const HOLES: f32 = 0.01;

/// The noisy depth map of an exact one (`exact[v * width + u]`, 0 = no surface) for a
/// camera of focal length `fx` pixels.
pub fn stereo_depth(exact: &[f32], width: usize, fx: f64, frame_key: u64) -> Vec<f32> {
    let k = DISPARITY_SIGMA / (fx.max(1e-6) * BASELINE);
    let mut out = vec![0f32; exact.len()];
    let height = exact.len() / width.max(1);
    out.par_chunks_mut(width.max(1))
        .enumerate()
        .for_each(|(v, row)| {
            for (u, o) in row.iter_mut().enumerate() {
                let i = v * width + u;
                let z = exact[i];
                if z <= 0.0 || z > MAX_DEPTH {
                    continue;
                }
                let h = key(&[frame_key, i as u64]);
                if unit(mix64(h ^ 0xD0)) < HOLES {
                    continue;
                }
                // Occlusion shadow: the far side of a depth edge loses matches.
                let edge = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .any(|&(du, dv)| {
                        let (uu, vv) = (u as i64 + du, v as i64 + dv);
                        if uu < 0 || vv < 0 || uu >= width as i64 || vv >= height as i64 {
                            return false;
                        }
                        let n = exact[vv as usize * width + uu as usize];
                        n > 0.0 && n < z * 0.85
                    });
                if edge && unit(mix64(h ^ 0xED)) < 0.4 {
                    continue;
                }
                let smooth = (value2(u as f32 / 9.0, v as f32 / 9.0, frame_key) - 0.5) * 3.4;
                let noise = 0.8 * smooth + 0.45 * gauss(h);
                let sigma = f64::from(z) * f64::from(z) * k;
                let noisy = ((f64::from(z) + sigma * f64::from(noise)) as f32).max(0.1);
                *o = if noisy > MAX_DEPTH { 0.0 } else { noisy };
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_grows_with_depth_squared_and_sky_is_zero() {
        let w = 200;
        let err = |z: f32| {
            let exact = vec![z; w * 100];
            let d = stereo_depth(&exact, w, 718.856, 3);
            let vals: Vec<f64> = d
                .iter()
                .filter(|x| **x > 0.0)
                .map(|x| f64::from(*x - z))
                .collect();
            let n = vals.len() as f64;
            assert!(n > 0.95 * (w * 100) as f64, "few holes at {z}: {n}");
            (vals.iter().map(|e| e * e).sum::<f64>() / n).sqrt()
        };
        let (e10, e40) = (err(10.0), err(40.0));
        let expected10 = 100.0 * DISPARITY_SIGMA / (718.856 * BASELINE);
        assert!(
            e10 > 0.5 * expected10 && e10 < 1.6 * expected10,
            "rms at 10 m {e10} vs {expected10}"
        );
        let ratio = e40 / e10;
        assert!(
            (10.0..22.0).contains(&ratio),
            "quadratic growth: ratio {ratio}"
        );
        let d = stereo_depth(&[0.0, 90.0, 5.0], 3, 718.856, 1);
        assert_eq!((d[0], d[1]), (0.0, 0.0));
    }
}
