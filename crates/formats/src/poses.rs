//! KITTI `poses.txt`: one 3x4 row-major camera-0 pose per frame (12 numbers a line).

use crate::atomic::{read_text, write_bytes};
use crate::calib::Mat34;
use crate::{FormatError, Result};
use std::path::Path;

/// Reads every pose of `poses.txt`, in frame order.
pub fn read_poses(path: &Path) -> Result<Vec<Mat34>> {
    parse_poses(&read_text(path)?, path)
}

/// Parses the text of a `poses.txt`; `path` names the file in errors.
pub fn parse_poses(text: &str, path: &Path) -> Result<Vec<Mat34>> {
    let mut poses = Vec::new();
    for (lineno, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let nums: Vec<&str> = line.split_whitespace().collect();
        if nums.len() != 12 {
            return Err(FormatError::parse(
                path,
                format!(
                    "line {}: a pose needs 12 numbers (3x4), found {}",
                    lineno + 1,
                    nums.len()
                ),
            ));
        }
        let mut m = [0f64; 12];
        for (i, s) in nums.iter().enumerate() {
            m[i] = s
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    FormatError::parse(
                        path,
                        format!("line {}: {s:?} is not a finite number", lineno + 1),
                    )
                })?;
        }
        poses.push(m);
    }
    Ok(poses)
}

/// Writes `poses.txt` atomically.
pub fn write_poses(path: &Path, poses: &[Mat34]) -> Result<()> {
    let mut s = String::new();
    for p in poses {
        let row: Vec<String> = p.iter().map(|v| format!("{v:.12e}")).collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    write_bytes(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("poses.txt");
        let poses = vec![
            [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, -0.25, 0.0, 0.0, 1.0, 1.5],
        ];
        write_poses(&p, &poses).unwrap();
        assert_eq!(read_poses(&p).unwrap(), poses);
        let real = "1.000000e+00 9.043680e-12 2.326809e-11 5.551115e-17 9.043683e-12 1.000000e+00 2.392370e-10 3.330669e-16 2.326810e-11 2.392370e-10 9.999999e-01 -4.440892e-16\n";
        assert_eq!(parse_poses(real, &p).unwrap().len(), 1);
        let e = parse_poses("1 2 3\n", &p).unwrap_err().to_string();
        assert!(
            e.contains("poses.txt") && e.contains("line 1") && e.contains("found 3"),
            "{e}"
        );
        assert!(
            parse_poses("1 2 3 4 5 6 7 8 9 10 11 x\n", &p)
                .unwrap_err()
                .to_string()
                .contains("\"x\"")
        );
    }
}
