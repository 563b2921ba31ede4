//! Camera images as 8-bit RGB: PNG decoding (gray, gray+alpha, RGB, RGBA, palette, 16-bit
//! are all converted to RGB8) and encoding.

use crate::atomic::{read_bytes, write_with};
use crate::{FormatError, Result};
use std::path::Path;

/// An 8-bit RGB image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// A black image.
    pub fn new(width: u32, height: u32) -> Self {
        RgbImage { width, height, data: vec![0; width as usize * height as usize * 3] }
    }

    /// The pixel at (column, row).
    #[inline]
    pub fn get(&self, u: u32, v: u32) -> [u8; 3] {
        let i = (v as usize * self.width as usize + u as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sets the pixel at (column, row).
    #[inline]
    pub fn put(&mut self, u: u32, v: u32, rgb: [u8; 3]) {
        let i = (v as usize * self.width as usize + u as usize) * 3;
        self.data[i..i + 3].copy_from_slice(&rgb);
    }
}

/// Reads a PNG file as RGB8.
pub fn read_png(path: &Path) -> Result<RgbImage> {
    decode_png(&read_bytes(path)?, path)
}

/// Decodes PNG bytes as RGB8; `path` names the source in errors.
pub fn decode_png(bytes: &[u8], path: &Path) -> Result<RgbImage> {
    let bad = |e: png::DecodingError| FormatError::parse(path, format!("not a valid PNG image: {e}"));
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(bad)?;
    let (width, height) = {
        let info = reader.info();
        (info.width, info.height)
    };
    // Refuse absurd sizes before allocating (a corrupt header must not exhaust memory).
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > 1 << 28 {
        return Err(FormatError::parse(path, format!("PNG size {width}x{height} is out of range")));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| FormatError::parse(path, format!("PNG size {width}x{height} is out of range")))?;
    let mut buf = vec![0u8; size];
    let out = reader.next_frame(&mut buf).map_err(bad)?;
    buf.truncate(out.buffer_size());
    let n = width as usize * height as usize;
    let data = match out.color_type {
        png::ColorType::Rgb => buf,
        png::ColorType::Rgba => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
        png::ColorType::Indexed => {
            return Err(FormatError::parse(path, "indexed PNG was not expanded"));
        }
    };
    if data.len() != n * 3 {
        return Err(FormatError::parse(path, format!("PNG decoded to {} bytes, expected {}", data.len(), n * 3)));
    }
    Ok(RgbImage { width, height, data })
}

/// Encodes an image as PNG bytes (fast compression: these are camera frames, not archives).
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_into(img, &mut out).map_err(|e| FormatError::Invalid(format!("PNG encoding failed: {e}")))?;
    Ok(out)
}

fn encode_into(img: &RgbImage, out: &mut dyn std::io::Write) -> std::io::Result<()> {
    if img.data.len() != img.width as usize * img.height as usize * 3 {
        return Err(std::io::Error::other(format!(
            "image of {}x{} needs {} bytes, has {}",
            img.width,
            img.height,
            img.width as usize * img.height as usize * 3,
            img.data.len()
        )));
    }
    let mut enc = png::Encoder::new(out, img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(std::io::Error::other)?;
    w.write_image_data(&img.data).map_err(std::io::Error::other)?;
    w.finish().map_err(std::io::Error::other)?;
    Ok(())
}

/// Writes a PNG file atomically.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    write_with(path, |out| encode_into(img, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_corrupt_input() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("image_2/000000.png");
        let mut img = RgbImage::new(7, 3);
        img.put(6, 2, [255, 10, 3]);
        img.put(0, 0, [1, 2, 3]);
        write_png(&p, &img).unwrap();
        let back = read_png(&p).unwrap();
        assert_eq!(back, img);
        let bytes = std::fs::read(&p).unwrap();
        let e = decode_png(&bytes[..bytes.len() / 2], &p).unwrap_err().to_string();
        assert!(e.contains("000000.png") && e.contains("not a valid PNG"), "{e}");
        assert!(decode_png(b"not a png", &p).is_err());
    }

    #[test]
    fn gray_and_rgba_become_rgb() {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, 2, 1);
            enc.set_color(png::ColorType::Rgba);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
        }
        let img = decode_png(&bytes, Path::new("x.png")).unwrap();
        assert_eq!(img.data, vec![1, 2, 3, 5, 6, 7]);
        let mut gray = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut gray, 2, 1);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Sixteen);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&[0x12, 0x34, 0xff, 0x00]).unwrap();
        }
        let img = decode_png(&gray, Path::new("g.png")).unwrap();
        assert_eq!(img.data, vec![0x12, 0x12, 0x12, 0xff, 0xff, 0xff]);
    }
}
