//! Semi-global aggregation over 8 paths. Along a path r, the cost of disparity d at pixel p
//! given the path's previous pixel p - r is
//!
//! `L(p, d) = C(p, d) + min(L(p-r, d), L(p-r, d±1) + P1, min_k L(p-r, k) + P2) - min_k L(p-r, k)`,
//!
//! which stays within `0..=C + P2` (no saturation: 8 paths of at most 62 + 255 fit an
//! i16). `P2` is lowered where the grey level steps between p - r and p (disparity edges
//! follow image edges). The sum over the paths is what [`crate::select`] minimises.
//!
//! Order of work (no path needs a result another thread is still computing, so the sums are
//! the same for any thread count):
//! - left-right and right-left: every row on its own, rows in parallel;
//! - the three downward paths (from the upper left, above, the upper right): row after row,
//!   each row in parallel chunks of 32 pixels, since a row needs only the row above;
//! - the three upward paths the same way from the bottom row.
//!
//! Each path keeps only its previous row (or pixel) of `D + 2` values per pixel, the two
//! outer ones sentinels, so `d ± 1` needs no bounds test in the inner loop.

use crate::{GrayImage, Params};
use rayon::prelude::*;

/// Sentinel below which every path cost lies, and above which `+ P1` cannot overflow.
pub(crate) const BIG: i16 = 0x3FFF;
/// Pixels of a row computed together in the vertical passes.
const CHUNK: usize = 32;

/// The penalties of one run.
#[derive(Debug, Clone, Copy)]
pub struct Penalties {
    /// One-pixel disparity change.
    pub p1: i16,
    /// Larger change, on a flat stretch of image.
    pub p2: i16,
    /// Grey step that halves `p2` (0: no adaptation).
    pub edge: i16,
}

impl Penalties {
    /// The penalties of `params`.
    pub fn of(params: &Params) -> Penalties {
        Penalties {
            p1: i16::from(params.p1),
            p2: i16::from(params.p2),
            edge: i16::from(params.p2_edge),
        }
    }

    /// `P2` between two pixels of grey levels `a` and `b`: `p2 * g / (g + |a - b|)`, at
    /// least `p1 + 1`.
    #[inline(always)]
    pub fn p2_at(&self, a: u8, b: u8) -> i16 {
        if self.edge == 0 {
            return self.p2;
        }
        let step = (i32::from(a) - i32::from(b)).abs();
        let g = i32::from(self.edge);
        ((i32::from(self.p2) * g) / (g + step)).max(i32::from(self.p1) + 1) as i16
    }
}

/// One step along a path: the new costs `cur[1..=D]` of a pixel from its costs `cost`
/// (D values) and the previous pixel's `prev` (D + 2 values, sentinels outside) with its
/// minimum `prev_min`; adds them to `sum` and returns their minimum.
#[inline(always)]
pub(crate) fn step(
    cost: &[u8],
    prev: &[i16],
    prev_min: i16,
    p1: i16,
    p2: i16,
    cur: &mut [i16],
    sum: &mut [i16],
) -> i16 {
    let n = cost.len();
    let prev = &prev[..n + 2];
    let cur = &mut cur[1..n + 1];
    let sum = &mut sum[..n];
    let jump = prev_min + p2;
    let mut m = BIG;
    for d in 0..n {
        let near = prev[d].min(prev[d + 2]) + p1;
        let best = prev[d + 1].min(near).min(jump);
        let l = i16::from(cost[d]) + best - prev_min;
        cur[d] = l;
        sum[d] = sum[d].wrapping_add(l);
        m = m.min(l);
    }
    m
}

/// [`step`] for the three paths of a vertical pass at once (one pass over the pixel's costs
/// and sum instead of three): `prev[k]`, `prev_min[k]`, `p2[k]` and `cur[k]` of path k.
#[inline(always)]
pub(crate) fn step3(
    cost: &[u8],
    prev: [&[i16]; 3],
    prev_min: [i16; 3],
    p1: i16,
    p2: [i16; 3],
    cur: [&mut [i16]; 3],
    sum: &mut [i16],
) -> [i16; 3] {
    let n = cost.len();
    let (p0, q1, q2) = (&prev[0][..n + 2], &prev[1][..n + 2], &prev[2][..n + 2]);
    let [c0, c1, c2] = cur;
    let (c0, c1, c2) = (&mut c0[1..n + 1], &mut c1[1..n + 1], &mut c2[1..n + 1]);
    let sum = &mut sum[..n];
    let jump = [
        prev_min[0] + p2[0],
        prev_min[1] + p2[1],
        prev_min[2] + p2[2],
    ];
    let mut m = [BIG; 3];
    for d in 0..n {
        let c = i16::from(cost[d]);
        let l0 = c + p0[d + 1].min(p0[d].min(p0[d + 2]) + p1).min(jump[0]) - prev_min[0];
        let l1 = c + q1[d + 1].min(q1[d].min(q1[d + 2]) + p1).min(jump[1]) - prev_min[1];
        let l2 = c + q2[d + 1].min(q2[d].min(q2[d + 2]) + p1).min(jump[2]) - prev_min[2];
        c0[d] = l0;
        c1[d] = l1;
        c2[d] = l2;
        sum[d] = sum[d].wrapping_add(l0.wrapping_add(l1).wrapping_add(l2));
        m[0] = m[0].min(l0);
        m[1] = m[1].min(l1);
        m[2] = m[2].min(l2);
    }
    m
}

/// A path's previous-pixel buffer at a path's start: zeros (so `L = C`), sentinels outside.
fn start(buf: &mut [i16]) {
    let n = buf.len();
    buf[0] = BIG;
    buf[1..n - 1].fill(0);
    buf[n - 1] = BIG;
}

/// Buffers of `count` pixels x paths of `D + 2` values, each with its sentinels.
fn path_buffers(count: usize, dp: usize) -> Vec<i16> {
    let mut v = vec![0i16; count * dp];
    for b in v.chunks_exact_mut(dp) {
        start(b);
    }
    v
}

/// Aggregates the cost volume `cost` of `gray` (the left image) along all 8 paths into
/// `sum` (same layout, every value overwritten).
pub fn aggregate(cost: &[u8], gray: &GrayImage, d_n: usize, pen: Penalties, sum: &mut [i16]) {
    horizontal(cost, gray, d_n, pen, sum);
    vertical(cost, gray, d_n, pen, sum, true);
    vertical(cost, gray, d_n, pen, sum, false);
}

/// Left-right and right-left paths; sets `sum`.
fn horizontal(cost: &[u8], gray: &GrayImage, d_n: usize, pen: Penalties, sum: &mut [i16]) {
    let w = gray.width;
    let dp = d_n + 2;
    sum.par_chunks_mut(w * d_n)
        .zip(cost.par_chunks(w * d_n))
        .zip(gray.data.par_chunks(w))
        .for_each_init(
            || (path_buffers(1, dp), path_buffers(1, dp)),
            |(a, b), ((s, c), g)| crate::simd::horizontal_row(c, g, d_n, pen, a, b, s),
        );
}

/// One row's left-right and right-left paths (`a`, `b`: two buffers of D + 2).
#[inline(always)]
pub(crate) fn horizontal_row_impl(
    cost: &[u8],
    gray: &[u8],
    d_n: usize,
    pen: Penalties,
    a: &mut [i16],
    b: &mut [i16],
    sum: &mut [i16],
) {
    let w = gray.len();
    sum.fill(0);
    for forward in [true, false] {
        let (mut prev, mut cur) = (&mut *a, &mut *b);
        start(prev);
        let mut m = 0;
        for i in 0..w {
            let x = if forward { i } else { w - 1 - i };
            let p2 = match i {
                0 => pen.p2,
                _ => pen.p2_at(gray[x], gray[if forward { x - 1 } else { x + 1 }]),
            };
            let px = x * d_n..(x + 1) * d_n;
            m = step(&cost[px.clone()], prev, m, pen.p1, p2, cur, &mut sum[px]);
            std::mem::swap(&mut prev, &mut cur);
        }
    }
}

/// The three downward (or upward) paths; adds to `sum`.
fn vertical(
    cost: &[u8],
    gray: &GrayImage,
    d_n: usize,
    pen: Penalties,
    sum: &mut [i16],
    down: bool,
) {
    let (w, h) = (gray.width, gray.height);
    let dp = d_n + 2;
    // Per pixel, the three paths' buffers (from x - 1, x, x + 1 of the previous row).
    let mut prev = path_buffers(w * 3, dp);
    let mut cur = path_buffers(w * 3, dp);
    let mut prev_min = vec![0i16; w * 3];
    let mut cur_min = vec![0i16; w * 3];
    let zero = path_buffers(1, dp);
    for i in 0..h {
        let y = if down { i } else { h - 1 - i };
        let yp = match i {
            0 => None,
            _ => Some(if down { y - 1 } else { y + 1 }),
        };
        let crow = &cost[y * w * d_n..(y + 1) * w * d_n];
        let srow = &mut sum[y * w * d_n..(y + 1) * w * d_n];
        let g = &gray.data[y * w..(y + 1) * w];
        let gp = yp.map(|yp| &gray.data[yp * w..(yp + 1) * w]);
        let ctx = Row {
            g,
            gp,
            prev: &prev,
            prev_min: &prev_min,
            zero: &zero,
            d_n,
            pen,
        };
        srow.par_chunks_mut(CHUNK * d_n)
            .zip(crow.par_chunks(CHUNK * d_n))
            .zip(cur.par_chunks_mut(CHUNK * 3 * dp))
            .zip(cur_min.par_chunks_mut(CHUNK * 3))
            .enumerate()
            .for_each(|(j, (((s, c), cb), cm))| {
                crate::simd::vertical_chunk(&ctx, j * CHUNK, c, cb, cm, s)
            });
        std::mem::swap(&mut prev, &mut cur);
        std::mem::swap(&mut prev_min, &mut cur_min);
    }
}

/// What every chunk of a row of the vertical passes reads.
pub(crate) struct Row<'a> {
    g: &'a [u8],
    gp: Option<&'a [u8]>,
    prev: &'a [i16],
    prev_min: &'a [i16],
    zero: &'a [i16],
    d_n: usize,
    pen: Penalties,
}

/// One chunk of pixels from column `x0` of a row: the three paths of each pixel.
#[inline(always)]
pub(crate) fn vertical_chunk_impl(
    r: &Row<'_>,
    x0: usize,
    cost: &[u8],
    cur: &mut [i16],
    cur_min: &mut [i16],
    sum: &mut [i16],
) {
    let (d_n, w) = (r.d_n, r.g.len());
    let dp = d_n + 2;
    for j in 0..cost.len() / d_n {
        let x = x0 + j;
        let c = &cost[j * d_n..(j + 1) * d_n];
        let s = &mut sum[j * d_n..(j + 1) * d_n];
        let mut pv: [&[i16]; 3] = [r.zero; 3];
        let (mut pm, mut p2) = ([0i16; 3], [r.pen.p2; 3]);
        if let Some(gp) = r.gp {
            for k in 0..3 {
                // Path k comes from column x + k - 1 of the previous row.
                if let Some(xp) = (x + k).checked_sub(1).filter(|&xp| xp < w) {
                    pv[k] = &r.prev[(xp * 3 + k) * dp..(xp * 3 + k + 1) * dp];
                    pm[k] = r.prev_min[xp * 3 + k];
                    p2[k] = r.pen.p2_at(r.g[x], gp[xp]);
                }
            }
        }
        let (a, rest) = cur[j * 3 * dp..(j + 1) * 3 * dp].split_at_mut(dp);
        let (b, c2) = rest.split_at_mut(dp);
        let mins = step3(c, pv, pm, r.pen.p1, p2, [a, b, c2], s);
        cur_min[j * 3..j * 3 + 3].copy_from_slice(&mins);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_follows_the_recurrence() {
        let cost = [5u8, 1, 9];
        let prev = [BIG, 4, 0, 30, BIG];
        let (mut cur, mut sum) = (vec![BIG; 5], vec![100i16; 3]);
        let m = step(&cost, &prev, 0, 3, 20, &mut cur, &mut sum);
        // d0: min(4, 0 + 3, 0 + 20) = 3 -> 8; d1: min(0, ..) = 0 -> 1; d2: min(30, 0 + 3, 20) = 3 -> 12.
        assert_eq!(&cur[1..4], &[8, 1, 12]);
        assert_eq!((cur[0], cur[4]), (BIG, BIG), "sentinels untouched");
        assert_eq!(sum, vec![108, 101, 112]);
        assert_eq!(m, 1);
        let p = Penalties {
            p1: 10,
            p2: 120,
            edge: 24,
        };
        assert_eq!(p.p2_at(50, 50), 120);
        assert_eq!(p.p2_at(50, 74), 60);
        assert_eq!(p.p2_at(0, 255), 11, "never below p1 + 1");
        // The three-path step is three steps.
        let prevs = [
            [BIG, 4, 0, 30, BIG],
            [BIG, 1, 2, 3, BIG],
            [BIG, 0, 0, 0, BIG],
        ];
        let (mut cur, mut sum3) = ([vec![BIG; 5], vec![BIG; 5], vec![BIG; 5]], vec![7i16; 3]);
        let [a, b, c] = &mut cur;
        let mins = step3(
            &cost,
            [&prevs[0], &prevs[1], &prevs[2]],
            [0, 1, 0],
            3,
            [20, 9, 30],
            [a, b, c],
            &mut sum3,
        );
        let mut expect_sum = vec![7i16; 3];
        for (k, (pm, p2)) in [(0, 20), (1, 9), (0, 30)].into_iter().enumerate() {
            let mut one = vec![BIG; 5];
            let m = step(&cost, &prevs[k], pm, 3, p2, &mut one, &mut expect_sum);
            assert_eq!((one, m), (cur[k].clone(), mins[k]), "path {k}");
        }
        assert_eq!(sum3, expect_sum);
    }
}
