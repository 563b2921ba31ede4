//! The census transform: for every pixel, one bit per neighbour of a 9 x 7 window (62
//! neighbours, the centre left out), set when the neighbour is darker than the centre. The
//! image is extended by replicating its border rows and columns. Rows are transformed in
//! parallel; each row's bits are built one window offset at a time over the whole row, a
//! loop the compiler vectorises.

use crate::GrayImage;
use rayon::prelude::*;

/// Half width of the window (9 columns).
pub const RX: usize = 4;
/// Half height of the window (7 rows).
pub const RY: usize = 3;
/// Bits of a census value: the window without its centre.
pub const BITS: u32 = ((2 * RX + 1) * (2 * RY + 1) - 1) as u32;

/// The census of `img` into `out` (`width * height` values).
pub fn census(img: &GrayImage, out: &mut [u64]) {
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 {
        return;
    }
    let pw = w + 2 * RX;
    out.par_chunks_mut(w).enumerate().for_each_init(
        || vec![0u8; pw * (2 * RY + 1)],
        |pad, (y, row)| {
            for k in 0..=2 * RY {
                let sy = (y + k).saturating_sub(RY).min(h - 1);
                let src = &img.data[sy * w..(sy + 1) * w];
                let dst = &mut pad[k * pw..(k + 1) * pw];
                dst[..RX].fill(src[0]);
                dst[RX..RX + w].copy_from_slice(src);
                dst[RX + w..].fill(src[w - 1]);
            }
            crate::simd::census_row(pad, pw, w, row);
        },
    );
}

/// One row's census from its padded window rows (`pad`: 2 RY + 1 rows of `pw` bytes).
#[inline(always)]
pub(crate) fn census_row_impl(pad: &[u8], pw: usize, w: usize, row: &mut [u64]) {
    let row = &mut row[..w];
    row.fill(0);
    let centre = &pad[RY * pw + RX..RY * pw + RX + w];
    for k in 0..=2 * RY {
        for dx in 0..=2 * RX {
            if k == RY && dx == RX {
                continue;
            }
            let nb = &pad[k * pw + dx..k * pw + dx + w];
            for ((c, &n), &m) in row.iter_mut().zip(nb).zip(centre) {
                *c = (*c << 1) | u64::from(n < m);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_follow_the_window_and_borders_replicate() {
        // A single bright pixel: every neighbour is darker, so all 62 bits are set; a pixel
        // of the flat surroundings has no darker neighbour.
        let (w, h) = (11, 9);
        let mut data = vec![10u8; w * h];
        data[4 * w + 5] = 200;
        let img = GrayImage::new(w, h, data).unwrap();
        let mut out = vec![0u64; w * h];
        census(&img, &mut out);
        assert_eq!(out[4 * w + 5], (1u64 << BITS) - 1);
        assert_eq!(out[0], 0, "flat surroundings: no darker neighbour");
        assert_eq!(BITS, 62);
        // 1 x 1 and 2 x 1 images work (everything replicated).
        let mut one = vec![0u64; 1];
        census(&GrayImage::new(1, 1, vec![7]).unwrap(), &mut one);
        assert_eq!(one[0], 0);
        let mut two = vec![0u64; 2];
        census(&GrayImage::new(2, 1, vec![7, 9]).unwrap(), &mut two);
        assert!(two[1].count_ones() > 0 && two[0] == 0);
    }
}
