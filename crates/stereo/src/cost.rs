//! The matching cost: for left pixel (x, y) and disparity d, the Hamming distance between
//! its census and that of right pixel (x - d, y), as one byte (0..=62). Where x - d falls
//! left of the image the cost is the largest possible, [`OUTSIDE`]. Layout: row-major
//! pixels, the disparities of a pixel contiguous (`[(y * W + x) * D + d]`). Rows in parallel.

use crate::census::BITS;
use rayon::prelude::*;

/// Cost of a disparity whose right pixel lies outside the image.
pub const OUTSIDE: u8 = BITS as u8;

/// The cost volume of the census images `left`, `right` (`width` columns) for `d_n`
/// disparities into `out` (`left.len() * d_n` bytes).
pub fn cost_volume(left: &[u64], right: &[u64], width: usize, d_n: usize, out: &mut [u8]) {
    out.par_chunks_mut(width * d_n)
        .zip(left.par_chunks(width))
        .zip(right.par_chunks(width))
        .for_each(|((o, l), r)| {
            crate::simd::cost_row(l, r, d_n, o);
        });
}

/// One row of the cost volume.
#[inline(always)]
pub(crate) fn cost_row_impl(left: &[u64], right: &[u64], d_n: usize, out: &mut [u8]) {
    for (x, (&l, o)) in left.iter().zip(out.chunks_exact_mut(d_n)).enumerate() {
        let n = d_n.min(x + 1);
        // d = 0..n pairs with right pixels x, x - 1, ..., x - n + 1.
        for (c, &r) in o[..n].iter_mut().zip(right[x + 1 - n..=x].iter().rev()) {
            *c = (l ^ r).count_ones() as u8;
        }
        o[n..].fill(OUTSIDE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hamming_of_shifted_census() {
        let left = [0b1011u64, 0b0001, 0b1111];
        let right = [0b1011u64, 0b0000, 0b0111];
        let mut out = vec![0u8; 3 * 2];
        cost_volume(&left, &right, 3, 2, &mut out);
        // x = 0: d = 0 -> right[0]; d = 1 -> outside.
        assert_eq!(&out[0..2], &[0, OUTSIDE]);
        // x = 1: d = 0 -> right[1] (1 bit), d = 1 -> right[0] (0b0001 ^ 0b1011: 2 bits).
        assert_eq!(&out[2..4], &[1, 2]);
        // x = 2: d = 0 -> 0b0111 (1 bit), d = 1 -> 0b0000 (4 bits).
        assert_eq!(&out[4..6], &[1, 4]);
    }
}
