//! Raster helpers of the pictures on `proood_formats::image::RgbImage`: filled and outlined
//! rectangles (clipped), alpha blending, pasting, integer-factor downscaling, and a tiny 3x5
//! built-in digit font for the colour bar's end values.

use proood_formats::image::RgbImage;

/// Sets pixel (u, v) when inside the image.
pub fn put(img: &mut RgbImage, u: i64, v: i64, rgb: [u8; 3]) {
    if u >= 0 && v >= 0 && u < i64::from(img.width) && v < i64::from(img.height) {
        img.put(u as u32, v as u32, rgb);
    }
}

/// Blends `rgb` over pixel (u, v) with opacity `alpha` in [0, 1].
pub fn blend(img: &mut RgbImage, u: i64, v: i64, rgb: [u8; 3], alpha: f32) {
    if u >= 0 && v >= 0 && u < i64::from(img.width) && v < i64::from(img.height) {
        let old = img.get(u as u32, v as u32);
        let mix = [0, 1, 2]
            .map(|c| (f32::from(old[c]) * (1.0 - alpha) + f32::from(rgb[c]) * alpha).round() as u8);
        img.put(u as u32, v as u32, mix);
    }
}

/// Fills columns u0..u1, rows v0..v1 (end excluded), clipped.
pub fn fill(img: &mut RgbImage, u0: i64, v0: i64, u1: i64, v1: i64, rgb: [u8; 3]) {
    for v in v0.max(0)..v1.min(i64::from(img.height)) {
        for u in u0.max(0)..u1.min(i64::from(img.width)) {
            img.put(u as u32, v as u32, rgb);
        }
    }
}

/// The outline of the rectangle with corners (u0, v0) and (u1, v1), inclusive, clipped.
pub fn rect(img: &mut RgbImage, u0: i64, v0: i64, u1: i64, v1: i64, rgb: [u8; 3]) {
    for u in u0..=u1 {
        put(img, u, v0, rgb);
        put(img, u, v1, rgb);
    }
    for v in v0..=v1 {
        put(img, u0, v, rgb);
        put(img, u1, v, rgb);
    }
}

/// Copies `src` into `dst` with its top-left corner at (u, v), clipped.
pub fn paste(dst: &mut RgbImage, src: &RgbImage, u: i64, v: i64) {
    for y in 0..src.height {
        for x in 0..src.width {
            put(dst, u + i64::from(x), v + i64::from(y), src.get(x, y));
        }
    }
}

/// The image shrunk by an integer `factor` (mean of each factor x factor block).
pub fn downscale(src: &RgbImage, factor: u32) -> RgbImage {
    let f = factor.max(1);
    let (w, h) = ((src.width / f).max(1), (src.height / f).max(1));
    let mut out = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0u32; 3];
            let mut n = 0u32;
            for dy in 0..f {
                for dx in 0..f {
                    let (sx, sy) = (x * f + dx, y * f + dy);
                    if sx < src.width && sy < src.height {
                        let p = src.get(sx, sy);
                        for c in 0..3 {
                            sum[c] += u32::from(p[c]);
                        }
                        n += 1;
                    }
                }
            }
            out.put(x, y, sum.map(|s| (s / n.max(1)) as u8));
        }
    }
    out
}

/// 3x5 glyphs of '0'..'9', '.', '-': one row of 3 bits per entry, MSB left.
const GLYPHS: [(char, [u8; 5]); 12] = [
    ('0', [7, 5, 5, 5, 7]),
    ('1', [2, 6, 2, 2, 7]),
    ('2', [7, 1, 7, 4, 7]),
    ('3', [7, 1, 7, 1, 7]),
    ('4', [5, 5, 7, 1, 1]),
    ('5', [7, 4, 7, 1, 7]),
    ('6', [7, 4, 7, 5, 7]),
    ('7', [7, 1, 1, 1, 1]),
    ('8', [7, 5, 7, 5, 7]),
    ('9', [7, 5, 7, 1, 7]),
    ('.', [0, 0, 0, 0, 2]),
    ('-', [0, 0, 7, 0, 0]),
];

/// Writes `text` (digits, '.', '-'; other characters leave a gap) with its top-left corner at
/// (u, v), each font pixel `scale` x `scale` pixels.
pub fn text(img: &mut RgbImage, u: i64, v: i64, text: &str, scale: i64, rgb: [u8; 3]) {
    let mut x = u;
    for ch in text.chars() {
        if let Some((_, rows)) = GLYPHS.iter().find(|(c, _)| *c == ch) {
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        fill(
                            img,
                            x + col * scale,
                            v + r as i64 * scale,
                            x + (col + 1) * scale,
                            v + (r as i64 + 1) * scale,
                            rgb,
                        );
                    }
                }
            }
        }
        x += 4 * scale;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_clip_and_downscale_averages() {
        let mut img = RgbImage::new(4, 4);
        fill(&mut img, -2, -2, 2, 2, [10, 20, 30]);
        rect(&mut img, 3, 3, 9, 9, [255, 0, 0]);
        assert_eq!(img.get(1, 1), [10, 20, 30]);
        assert_eq!(img.get(2, 2), [0, 0, 0]);
        assert_eq!(img.get(3, 3), [255, 0, 0]);
        let small = downscale(&img, 2);
        assert_eq!((small.width, small.height), (2, 2));
        assert_eq!(small.get(0, 0), [10, 20, 30]);
        assert_eq!(small.get(1, 1), [63, 0, 0]);
        let mut t = RgbImage::new(8, 5);
        text(&mut t, 0, 0, "1", 1, [255, 255, 255]);
        assert_eq!(t.get(1, 0), [255, 255, 255]);
        assert_eq!(t.get(0, 0), [0, 0, 0]);
        blend(&mut t, 0, 0, [200, 100, 0], 0.5);
        assert_eq!(t.get(0, 0), [100, 50, 0]);
    }
}
