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
        RgbImage {
            width,
            height,
            data: vec![0; width as usize * height as usize * 3],
        }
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
    let bad =
        |e: png::DecodingError| FormatError::parse(path, format!("not a valid PNG image: {e}"));
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(bad)?;
    let (width, height) = {
        let info = reader.info();
        check_palette(info, path)?;
        (info.width, info.height)
    };
    // Refuse absurd sizes before allocating (a corrupt header must not exhaust memory).
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > 1 << 28 {
        return Err(FormatError::parse(
            path,
            format!("PNG size {width}x{height} is out of range"),
        ));
    }
    let size = reader.output_buffer_size().ok_or_else(|| {
        FormatError::parse(path, format!("PNG size {width}x{height} is out of range"))
    })?;
    // A damaged header can claim far more pixels than the file's bytes can inflate to; refuse
    // it before allocating the buffer (a 100-byte file once cost an 800 MB allocation).
    if size as u64 > max_decoded_bytes(bytes.len()) {
        return Err(FormatError::parse(
            path,
            format!(
                "PNG header claims {width}x{height} ({size} bytes of pixels), more than its {} bytes can hold: the file is truncated or corrupt",
                bytes.len()
            ),
        ));
    }
    let mut buf = vec![0u8; size];
    let out = reader.next_frame(&mut buf).map_err(bad)?;
    buf.truncate(out.buffer_size());
    let n = width as usize * height as usize;
    let data = match out.color_type {
        png::ColorType::Rgb => buf,
        png::ColorType::Rgba => buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        png::ColorType::Indexed => {
            return Err(FormatError::parse(path, "indexed PNG was not expanded"));
        }
    };
    if data.len() != n * 3 {
        return Err(FormatError::parse(
            path,
            format!("PNG decoded to {} bytes, expected {}", data.len(), n * 3),
        ));
    }
    Ok(RgbImage {
        width,
        height,
        data,
    })
}

/// Palette checks the png crate (0.18) leaves to its palette expansion, which panics on them:
/// a `PLTE` that is not a whole number of RGB entries, and a `tRNS` with more entries than
/// the palette (both found by the `png` fuzz target).
fn check_palette(info: &png::Info<'_>, path: &Path) -> Result<()> {
    if info.color_type != png::ColorType::Indexed {
        return Ok(());
    }
    let Some(palette) = info.palette.as_deref() else {
        return Ok(());
    };
    if palette.len() % 3 != 0 {
        return Err(FormatError::parse(
            path,
            format!(
                "PNG palette (PLTE) has {} bytes, not a whole number of 3-byte RGB entries",
                palette.len()
            ),
        ));
    }
    if let Some(trns) = info.trns.as_deref()
        && trns.len() > palette.len() / 3
    {
        return Err(FormatError::parse(
            path,
            format!(
                "PNG transparency (tRNS) has {} entries but the palette (PLTE) only {}",
                trns.len(),
                palette.len() / 3
            ),
        ));
    }
    Ok(())
}

/// DEFLATE's largest expansion (a 258-byte match coded in two bits): a zlib stream of n bytes
/// inflates to at most 1032 n bytes.
const MAX_INFLATE_RATIO: u64 = 1032;
/// The most the output transformations multiply the inflated bytes by: a 1-bit palette image
/// with transparency expands to 4 bytes (32 bits) a pixel.
const MAX_TRANSFORM_EXPANSION: u64 = 32;

/// An upper bound on the decoded bytes of any PNG file of `file_len` bytes.
fn max_decoded_bytes(file_len: usize) -> u64 {
    (file_len as u64)
        .saturating_mul(MAX_INFLATE_RATIO * MAX_TRANSFORM_EXPANSION)
        .saturating_add(1 << 16)
}

/// Encodes an image as PNG bytes (fast compression: these are camera frames, not archives).
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_into(img, &mut out)
        .map_err(|e| FormatError::Invalid(format!("PNG encoding failed: {e}")))?;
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
    w.write_image_data(&img.data)
        .map_err(std::io::Error::other)?;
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
        let e = decode_png(&bytes[..bytes.len() / 2], &p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000000.png") && e.contains("not a valid PNG"),
            "{e}"
        );
        assert!(decode_png(b"not a png", &p).is_err());
    }

    /// A valid PNG whose IHDR claims `width` x `height` (CRC recomputed), its pixels those
    /// of a 2x2 image.
    fn lying_header(width: u32, height: u32) -> Vec<u8> {
        let img = RgbImage {
            width: 2,
            height: 2,
            data: vec![7; 12],
        };
        let mut bytes = encode_png(&img).unwrap();
        // Signature (8), IHDR length (4), "IHDR" (4), width, height, ...; CRC after 13 bytes.
        bytes[16..20].copy_from_slice(&width.to_be_bytes());
        bytes[20..24].copy_from_slice(&height.to_be_bytes());
        let crc = crc32fast::hash(&bytes[12..29]);
        bytes[29..33].copy_from_slice(&crc.to_be_bytes());
        bytes
    }

    #[test]
    fn a_header_claiming_more_pixels_than_the_file_holds_is_refused_before_allocating() {
        let bytes = lying_header(16_000, 16_000);
        assert!(bytes.len() < 200, "{} bytes", bytes.len());
        let err = decode_png(&bytes, Path::new("image_2/000003.png"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("image_2/000003.png")
                && err.contains("16000x16000")
                && err.contains("truncated or corrupt"),
            "{err}"
        );
        // The untouched file decodes, and the bound leaves room for any real compression.
        assert_eq!(
            decode_png(&lying_header(2, 2), Path::new("a.png"))
                .unwrap()
                .data,
            vec![7; 12]
        );
        assert!(max_decoded_bytes(1_000_000) > 1241 * 376 * 4 * 1000);
    }

    #[test]
    fn a_highly_compressible_image_stays_within_the_bound() {
        // A uniform full-size camera frame compresses far beyond the ratio of real images.
        let img = RgbImage {
            width: 1241,
            height: 376,
            data: vec![0; 1241 * 376 * 3],
        };
        let bytes = encode_png(&img).unwrap();
        assert!(
            (1241 * 376 * 3) as u64 <= max_decoded_bytes(bytes.len()),
            "{} bytes",
            bytes.len()
        );
        assert_eq!(decode_png(&bytes, Path::new("a.png")).unwrap(), img);
    }

    /// A 4x2 indexed 8-bit PNG with the given PLTE and optional tRNS chunk bodies, all
    /// pixels index 0.
    fn indexed_png(plte: &[u8], trns: Option<&[u8]>) -> Vec<u8> {
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], body: &[u8]) {
            out.extend_from_slice(&(body.len() as u32).to_be_bytes());
            let start = out.len();
            out.extend_from_slice(kind);
            out.extend_from_slice(body);
            let crc = crc32fast::hash(&out[start..]);
            out.extend_from_slice(&crc.to_be_bytes());
        }
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&4u32.to_be_bytes());
        ihdr.extend_from_slice(&2u32.to_be_bytes());
        ihdr.extend_from_slice(&[8, 3, 0, 0, 0]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"PLTE", plte);
        if let Some(t) = trns {
            chunk(&mut out, b"tRNS", t);
        }
        // Two rows of filter byte 0 and four zero indices, stored (uncompressed) in zlib.
        let raw = [0u8; 10];
        let mut z = vec![0x78, 0x01, 0x01, 10, 0, !10, 0xFF];
        z.extend_from_slice(&raw);
        let (mut a, mut b) = (1u32, 0u32);
        for &x in &raw {
            a = (a + u32::from(x)) % 65521;
            b = (b + a) % 65521;
        }
        z.extend_from_slice(&((b << 16) | a).to_be_bytes());
        chunk(&mut out, b"IDAT", &z);
        chunk(&mut out, b"IEND", &[]);
        out
    }

    #[test]
    fn palettes_the_png_crate_would_panic_on_are_errors() {
        // The well-formed file decodes: index 0 is the first palette entry.
        let ok = decode_png(
            &indexed_png(&[10, 20, 30, 40, 50, 60], Some(&[255, 0])),
            Path::new("ok.png"),
        )
        .unwrap();
        assert_eq!((ok.width, ok.height), (4, 2));
        assert_eq!(&ok.data[..3], &[10, 20, 30]);
        // PLTE of 518 bytes (the fuzz input's), and of 5.
        for len in [518usize, 5] {
            let plte: Vec<u8> = (0..len).map(|i| i as u8).collect();
            let err = decode_png(&indexed_png(&plte, None), Path::new("image_2/000001.png"))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("image_2/000001.png")
                    && err.contains(&format!("{len} bytes"))
                    && err.contains("3-byte RGB entries"),
                "{err}"
            );
        }
        // tRNS with 3 entries for a 2-entry palette.
        let err = decode_png(
            &indexed_png(&[1, 2, 3, 4, 5, 6], Some(&[0, 0, 0])),
            Path::new("b.png"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("tRNS) has 3 entries") && err.contains("only 2"),
            "{err}"
        );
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
