//! KITTI `calib.txt`: rows `P0:` .. `P3:` (3x4 camera projections, row-major) and `Tr:`
//! (3x4 velodyne-to-camera-0). The camera-2 projection of a velodyne point is
//! `P2 @ [Tr; 0 0 0 1]`.

use crate::atomic::{read_text, write_bytes};
use crate::{FormatError, Result};
use std::path::Path;

/// A 3x4 row-major matrix.
pub type Mat34 = [f64; 12];

/// The calibration of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// P0..P3: projection matrices of the four cameras (rectified).
    pub p: [Mat34; 4],
    /// Tr: velodyne to camera-0 rigid transform.
    pub tr: Mat34,
}

const ROWS: [&str; 5] = ["P0", "P1", "P2", "P3", "Tr"];

impl Calib {
    /// Reads and parses `calib.txt`.
    pub fn read(path: &Path) -> Result<Self> {
        Self::parse(&read_text(path)?, path)
    }

    /// Parses the text of a `calib.txt`; `path` names the file in errors. Extra rows (the
    /// raw-data files' `R0_rect`, `Tr_imu_velo`, ...) are ignored.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut rows: [Option<Mat34>; 5] = [None; 5];
        for (lineno, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let Some((key, values)) = line.split_once(':') else {
                return Err(FormatError::parse(
                    path,
                    format!(
                        "line {}: expected `NAME: v1 v2 ...`, found {line:?}",
                        lineno + 1
                    ),
                ));
            };
            let Some(slot) = ROWS.iter().position(|r| *r == key.trim()) else {
                continue;
            };
            let nums: Vec<&str> = values.split_whitespace().collect();
            if nums.len() != 12 {
                return Err(FormatError::parse(
                    path,
                    format!(
                        "line {}: row {} needs 12 numbers (a 3x4 matrix), found {}",
                        lineno + 1,
                        key.trim(),
                        nums.len()
                    ),
                ));
            }
            let mut m = [0f64; 12];
            for (i, s) in nums.iter().enumerate() {
                let v: f64 = s.parse().map_err(|_| {
                    FormatError::parse(
                        path,
                        format!(
                            "line {}: row {}: {s:?} is not a number",
                            lineno + 1,
                            key.trim()
                        ),
                    )
                })?;
                if !v.is_finite() {
                    return Err(FormatError::parse(
                        path,
                        format!("line {}: row {}: {s} is not finite", lineno + 1, key.trim()),
                    ));
                }
                m[i] = v;
            }
            rows[slot] = Some(m);
        }
        let mut get = |i: usize| {
            rows[i].take().ok_or_else(|| {
                FormatError::parse(
                    path,
                    format!("missing row `{}:` (needed: P0, P1, P2, P3, Tr)", ROWS[i]),
                )
            })
        };
        Ok(Calib {
            p: [get(0)?, get(1)?, get(2)?, get(3)?],
            tr: get(4)?,
        })
    }

    /// The text of the file, one row per matrix, as KITTI writes it.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        for (i, name) in ROWS.iter().enumerate() {
            let m = if i < 4 { &self.p[i] } else { &self.tr };
            s.push_str(name);
            s.push(':');
            for v in m {
                s.push_str(&format!(" {:.12e}", v));
            }
            s.push('\n');
        }
        s
    }

    /// Writes `calib.txt` atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        write_bytes(path, self.to_text().as_bytes())
    }

    /// Camera-2 projection of velodyne points: `P2 @ [Tr; 0 0 0 1]` (3x4).
    pub fn cam2_from_velo(&self) -> Mat34 {
        mul34(&self.p[2], &self.tr)
    }

    /// The odometry calibration of KITTI sequence 00 (image 1241 x 376).
    pub fn kitti_odometry_00() -> Calib {
        let p0 = [
            718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let p1 = [
            718.856, 0.0, 607.1928, -386.1448, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let p2 = [
            718.856,
            0.0,
            607.1928,
            45.38225,
            0.0,
            718.856,
            185.2157,
            -0.1130887,
            0.0,
            0.0,
            1.0,
            0.003779761,
        ];
        let p3 = [
            718.856,
            0.0,
            607.1928,
            -337.2877,
            0.0,
            718.856,
            185.2157,
            2.369057,
            0.0,
            0.0,
            1.0,
            0.004915215,
        ];
        let tr = [
            4.276802385584e-04,
            -9.999672484946e-01,
            -8.084491683471e-03,
            -1.198459927713e-02,
            -7.210626507497e-03,
            8.081198471645e-03,
            -9.999413164504e-01,
            -5.403984729748e-02,
            9.999738645903e-01,
            4.859485810390e-04,
            -7.206933692422e-03,
            -2.921968648686e-01,
        ];
        Calib {
            p: [p0, p1, p2, p3],
            tr,
        }
    }

    /// The same calibration for images resized from `from` to `to` (width, height): the
    /// first two rows of every P scale with the image axes.
    pub fn scaled_to(&self, from: (u32, u32), to: (u32, u32)) -> Calib {
        let sx = f64::from(to.0) / f64::from(from.0);
        let sy = f64::from(to.1) / f64::from(from.1);
        let mut c = self.clone();
        for p in c.p.iter_mut() {
            for j in 0..4 {
                p[j] *= sx;
                p[4 + j] *= sy;
            }
        }
        c
    }
}

/// `a @ [b; 0 0 0 1]` for 3x4 matrices.
pub fn mul34(a: &Mat34, b: &Mat34) -> Mat34 {
    let mut out = [0f64; 12];
    for r in 0..3 {
        for c in 0..4 {
            let mut v = if c == 3 { a[r * 4 + 3] } else { 0.0 };
            for k in 0..3 {
                v += a[r * 4 + k] * b[k * 4 + c];
            }
            out[r * 4 + c] = v;
        }
    }
    out
}

/// Projects a velodyne point with a 3x4 matrix: (u, v, depth), depth = the third row.
#[inline]
pub fn project(m: &Mat34, p: [f64; 3]) -> (f64, f64, f64) {
    let x = m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3];
    let y = m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7];
    let z = m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11];
    (x / z, y / z, z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_real_layout_and_round_trips() {
        let c = Calib::kitti_odometry_00();
        let text = c.to_text();
        let back = Calib::parse(&text, Path::new("calib.txt")).unwrap();
        for i in 0..12 {
            assert!((back.p[2][i] - c.p[2][i]).abs() < 1e-9);
            assert!((back.tr[i] - c.tr[i]).abs() < 1e-15);
        }
        // A real file's row as KITTI writes it, with extra rows ignored.
        let real = "P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n";
        let full = format!(
            "{real}{}",
            text.lines()
                .skip(1)
                .map(|l| format!("{l}\n"))
                .collect::<String>()
        ) + "Tr_imu_velo: 1 2 3\n";
        assert_eq!(
            Calib::parse(&full, Path::new("calib.txt")).unwrap().p[0][0],
            718.856
        );
    }

    #[test]
    fn a_point_ahead_projects_near_the_principal_point() {
        let c = Calib::kitti_odometry_00();
        let (u, v, d) = project(&c.cam2_from_velo(), [20.0, 0.0, 0.0]);
        assert!(d > 19.0 && d < 21.0, "depth {d}");
        assert!(
            (u - 607.0).abs() < 40.0 && (v - 185.0).abs() < 40.0,
            "({u}, {v})"
        );
        // A point to the left (+y) lands left of the centre.
        let (u2, _, _) = project(&c.cam2_from_velo(), [20.0, 5.0, 0.0]);
        assert!(u2 < u - 100.0);
    }

    #[test]
    fn bad_rows_are_named() {
        let p = Path::new("seq/calib.txt");
        let short = "P0: 1 2 3 4 5 6 7 8 9 10 11\n";
        let e = Calib::parse(short, p).unwrap_err().to_string();
        assert!(
            e.contains("seq/calib.txt")
                && e.contains("line 1")
                && e.contains("12 numbers")
                && e.contains("found 11"),
            "{e}"
        );
        let text = Calib::kitti_odometry_00().to_text();
        let no_tr: String = text
            .lines()
            .filter(|l| !l.starts_with("Tr"))
            .map(|l| format!("{l}\n"))
            .collect();
        assert!(
            Calib::parse(&no_tr, p)
                .unwrap_err()
                .to_string()
                .contains("missing row `Tr:`")
        );
        let nan = text.replacen("P2: ", "P2: nan ", 1);
        assert!(Calib::parse(&nan, p).is_err());
        assert!(
            Calib::parse("garbage line\n", p)
                .unwrap_err()
                .to_string()
                .contains("line 1")
        );
    }
}
