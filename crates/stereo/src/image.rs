//! 8-bit grey images, the matcher's input: from interleaved RGB (a decoded PNG, H x W x 3)
//! or planar RGB (the pipeline's image tensor, 3 x H x W), with the same integer luma
//! weights (77, 150, 29) / 256 for both, so the same picture gives the same grey bytes
//! whichever layout it arrived in; and the 3 x 3 mean the matcher works on
//! ([`GrayImage::mean3`]), which divides the sensor noise by three where a surface is flat.

use crate::StereoError;

/// A grey image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` grey levels.
    pub data: Vec<u8>,
}

#[inline]
fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((77 * u32::from(r) + 150 * u32::from(g) + 29 * u32::from(b) + 128) >> 8) as u8
}

impl GrayImage {
    /// A grey image of `data` (`width * height` bytes).
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<GrayImage, StereoError> {
        let g = GrayImage {
            width,
            height,
            data,
        };
        g.check()?;
        Ok(g)
    }

    /// From interleaved RGB bytes (`r g b r g b ...`, row-major).
    pub fn from_rgb_interleaved(
        rgb: &[u8],
        width: usize,
        height: usize,
    ) -> Result<GrayImage, StereoError> {
        if rgb.len() != width * height * 3 {
            return Err(StereoError::Images(format!(
                "{} RGB bytes for a {width}x{height} image (expected {})",
                rgb.len(),
                width * height * 3
            )));
        }
        Ok(GrayImage {
            width,
            height,
            data: rgb
                .chunks_exact(3)
                .map(|p| luma(p[0], p[1], p[2]))
                .collect(),
        })
    }

    /// From planar RGB bytes (the red plane, then green, then blue, each row-major).
    pub fn from_rgb_planar(
        rgb: &[u8],
        width: usize,
        height: usize,
    ) -> Result<GrayImage, StereoError> {
        let n = width * height;
        if rgb.len() != n * 3 {
            return Err(StereoError::Images(format!(
                "{} planar RGB bytes for a {width}x{height} image (expected {})",
                rgb.len(),
                n * 3
            )));
        }
        let (r, rest) = rgb.split_at(n);
        let (g, b) = rest.split_at(n);
        Ok(GrayImage {
            width,
            height,
            data: r
                .iter()
                .zip(g)
                .zip(b)
                .map(|((&r, &g), &b)| luma(r, g, b))
                .collect(),
        })
    }

    /// The 3 x 3 box mean (borders replicated), rounded to the nearest grey level: two
    /// passes of integer sums, rows in parallel. A camera's independent per-pixel noise flips
    /// census bits on surfaces of little contrast; averaging nine pixels keeps what texture
    /// they have and lowers the noise threefold (on the synthetic set: 61 % of the pixels
    /// with ground truth matched instead of 43 %, at the same accuracy).
    pub fn mean3(&self) -> GrayImage {
        use rayon::prelude::*;
        let (w, h) = (self.width, self.height);
        let mut data = vec![0u8; w * h];
        if w == 0 || h == 0 {
            return GrayImage {
                width: w,
                height: h,
                data,
            };
        }
        // Horizontal sums of three, then three of those down the columns.
        let mut rows = vec![0u16; w * h];
        rows.par_chunks_mut(w)
            .zip(self.data.par_chunks(w))
            .for_each(|(o, r)| {
                for (x, o) in o.iter_mut().enumerate() {
                    let (a, b) = (r[x.saturating_sub(1)], r[(x + 1).min(w - 1)]);
                    *o = u16::from(a) + u16::from(r[x]) + u16::from(b);
                }
            });
        data.par_chunks_mut(w).enumerate().for_each(|(y, o)| {
            let (up, mid, down) = (
                &rows[y.saturating_sub(1) * w..][..w],
                &rows[y * w..][..w],
                &rows[(y + 1).min(h - 1) * w..][..w],
            );
            for (x, o) in o.iter_mut().enumerate() {
                *o = ((u32::from(up[x]) + u32::from(mid[x]) + u32::from(down[x]) + 4) / 9) as u8;
            }
        });
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Checks that the data fits the size.
    pub(crate) fn check(&self) -> Result<(), StereoError> {
        if self.data.len() != self.width * self.height {
            return Err(StereoError::Images(format!(
                "{} grey bytes for a {}x{} image",
                self.data.len(),
                self.width,
                self.height
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_and_planar_give_the_same_grey() {
        let (w, h) = (5, 3);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 256) as u8).collect();
        let mut planar = vec![0u8; w * h * 3];
        for i in 0..w * h {
            for c in 0..3 {
                planar[c * w * h + i] = rgb[i * 3 + c];
            }
        }
        let a = GrayImage::from_rgb_interleaved(&rgb, w, h).unwrap();
        let b = GrayImage::from_rgb_planar(&planar, w, h).unwrap();
        assert_eq!(a, b);
        assert_eq!(luma(255, 255, 255), 255);
        assert_eq!(luma(0, 0, 0), 0);
        assert!(GrayImage::from_rgb_planar(&planar[1..], w, h).is_err());
        assert!(GrayImage::new(2, 2, vec![0; 3]).is_err());
    }

    #[test]
    fn the_mean_of_nine_with_replicated_borders() {
        let g = GrayImage::new(3, 2, vec![0, 9, 18, 27, 36, 45]).unwrap();
        let m = g.mean3();
        // Pixel (0, 0): rows 0, 0, 1 and columns 0, 0, 1: (2 * (0 + 0 + 9) + (27 + 27 + 36)) / 9 = 12.
        assert_eq!(m.data[0], 12);
        // Pixel (1, 1): rows 0, 1, 1: (0 + 9 + 18 + 2 * (27 + 36 + 45)) / 9 = 27.
        assert_eq!(m.data[4], 27);
        assert_eq!(
            GrayImage::new(1, 1, vec![200]).unwrap().mean3().data,
            vec![200]
        );
        assert_eq!(
            GrayImage::new(0, 3, vec![]).unwrap().mean3().data,
            Vec::<u8>::new()
        );
    }
}
