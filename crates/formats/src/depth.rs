//! Precomputed depth maps: `depth/sequences/<seq>/<frame>.npy`, float32 (or float16) metres,
//! image-sized [H, W], as the SSC code bases read them; 0 means no depth. Values must be
//! finite and non-negative.

use crate::npy::NpyFile;
use crate::{FormatError, Result};
use std::path::Path;

/// A depth map in metres, row-major [height, width].
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Metres per pixel; 0 = no measurement.
    pub data: Vec<f32>,
}

/// Reads a depth map; checks the size against the image's when `expected` (width, height)
/// is given, and rejects NaN, infinite or negative depths with the pixel named.
pub fn read_depth(path: &Path, expected: Option<(u32, u32)>) -> Result<DepthMap> {
    depth_from_npy(&NpyFile::open(path)?, expected)
}

/// A depth map from an opened `.npy` (a file, or an entry of a packed MCAP dataset), with the
/// checks of [`read_depth`].
pub fn depth_from_npy(f: &NpyFile, expected: Option<(u32, u32)>) -> Result<DepthMap> {
    let path = f.path();
    let shape = f.shape().to_vec();
    let (h, w) = match shape.as_slice() {
        [h, w] => (*h, *w),
        [1, h, w] => (*h, *w),
        _ => {
            return Err(FormatError::parse(
                path,
                format!("a depth map must be [H, W], found shape {shape:?}"),
            ));
        }
    };
    if let Some((ew, eh)) = expected {
        if (w, h) != (ew as usize, eh as usize) {
            return Err(FormatError::parse(
                path,
                format!("depth map is {w}x{h} but the image is {ew}x{eh}"),
            ));
        }
    }
    let data = f.to_f32()?;
    validate(&data, w, path)?;
    Ok(DepthMap {
        width: w as u32,
        height: h as u32,
        data,
    })
}

/// Rejects NaN, infinite and negative depths.
pub fn validate(data: &[f32], width: usize, path: &Path) -> Result<()> {
    if let Some(i) = data.iter().position(|d| !d.is_finite() || *d < 0.0) {
        let (v, u) = (i / width.max(1), i % width.max(1));
        return Err(FormatError::parse(
            path,
            format!(
                "depth {} at pixel (u={u}, v={v}) is not a finite non-negative distance in metres",
                data[i]
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::write_npy;

    #[test]
    fn reads_and_rejects_bad_depth() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.npy");
        write_npy(&p, &[2, 3], &[1.0f32, 2.0, 0.0, 4.0, 5.0, 80.0]).unwrap();
        let d = read_depth(&p, Some((3, 2))).unwrap();
        assert_eq!((d.width, d.height, d.data[5]), (3, 2, 80.0));
        assert!(
            read_depth(&p, Some((4, 2)))
                .unwrap_err()
                .to_string()
                .contains("3x2 but the image is 4x2")
        );
        for bad in [f32::NAN, f32::INFINITY, -1.0] {
            write_npy(&p, &[2, 3], &[1.0f32, 2.0, 0.0, 4.0, bad, 80.0]).unwrap();
            let e = read_depth(&p, None).unwrap_err().to_string();
            assert!(e.contains("(u=1, v=1)"), "{e}");
        }
    }
}
