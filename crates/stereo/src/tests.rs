//! The matcher on synthetic pairs of known disparity: a value-noise texture seen by a left
//! and a right camera, sampled at the exact sub-pixel positions a rectified rig would see.

use super::*;

/// A smooth random texture: two octaves of bilinear value noise (lattice 2 and 5 px).
fn texture(u: f64, v: f64, seed: u64) -> f64 {
    fn lattice(i: i64, j: i64, seed: u64) -> f64 {
        let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ seed;
        h ^= h >> 31;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 29;
        (h >> 11) as f64 / (1u64 << 53) as f64
    }
    fn octave(u: f64, v: f64, cell: f64, seed: u64) -> f64 {
        let (x, y) = (u / cell, v / cell);
        let (i, j) = (x.floor(), y.floor());
        let (fx, fy) = (x - i, y - j);
        let (i, j) = (i as i64, j as i64);
        let a = lattice(i, j, seed) * (1.0 - fx) + lattice(i + 1, j, seed) * fx;
        let b = lattice(i, j + 1, seed) * (1.0 - fx) + lattice(i + 1, j + 1, seed) * fx;
        a * (1.0 - fy) + b * fy
    }
    0.65 * octave(u, v, 2.0, seed) + 0.35 * octave(u, v, 5.0, seed ^ 0x55)
}

fn grey(w: usize, h: usize, f: impl Fn(usize, usize) -> f64) -> GrayImage {
    let data = (0..w * h)
        .map(|i| (f(i % w, i / w) * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect();
    GrayImage::new(w, h, data).unwrap()
}

/// A pair whose left pixel (x, y) has disparity `disp(x, y)`, for a surface whose texture
/// is painted in left-image coordinates: the right pixel xr sees the left point xl with
/// xl - disp(xl, y) = xr (found by fixed-point iteration; `disp` varies slowly).
fn pair(w: usize, h: usize, disp: impl Fn(f64, usize) -> f64, seed: u64) -> (GrayImage, GrayImage) {
    let left = grey(w, h, |x, y| texture(x as f64, y as f64, seed));
    let right = grey(w, h, |x, y| {
        let mut xl = x as f64 + disp(x as f64, y);
        for _ in 0..20 {
            xl = x as f64 + disp(xl, y);
        }
        texture(xl, y as f64, seed)
    });
    (left, right)
}

fn run(left: &GrayImage, right: &GrayImage, params: Params) -> Vec<f32> {
    Matcher::new(params)
        .unwrap()
        .disparity(left, right)
        .unwrap()
        .to_vec()
}

/// Absolute errors of the valid pixels in columns `x0..` and rows `r`, and the valid share.
fn errors(
    d: &[f32],
    w: usize,
    x0: usize,
    rows: std::ops::Range<usize>,
    truth: impl Fn(usize, usize) -> f64,
) -> (Vec<f64>, f64) {
    let mut e = Vec::new();
    let mut n = 0;
    for y in rows {
        for x in x0..w - 4 {
            n += 1;
            let v = d[y * w + x];
            if v >= 0.0 {
                e.push((f64::from(v) - truth(x, y)).abs());
            }
        }
    }
    e.sort_by(f64::total_cmp);
    let share = e.len() as f64 / n as f64;
    (e, share)
}

fn quantile(e: &[f64], q: f64) -> f64 {
    e[((e.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn a_constant_disparity_is_recovered() {
    let (w, h) = (120, 60);
    let (l, r) = pair(w, h, |_, _| 11.0, 1);
    let d = run(&l, &r, Params::for_image(32, w, h));
    let (e, share) = errors(&d, w, 11 + 4, 3..h - 3, |_, _| 11.0);
    assert!(share > 0.97, "valid share {share}");
    assert!(
        quantile(&e, 1.0) < 0.25,
        "largest error {}",
        quantile(&e, 1.0)
    );
}

#[test]
fn planar_disparities_are_recovered_to_a_quarter_pixel() {
    // A ground-like plane (disparity growing down the rows, non-integer everywhere) and a
    // plane slanted across the columns.
    let (w, h) = (160, 90);
    for (name, disp) in [
        (
            "rows",
            Box::new(|_: f64, y: usize| 6.3 + 0.137 * y as f64) as Box<dyn Fn(f64, usize) -> f64>,
        ),
        ("columns", Box::new(|x: f64, _| 4.4 + 0.06 * x)),
    ] {
        let (l, r) = pair(w, h, &disp, 2);
        let d = run(&l, &r, Params::for_image(32, w, h));
        let (e, share) = errors(&d, w, 24, 3..h - 3, |x, y| disp(x as f64, y));
        let (median, p95) = (quantile(&e, 0.5), quantile(&e, 0.95));
        assert!(share > 0.9, "{name}: valid share {share}");
        assert!(
            median < 0.1 && p95 < 0.25,
            "{name}: median error {median}, 95th percentile {p95}"
        );
    }
}

#[test]
fn the_left_right_check_invalidates_the_occluded_strip() {
    // Background at disparity 6, a square in front at 20 over columns 60..100, rows 20..50:
    // the 14 background columns left of the square are hidden from the right camera.
    let (w, h, seed) = (140, 70, 3);
    let fg = |x: f64, y: usize| (60.0..100.0).contains(&x) && (20..50).contains(&y);
    let disp = |x: f64, y: usize| if fg(x, y) { 20.0 } else { 6.0 };
    let left = grey(w, h, |x, y| {
        if fg(x as f64, y) {
            texture(x as f64, y as f64, seed ^ 9)
        } else {
            texture(x as f64, y as f64, seed)
        }
    });
    let right = grey(w, h, |x, y| {
        let xf = x as f64 + 20.0;
        if fg(xf, y) {
            texture(xf, y as f64, seed ^ 9)
        } else {
            texture(x as f64 + 6.0, y as f64, seed)
        }
    });
    let d = run(&left, &right, Params::for_image(32, w, h));
    let strip: Vec<f32> = (24..46)
        .flat_map(|y| (48..58).map(move |x| (x, y)))
        .map(|(x, y)| d[y * w + x])
        .collect();
    let invalid = strip.iter().filter(|&&v| v < 0.0).count() as f64 / strip.len() as f64;
    assert!(
        invalid > 0.8,
        "only {invalid} of the occluded strip is invalid"
    );
    let (e, share) = errors(&d, w, 66, 24..46, |x, y| disp(x as f64, y));
    assert!(
        share > 0.8 && quantile(&e, 0.9) < 0.5,
        "square and background right of it: share {share}, 90th percentile {}",
        quantile(&e, 0.9)
    );
    // Nothing invalid is reported with a disparity, and no depth is invented there.
    let rig = StereoRig {
        focal: 1000.0,
        baseline: 0.5,
    };
    for &v in &d {
        let z = rig.depth(v, 1e4);
        assert!(
            if v > 0.0 {
                z == (500.0 / f64::from(v)) as f32
            } else {
                z == 0.0
            },
            "disparity {v}: depth {z}"
        );
    }
}

#[test]
fn threads_and_simd_do_not_change_a_bit() {
    let (w, h) = (150, 77);
    let (l, r) = pair(w, h, |x, y| 5.0 + 0.05 * x + 0.1 * y as f64, 4);
    let params = Params::for_image(48, w, h);
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run(&l, &r, params.clone()))
    };
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let one = on(1);
    assert_eq!(bits(&one), bits(&on(3)), "1 vs 3 threads");
    assert_eq!(bits(&one), bits(&on(2)), "1 vs 2 threads");
    simd::force_baseline(true);
    let baseline = on(2);
    simd::force_baseline(false);
    assert_eq!(
        bits(&one),
        bits(&baseline),
        "AVX2 vs the baseline instructions"
    );
    // And a matcher reused for a second pair gives what a fresh one gives.
    let mut m = Matcher::new(params.clone()).unwrap();
    let (l2, r2) = pair(w, h, |_, _| 9.0, 5);
    let _ = m.disparity(&l2, &r2).unwrap();
    assert_eq!(
        bits(m.disparity(&l, &r).unwrap()),
        bits(&one),
        "reused buffers"
    );
}

#[test]
fn tiny_and_odd_sizes_do_not_panic() {
    for (w, h) in [
        (0, 0),
        (0, 5),
        (1, 1),
        (1, 7),
        (7, 1),
        (2, 3),
        (9, 7),
        (17, 3),
        (31, 2),
        (33, 33),
    ] {
        let l = grey(w, h, |x, y| texture(x as f64, y as f64, 6));
        let r = grey(w, h, |x, y| texture(x as f64 + 2.0, y as f64, 6));
        for d_n in [2, 16, 40] {
            let d = run(&l, &r, Params::for_image(d_n, w, h));
            assert_eq!(d.len(), w * h);
            assert!(
                d.iter()
                    .all(|v| *v == INVALID || (*v >= 0.0 && (*v as usize) < d_n)),
                "{w}x{h}, {d_n}: {d:?}"
            );
        }
    }
    let a = grey(4, 4, |_, _| 0.5);
    let b = grey(5, 4, |_, _| 0.5);
    assert!(
        Matcher::new(Params::new(16))
            .unwrap()
            .disparity(&a, &b)
            .unwrap_err()
            .to_string()
            .contains("4x4")
    );
    for bad in [
        Params {
            disparities: 1,
            ..Params::new(16)
        },
        Params {
            p2: 5,
            p1: 10,
            ..Params::new(16)
        },
        Params {
            uniqueness: 90,
            ..Params::new(16)
        },
    ] {
        assert!(Matcher::new(bad).is_err());
    }
}
