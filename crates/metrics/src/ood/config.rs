//! Settings of the OOD accumulator: the protocol ([`OodConfig`], part of the saved state and
//! checked on merge) and the memory/spill settings ([`SpillConfig`], per process only), plus
//! the derived per-voxel category tables.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::labels::{GtKind, LabelConfig};

/// Most dilation radii one accumulator evaluates.
pub const MAX_RADII: usize = 16;
/// Largest dilation radius in voxels (distances are kept in a byte).
pub const MAX_RADIUS: u32 = 254;
/// Counts per score entry at most: (positives, negatives) for AuROC and each radius.
pub(crate) const MAX_STRIDE: usize = 2 * (1 + MAX_RADII);

/// The OOD protocol (REFERENCE.md section 5, "AuROC", "AuPRC_r").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodConfig {
    /// OOD ids of the ground truth.
    pub labels: LabelConfig,
    /// Dilation radii in voxels, strictly increasing. Example: `[4, 5, 6]`.
    pub radii: Vec<u32>,
    /// Voxel edge in metres; names the radii (`r * voxel_size` with one decimal).
    /// Example: `0.2`.
    pub voxel_size: f64,
}

impl Default for OodConfig {
    fn default() -> Self {
        OodConfig {
            labels: LabelConfig::default(),
            radii: vec![4, 5, 6],
            voxel_size: 0.2,
        }
    }
}

impl OodConfig {
    /// Checks the labels, the radii (<= 16, strictly increasing, each <= 254) and that the
    /// radius names are distinct.
    pub fn validate(&self) -> Result<()> {
        self.labels.validate()?;
        if self.radii.len() > MAX_RADII {
            return Err(MetricsError::config(
                "radii",
                format!("{} radii given, at most {MAX_RADII}", self.radii.len()),
            ));
        }
        if let Some(&r) = self.radii.iter().find(|&&r| r > MAX_RADIUS) {
            return Err(MetricsError::config(
                "radii",
                format!("radius {r} voxels exceeds {MAX_RADIUS}"),
            ));
        }
        if self.radii.windows(2).any(|w| w[0] >= w[1]) {
            return Err(MetricsError::config(
                "radii",
                format!("{:?} must be strictly increasing", self.radii),
            ));
        }
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return Err(MetricsError::config(
                "voxel_size",
                format!("{} must be a positive number", self.voxel_size),
            ));
        }
        let names = self.radius_names();
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(MetricsError::config(
                    "radii",
                    format!(
                        "two radii are both named {n:?} m at voxel size {}",
                        self.voxel_size
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The metric names of the radii: `r * voxel_size` in metres with one decimal
    /// ("0.8", "1.0", "1.2" for 4, 5, 6 voxels of 0.2 m).
    pub fn radius_names(&self) -> Vec<String> {
        self.radii
            .iter()
            .map(|&r| format!("{:.1}", r as f64 * self.voxel_size))
            .collect()
    }
}

/// Memory and spill settings of one process (not saved, not compared on merge).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpillConfig {
    /// Encoded score-run bytes held in memory before they are merged and spilled to a
    /// zstd-compressed run file. Example: `268435456` (256 MiB).
    pub memory_budget_bytes: usize,
    /// Directory of the spill files (unnamed temporary files); `None`: the system temp dir.
    pub dir: Option<PathBuf>,
    /// When this many spilled runs share a level they are merged into one run of the next
    /// level (LSM-style tiering); also bounds the files open at once. Example: `16`.
    pub fan_in: usize,
    /// zstd level of spill files. Example: `1`.
    pub zstd_level: i32,
}

impl Default for SpillConfig {
    fn default() -> Self {
        SpillConfig {
            memory_budget_bytes: 256 << 20,
            dir: None,
            fan_in: 16,
            zstd_level: 1,
        }
    }
}

impl SpillConfig {
    /// Checks `fan_in >= 2` and the zstd level.
    pub fn validate(&self) -> Result<()> {
        if self.fan_in < 2 {
            return Err(MetricsError::config(
                "fan_in",
                format!("{} must be at least 2", self.fan_in),
            ));
        }
        if !(1..=22).contains(&self.zstd_level) {
            return Err(MetricsError::config(
                "zstd_level",
                format!("{} must be in 1..=22", self.zstd_level),
            ));
        }
        Ok(())
    }

    /// The spill directory in use.
    pub fn dir(&self) -> PathBuf {
        self.dir.clone().unwrap_or_else(std::env::temp_dir)
    }
}

/// Base kinds of a voxel for the category table.
const BASE_SEED: usize = 0;
const BASE_OOD_OTHER: usize = 1;
const BASE_CLASS: usize = 2;
const BASE_EMPTY: usize = 3;
const BASE_IGNORE: usize = 4;
const N_BASES: usize = 5;
/// Tag of a voxel that no label set evaluates (uncovered GT 255).
pub(crate) const TAG_SKIP: u8 = 254;
/// Tag of a ground-truth byte that is not a valid id.
pub(crate) const TAG_INVALID: u8 = 255;
/// Most label sets: AuROC plus one per radius.
const MAX_SETS: usize = 1 + MAX_RADII;

/// Per-voxel categories and what each adds to the label sets.
///
/// A voxel's category is `base * (R + 1) + cover`, with `cover` the index of the smallest
/// radius whose dilation reaches it (R when none; only kept for GT 0 and 255, where it
/// matters). Label set 0 is AuROC (undilated); label set 1 + i is radius i. Each entry of a
/// score run holds, per label set s, the positives at count index 2 s and the negatives at
/// 2 s + 1.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    /// R.
    pub n_radii: usize,
    /// 2 (1 + R).
    pub stride: usize,
    /// Category (or [`TAG_SKIP`] / [`TAG_INVALID`]) by `gt * (R + 1) + cover`.
    tags: Vec<u8>,
    /// Count indices each category increments, and how many.
    incs: Vec<([u8; MAX_SETS], u8)>,
}

impl Layout {
    pub fn new(config: &OodConfig) -> Self {
        let r = config.radii.len();
        let mut incs = Vec::with_capacity(N_BASES * (r + 1));
        for b in 0..N_BASES {
            for cover in 0..=r {
                let mut list = [0u8; MAX_SETS];
                let mut len = 0usize;
                let mut push = |ix: usize| {
                    list[len] = ix as u8;
                    len += 1;
                };
                // Set 0, AuROC on the undilated labels: the OOD range is positive, 255 dropped.
                match b {
                    BASE_SEED | BASE_OOD_OTHER => push(0),
                    BASE_CLASS | BASE_EMPTY => push(1),
                    _ => {}
                }
                // Set 1 + i, radius i: seeds positive; dilation turns GT 0 / 255 positive;
                // every other evaluated voxel (classes, other OOD ids, uncovered 0) negative;
                // uncovered 255 dropped.
                for i in 0..r {
                    let covered = cover <= i;
                    let pos = 2 * (1 + i);
                    match b {
                        BASE_SEED => push(pos),
                        BASE_OOD_OTHER | BASE_CLASS => push(pos + 1),
                        BASE_EMPTY => push(if covered { pos } else { pos + 1 }),
                        _ if covered => push(pos),
                        _ => {}
                    }
                }
                incs.push((list, len as u8));
            }
        }
        let mut tags = vec![TAG_INVALID; 256 * (r + 1)];
        for id in 0..256usize {
            let base = match config.labels.kind(id as u8) {
                GtKind::OodSeed => BASE_SEED,
                GtKind::OodOther => BASE_OOD_OTHER,
                GtKind::Class => BASE_CLASS,
                GtKind::Empty => BASE_EMPTY,
                GtKind::Ignore => BASE_IGNORE,
                GtKind::Invalid => continue,
            };
            for cover in 0..=r {
                let kept_cover = match base {
                    BASE_EMPTY | BASE_IGNORE => cover,
                    BASE_SEED => 0,
                    _ => r,
                };
                let cat = base * (r + 1) + kept_cover;
                tags[id * (r + 1) + cover] = if incs[cat].1 == 0 {
                    TAG_SKIP
                } else {
                    cat as u8
                };
            }
        }
        Layout {
            n_radii: r,
            stride: 2 * (1 + r),
            tags,
            incs,
        }
    }

    /// Category of a voxel with ground truth `gt` and cover index `cover` (<= R), or
    /// [`TAG_SKIP`] / [`TAG_INVALID`].
    #[inline]
    pub fn tag(&self, gt: u8, cover: u8) -> u8 {
        self.tags[gt as usize * (self.n_radii + 1) + cover as usize]
    }

    /// Count indices that a voxel of this category increments.
    #[inline]
    pub fn incs(&self, category: u8) -> &[u8] {
        let (list, len) = &self.incs[category as usize];
        &list[..*len as usize]
    }

    /// Number of categories.
    pub fn n_categories(&self) -> usize {
        self.incs.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::LabelConfig;

    #[test]
    fn names_are_metres_with_one_decimal() {
        assert_eq!(OodConfig::default().radius_names(), ["0.8", "1.0", "1.2"]);
        let bad = OodConfig {
            radii: vec![4, 4],
            ..OodConfig::default()
        };
        assert!(bad.validate().is_err());
        let clash = OodConfig {
            radii: vec![1, 2],
            voxel_size: 0.01,
            ..OodConfig::default()
        };
        assert!(clash.validate().is_err());
    }

    #[test]
    fn categories_label_sets_as_the_reference_says() {
        let l = Layout::new(&OodConfig {
            radii: vec![1, 3],
            ..OodConfig::default()
        });
        let inc = |gt: u8, cover: u8| l.incs(l.tag(gt, cover)).to_vec();
        // Seed: positive everywhere.
        assert_eq!(inc(20, 0), [0, 2, 4]);
        // Other OOD ids: AuROC positive, AuPRC negatives even when dilation reaches them.
        assert_eq!(inc(21, 0), [0, 3, 5]);
        // Class voxels: negative everywhere, dilation never changes them.
        assert_eq!(inc(5, 0), [1, 3, 5]);
        // Empty: negative for AuROC, positive from the radius that covers it.
        assert_eq!(inc(0, 1), [1, 3, 4]);
        assert_eq!(inc(0, 2), [1, 3, 5]);
        // Ignore: dropped for AuROC, positive where covered, else dropped.
        assert_eq!(inc(255, 0), [2, 4]);
        assert_eq!(inc(255, 1), [4]);
        assert_eq!(l.tag(255, 2), TAG_SKIP);
        // Cover only matters for GT 0 and 255.
        assert_eq!(l.tag(5, 0), l.tag(5, 2));
        assert_eq!(l.tag(40, 0), l.tag(21, 1));
        let narrow = Layout::new(&OodConfig {
            labels: LabelConfig {
                ood_id: 20,
                ood_range: [20, 30],
            },
            ..OodConfig::default()
        });
        assert_eq!(narrow.tag(40, 0), TAG_INVALID);
    }
}
