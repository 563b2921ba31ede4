//! The contact sheet of a sequence, `OUT/previews/<seq>/contact-sheet.png`: every frame's
//! preview (`<frame>.png` in numeric order) shrunk by an integer factor to at most
//! [`THUMB_WIDTH`] pixels wide, in a grid of [`COLUMNS`] columns.

use crate::draw::{downscale, paste};
use crate::error::{LabellingError, Result};
use proood_formats::image::{RgbImage, read_png, write_png};
use std::path::{Path, PathBuf};

/// Widest thumbnail, pixels.
pub const THUMB_WIDTH: u32 = 480;
/// Thumbnails per row.
pub const COLUMNS: usize = 4;
/// File name of the sheet inside a sequence's preview folder.
pub const SHEET_NAME: &str = "contact-sheet.png";

/// Makes the contact sheet of the previews in `dir` and writes it to `dir/contact-sheet.png`;
/// returns its path, or an error when `dir` holds no preview.
pub fn write_contact_sheet(dir: &Path) -> Result<PathBuf> {
    let frames = proood_formats::layout::list_numbered(dir, ".png")?;
    if frames.is_empty() {
        return Err(LabellingError::Invalid(format!(
            "{}: no <frame>.png previews to put on a contact sheet",
            dir.display()
        )));
    }
    let mut thumbs = Vec::with_capacity(frames.len());
    for f in &frames {
        let img = read_png(&dir.join(format!("{}.png", proood_formats::layout::frame_name(*f))))?;
        thumbs.push(downscale(&img, img.width.div_ceil(THUMB_WIDTH)));
    }
    let sheet = compose(&thumbs);
    let path = dir.join(SHEET_NAME);
    write_png(&path, &sheet)?;
    Ok(path)
}

/// Lays thumbnails out in rows of [`COLUMNS`], each cell as large as the largest thumbnail.
pub fn compose(thumbs: &[RgbImage]) -> RgbImage {
    let cw = thumbs.iter().map(|t| t.width).max().unwrap_or(1) + 2;
    let ch = thumbs.iter().map(|t| t.height).max().unwrap_or(1) + 2;
    let cols = thumbs.len().clamp(1, COLUMNS);
    let rows = thumbs.len().div_ceil(cols).max(1);
    let mut sheet = RgbImage::new(cw * cols as u32, ch * rows as u32);
    for (i, t) in thumbs.iter().enumerate() {
        let (c, r) = ((i % cols) as u32, (i / cols) as u32);
        paste(&mut sheet, t, i64::from(c * cw + 1), i64::from(r * ch + 1));
    }
    sheet
}
