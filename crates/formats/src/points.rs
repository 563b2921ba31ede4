//! The released pseudo-LiDAR point files (the authors' `preprocess/` writes one per frame,
//! e.g. `sequences_msnet3d_lidar/sequences/<seq>/<frame>.bin`): little-endian float32, four
//! per point (velodyne x, y, z in metres and a constant fourth value the network does not
//! read).

use std::path::Path;

use crate::error::FormatError;

/// Bytes of one point in a released point file.
pub const POINT_BYTES: usize = 16;

/// Reads a released point file: the points' velodyne x, y, z, flat [N * 3] (the fourth value of
/// each point is dropped). A length that is not a whole number of points, or a coordinate that
/// is not finite, is an error naming the file (and the point).
pub fn read_point_file(path: &Path) -> Result<Vec<f32>, FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_points(path, &bytes)
}

/// [`read_point_file`] of bytes already read from `path`.
pub fn parse_points(path: &Path, bytes: &[u8]) -> Result<Vec<f32>, FormatError> {
    if bytes.len() % POINT_BYTES != 0 {
        return Err(FormatError::parse(
            path,
            format!(
                "{} bytes is not a whole number of points (16 bytes each: float32 x, y, z and a fourth value); the file is truncated or not a released point file",
                bytes.len()
            ),
        ));
    }
    let mut xyz = Vec::with_capacity(bytes.len() / POINT_BYTES * 3);
    for (i, point) in bytes.chunks_exact(POINT_BYTES).enumerate() {
        for c in 0..3 {
            let v = f32::from_le_bytes(point[4 * c..4 * c + 4].try_into().expect("4 bytes"));
            if !v.is_finite() {
                return Err(FormatError::parse(
                    path,
                    format!(
                        "point {i} has a coordinate that is not finite ({v}); regenerate the file"
                    ),
                ));
            }
            xyz.push(v);
        }
    }
    Ok(xyz)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(points: &[[f32; 4]]) -> Vec<u8> {
        points
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    }

    #[test]
    fn drops_the_fourth_value() {
        let p = Path::new("000000.bin");
        let got = parse_points(p, &file(&[[1.0, 2.0, 3.0, 1.0], [4.0, -5.0, 6.5, 1.0]])).unwrap();
        assert_eq!(got, vec![1.0, 2.0, 3.0, 4.0, -5.0, 6.5]);
        assert!(parse_points(p, &[]).unwrap().is_empty());
    }

    #[test]
    fn truncated_and_non_finite_files_are_named_errors() {
        let p = Path::new("seq/000005.bin");
        let mut bytes = file(&[[1.0, 2.0, 3.0, 1.0]]);
        bytes.pop();
        let e = parse_points(p, &bytes).unwrap_err().to_string();
        assert!(
            e.contains("seq/000005.bin") && e.contains("15 bytes"),
            "{e}"
        );
        let e = parse_points(p, &file(&[[0.0; 4], [1.0, f32::NAN, 0.0, 1.0]]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("point 1") && e.contains("NaN"), "{e}");
        // the fourth value is not read, so it may be anything
        assert!(parse_points(p, &file(&[[0.0, 0.0, 0.0, f32::NAN]])).is_ok());
    }
}
