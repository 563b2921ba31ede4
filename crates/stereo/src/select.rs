//! From the aggregated costs to a disparity map, per row (rows in parallel):
//! - the right image's integer disparities off the same volume: right pixel xr takes the d
//!   minimising `S(xr + d, d)`;
//! - the left pixel's best disparity d (the smallest on a tie), invalid when it is the last
//!   of the range (the surface is likely nearer than the range reaches), when it matches a
//!   pixel left of the right image, when a disparity that is not its neighbour costs less
//!   than `100 / (100 - uniqueness)` times as much, or when the right disparity at `x - d`
//!   differs from d by more than `lr_max_diff` (left-right consistency);
//! - sub-pixel: the grey-level sum of absolute differences of a 7 x 5 window at d - 1, d
//!   and d + 1, and the vertex of the symmetric V through them (equiangular fit: the SAD of
//!   a textured surface grows linearly away from the true disparity). Where the window's
//!   SAD has no strict minimum at d (a flat window), the parabola through the aggregated costs instead. On the
//!   tests' planar pairs the window fit halves the error of the aggregated parabola (95th
//!   percentile 0.15 px against 0.29 px), whose V-shaped costs (P1 on both sides) lock
//!   onto integers.
//!
//! Then [`remove_speckles`] invalidates small islands of disparity (one pass over the
//! image, in a fixed order).

use crate::{GrayImage, INVALID, Params};
use rayon::prelude::*;

/// Half width and half height of the sub-pixel window.
const WX: usize = 3;
const WY: usize = 2;
/// Columns of padding of the grey images: the window, plus the d + 1 neighbour.
const PAD_X: usize = WX + 1;

/// The checks of one run.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Checks {
    pub uniqueness: i32,
    pub lr_max_diff: i32,
}

/// `img` with its border replicated by [`PAD_X`] columns and [`WY`] rows on every side.
fn padded(img: &GrayImage) -> Vec<u8> {
    let (w, h) = (img.width, img.height);
    let pw = w + 2 * PAD_X;
    let mut out = vec![0u8; pw * (h + 2 * WY)];
    for (py, row) in out.chunks_exact_mut(pw).enumerate() {
        let y = py.saturating_sub(WY).min(h - 1);
        let src = &img.data[y * w..(y + 1) * w];
        row[..PAD_X].fill(src[0]);
        row[PAD_X..PAD_X + w].copy_from_slice(src);
        row[PAD_X + w..].fill(src[w - 1]);
    }
    out
}

/// The grey rows a row's sub-pixel windows read: `2 WY + 1` padded rows of each image,
/// `pw` bytes each, centred on the row.
pub(crate) struct Window<'a> {
    left: &'a [u8],
    right: &'a [u8],
    pw: usize,
}

/// Disparities of the left image from the aggregated volume `sum` into `out`.
pub fn select(sum: &[i16], left: &GrayImage, right: &GrayImage, params: &Params, out: &mut [f32]) {
    let (w, h) = (left.width, left.height);
    let d_n = params.disparities;
    let checks = Checks {
        uniqueness: i32::from(params.uniqueness),
        lr_max_diff: i32::from(params.lr_max_diff),
    };
    debug_assert_eq!(out.len(), w * h);
    let (pl, pr) = (padded(left), padded(right));
    let pw = w + 2 * PAD_X;
    out.par_chunks_mut(w)
        .zip(sum.par_chunks(w * d_n))
        .enumerate()
        .for_each_init(
            || (vec![0i16; w], vec![0u16; w]),
            |(best, arg), (y, (o, s))| {
                let rows = y * pw..(y + 2 * WY + 1) * pw;
                let win = Window {
                    left: &pl[rows.clone()],
                    right: &pr[rows],
                    pw,
                };
                crate::simd::select_row(s, d_n, checks, &win, best, arg, o)
            },
        );
}

/// Sum of absolute grey differences between the window around left pixel `x` and the one
/// around right pixel `x - d` (`x >= d - 1`).
#[inline(always)]
fn sad(win: &Window<'_>, x: usize, d: usize) -> i32 {
    let mut total = 0i32;
    for j in 0..=2 * WY {
        // Padded column of left pixel x - WX is x - WX + PAD_X = x + 1.
        let l = &win.left[j * win.pw + x + PAD_X - WX..][..2 * WX + 1];
        let r = &win.right[j * win.pw + x + PAD_X - WX - d..][..2 * WX + 1];
        total += l
            .iter()
            .zip(r)
            .map(|(&a, &b)| i32::from(a.abs_diff(b)))
            .sum::<i32>();
    }
    total
}

/// One row: `best` / `arg` are scratch rows of the right image's minimum and disparity.
#[inline(always)]
pub(crate) fn select_row_impl(
    sum: &[i16],
    d_n: usize,
    checks: Checks,
    win: &Window<'_>,
    best: &mut [i16],
    arg: &mut [u16],
    out: &mut [f32],
) {
    let w = out.len();
    best.fill(i16::MAX);
    arg.fill(0);
    for x in 0..w {
        let s = &sum[x * d_n..(x + 1) * d_n];
        for (d, &v) in s[..d_n.min(x + 1)].iter().enumerate() {
            let xr = x - d;
            if v < best[xr] {
                best[xr] = v;
                arg[xr] = d as u16;
            }
        }
    }
    for (x, o) in out.iter_mut().enumerate() {
        let s = &sum[x * d_n..(x + 1) * d_n];
        let min = s.iter().copied().fold(i16::MAX, i16::min);
        let d = s.iter().position(|&v| v == min).unwrap_or(0);
        *o = INVALID;
        if d + 1 == d_n || d > x {
            continue;
        }
        if checks.uniqueness > 0 {
            let lo = s[..d.saturating_sub(1)]
                .iter()
                .copied()
                .fold(i16::MAX, i16::min);
            let hi = s[(d + 2).min(d_n)..]
                .iter()
                .copied()
                .fold(i16::MAX, i16::min);
            let second = i32::from(lo.min(hi));
            if second * (100 - checks.uniqueness) < i32::from(min) * 100 {
                continue;
            }
        }
        if (d as i32 - i32::from(arg[x - d])).abs() > checks.lr_max_diff {
            continue;
        }
        *o = d as f32 + if d > 0 { subpixel(s, win, x, d) } else { 0.0 };
    }
}

/// The sub-pixel offset of integer disparity `d` (0 < d < D - 1) of left pixel `x`.
#[inline(always)]
fn subpixel(s: &[i16], win: &Window<'_>, x: usize, d: usize) -> f32 {
    let (a, b, c) = (sad(win, x, d - 1), sad(win, x, d), sad(win, x, d + 1));
    let denom = a.max(c) - b;
    if b <= a && b <= c && denom > 0 {
        return (a - c) as f32 / (2 * denom) as f32;
    }
    let (a, b, c) = (i32::from(s[d - 1]), i32::from(s[d]), i32::from(s[d + 1]));
    let denom = a + c - 2 * b;
    if denom > 0 {
        (a - c) as f32 / (2 * denom) as f32
    } else {
        0.0
    }
}

/// The largest radius of [`median`] (a 7 x 7 window).
pub const MAX_MEDIAN_RADIUS: usize = 3;

/// Replaces every valid disparity by the median of the valid ones in its
/// `(2 radius + 1)^2` window (the lower middle of an even count), from a copy of `disp`, rows
/// in parallel. Invalid pixels stay invalid: the filter evens out the matcher's noise on
/// surfaces and removes isolated outliers, it fills no hole. `radius` 0 does nothing; more
/// than [`MAX_MEDIAN_RADIUS`] counts as that ([`Params::validate`] refuses it).
///
/// Valid disparities are non-negative floats, whose bit patterns order like the values, so
/// the window is gathered as `u32` bits into a stack array and the median chosen by
/// selection rather than a sort; the value chosen is the same element a sort would give.
pub fn median(disp: &mut [f32], w: usize, h: usize, radius: usize) {
    let radius = radius.min(MAX_MEDIAN_RADIUS);
    if radius == 0 || w == 0 || h == 0 {
        return;
    }
    let src: Vec<u32> = disp
        .iter()
        .map(|v| if *v >= 0.0 { v.to_bits() } else { u32::MAX })
        .collect();
    disp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let mut window = [0u32; (2 * MAX_MEDIAN_RADIUS + 1) * (2 * MAX_MEDIAN_RADIUS + 1)];
        let (y0, y1) = (y.saturating_sub(radius), (y + radius).min(h - 1));
        for (x, o) in row.iter_mut().enumerate() {
            if *o < 0.0 {
                continue;
            }
            let (x0, x1) = (x.saturating_sub(radius), (x + radius).min(w - 1));
            let mut n = 0;
            for yy in y0..=y1 {
                for &v in &src[yy * w + x0..=yy * w + x1] {
                    window[n] = v;
                    n += usize::from(v != u32::MAX);
                }
            }
            let (_, mid, _) = window[..n].select_nth_unstable((n - 1) / 2);
            *o = f32::from_bits(*mid);
        }
    });
}

/// Invalidates every 4-connected region of valid disparities (neighbours differing by at
/// most `max_diff`) with fewer than `max_size` pixels. `max_size` 0 does nothing.
pub fn remove_speckles(disp: &mut [f32], w: usize, h: usize, max_size: usize, max_diff: f32) {
    if max_size == 0 || w == 0 || h == 0 {
        return;
    }
    let mut seen = vec![false; w * h];
    let (mut stack, mut region) = (Vec::new(), Vec::new());
    for startp in 0..w * h {
        if seen[startp] || disp[startp] < 0.0 {
            continue;
        }
        seen[startp] = true;
        stack.push(startp);
        region.clear();
        while let Some(p) = stack.pop() {
            region.push(p);
            let (x, y) = (p % w, p / w);
            let v = disp[p];
            let mut visit = |q: usize| {
                if !seen[q] && disp[q] >= 0.0 && (disp[q] - v).abs() <= max_diff {
                    seen[q] = true;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(p - 1);
            }
            if x + 1 < w {
                visit(p + 1);
            }
            if y > 0 {
                visit(p - w);
            }
            if y + 1 < h {
                visit(p + w);
            }
        }
        if region.len() < max_size {
            for &p in &region {
                disp[p] = INVALID;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_evens_out_valid_pixels_and_fills_no_hole() {
        let (w, h) = (4, 3);
        let mut d = vec![5.0f32; w * h];
        d[5] = 9.0; // an outlier among 5s
        d[6] = INVALID;
        median(&mut d, w, h, 1);
        assert_eq!(d[5], 5.0);
        assert_eq!(d[6], INVALID, "a hole stays a hole");
        let mut one = vec![3.0f32];
        median(&mut one, 1, 1, 2);
        assert_eq!(one, vec![3.0]);
    }

    #[test]
    fn the_median_is_the_sorted_windows_lower_middle() {
        let (w, h) = (23, 17);
        let mut state = 7u64;
        let d: Vec<f32> = (0..w * h)
            .map(|_| {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                let r = (state >> 33) as u32;
                if r.is_multiple_of(5) {
                    INVALID
                } else {
                    (r % 4000) as f32 / 16.0
                }
            })
            .collect();
        for radius in 1..=MAX_MEDIAN_RADIUS {
            let mut fast = d.clone();
            median(&mut fast, w, h, radius);
            for y in 0..h {
                for x in 0..w {
                    let want = if d[y * w + x] < 0.0 {
                        INVALID
                    } else {
                        let mut win: Vec<f32> = (y.saturating_sub(radius)
                            ..=(y + radius).min(h - 1))
                            .flat_map(|yy| {
                                (x.saturating_sub(radius)..=(x + radius).min(w - 1))
                                    .map(move |xx| (yy, xx))
                            })
                            .map(|(yy, xx)| d[yy * w + xx])
                            .filter(|v| *v >= 0.0)
                            .collect();
                        win.sort_by(f32::total_cmp);
                        win[(win.len() - 1) / 2]
                    };
                    assert_eq!(
                        fast[y * w + x].to_bits(),
                        want.to_bits(),
                        "radius {radius} at ({x}, {y})"
                    );
                }
            }
        }
    }

    #[test]
    fn speckles_go_and_large_regions_stay() {
        let (w, h) = (6, 4);
        let mut d = vec![5.0f32; w * h];
        d[7] = 20.0; // a one-pixel island
        d[8] = 20.5;
        d[23] = INVALID;
        remove_speckles(&mut d, w, h, 3, 1.0);
        assert_eq!((d[7], d[8]), (INVALID, INVALID));
        assert_eq!(d.iter().filter(|&&v| v == 5.0).count(), w * h - 3);
    }

    #[test]
    fn parabola_and_checks() {
        // One row of 3 pixels, 4 disparities; pixel 2's costs have their minimum at d = 1
        // with the vertex of the fit at 1 + 38 / 84; the right image agrees (right pixel 1
        // has its minimum at d = 1, S(2, 1) = 10 < S(1, 0) = 30).
        let sum: Vec<i16> = vec![
            9, 50, 50, 50, //
            30, 9, 50, 50, //
            50, 10, 12, 50,
        ];
        let mut out = vec![0.0f32; 3];
        let checks = Checks {
            uniqueness: 5,
            lr_max_diff: 1,
        };
        // Flat images: the window SAD is 0 everywhere, no minimum to fit, so the parabola
        // through the aggregated costs gives the offset.
        let flat = GrayImage::new(3, 1, vec![9; 3]).unwrap();
        let (pl, pr) = (padded(&flat), padded(&flat));
        let win = Window {
            left: &pl,
            right: &pr,
            pw: 3 + 2 * PAD_X,
        };
        select_row_impl(&sum, 4, checks, &win, &mut [0; 3], &mut [0; 3], &mut out);
        let expected = 1.0 + (50.0 - 12.0) / (2.0 * (50.0 + 12.0 - 20.0));
        assert!((out[2] - expected).abs() < 1e-6, "{out:?}");
        assert_eq!(out[0], 0.0);
        // Pixel 1: its best d = 1 matches right pixel 0, whose best is d = 0: within 1 px.
        assert!((out[1] - (1.0 - 20.0 / 124.0)).abs() < 1e-6, "{out:?}");
        // A right disparity 1 px off fails an exact left-right check.
        let checks = Checks {
            uniqueness: 5,
            lr_max_diff: 0,
        };
        select_row_impl(&sum, 4, checks, &win, &mut [0; 3], &mut [0; 3], &mut out);
        assert_eq!(out[1], INVALID, "{out:?}");
    }
}
