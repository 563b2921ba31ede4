//! Ground-truth label conventions shared by all metrics (REFERENCE.md sections 1, 2 and 5).
//!
//! Training ids: 0 empty, 1..K-1 classes, 255 ignore, and an OOD range (default 20..=254)
//! whose first id (default 20) is the OOD id of the VAA sets. AuROC counts the whole range as
//! positive; AuPRC_r dilates only the OOD id.

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};

/// Ground-truth id of voxels that no metric looks at.
pub const IGNORE_ID: u8 = 255;
/// Default OOD id (VAA-KITTI, VAA-KITTI-360; STU raw id 2 maps to it).
pub const DEFAULT_OOD_ID: u8 = 20;
/// Default inclusive range of ground-truth ids counted as OOD for AuROC.
pub const DEFAULT_OOD_RANGE: [u8; 2] = [20, 254];

/// Which ground-truth ids are OOD.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelConfig {
    /// The OOD id: seeds of the AuPRC_r dilation. Example: `20`.
    pub ood_id: u8,
    /// Inclusive range of ids that are positives for AuROC and are left out of SSC and ECE.
    /// Example: `[20, 254]`.
    pub ood_range: [u8; 2],
}

impl Default for LabelConfig {
    fn default() -> Self {
        LabelConfig {
            ood_id: DEFAULT_OOD_ID,
            ood_range: DEFAULT_OOD_RANGE,
        }
    }
}

/// What one ground-truth id means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum GtKind {
    /// Id 0.
    Empty,
    /// Id 1..first OOD id - 1 (whether it is < K is checked by the SSC accumulator).
    Class,
    /// The OOD id (dilation seed).
    OodSeed,
    /// Another id of the OOD range.
    OodOther,
    /// Id 255.
    Ignore,
    /// An id between the end of the OOD range and 255.
    Invalid,
}

impl LabelConfig {
    /// Checks the ranges: 1 <= first <= ood_id <= last < 255.
    pub fn validate(&self) -> Result<()> {
        let [first, last] = self.ood_range;
        if first == 0 || first > last || last == IGNORE_ID {
            return Err(MetricsError::config(
                "ood_range",
                format!("[{first}, {last}] must satisfy 1 <= first <= last <= 254"),
            ));
        }
        if self.ood_id < first || self.ood_id > last {
            return Err(MetricsError::config(
                "ood_id",
                format!("{} lies outside ood_range [{first}, {last}]", self.ood_id),
            ));
        }
        Ok(())
    }

    /// True for ids of the OOD range.
    pub fn is_ood(&self, id: u8) -> bool {
        id >= self.ood_range[0] && id <= self.ood_range[1]
    }

    pub(crate) fn kind(&self, id: u8) -> GtKind {
        if id == 0 {
            GtKind::Empty
        } else if id == IGNORE_ID {
            GtKind::Ignore
        } else if id == self.ood_id {
            GtKind::OodSeed
        } else if self.is_ood(id) {
            GtKind::OodOther
        } else if id < self.ood_range[0] {
            GtKind::Class
        } else {
            GtKind::Invalid
        }
    }

    /// The allowed ground-truth ids, in words, for error messages.
    pub(crate) fn allowed_gt(&self, num_classes: Option<usize>) -> String {
        let classes = match num_classes {
            Some(k) => format!("0..={}", k.saturating_sub(1)),
            None => format!("0..={}", self.ood_range[0].saturating_sub(1)),
        };
        format!(
            "classes {classes}, OOD {}..={}, ignore {IGNORE_ID}",
            self.ood_range[0], self.ood_range[1]
        )
    }
}

/// Checks that a frame's grid dims match a slice length and fit the per-frame limits.
pub(crate) fn check_len(
    frame: &str,
    what: &'static str,
    dims: [usize; 3],
    found: usize,
) -> Result<usize> {
    let expected = dims
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| MetricsError::Input {
            frame: frame.to_string(),
            detail: format!("grid dims {dims:?} overflow the voxel count"),
        })?;
    if found != expected {
        return Err(MetricsError::Length {
            frame: frame.to_string(),
            what,
            expected,
            found,
            detail: format!("grid {dims:?}, C order over (x, y, z)"),
        });
    }
    if expected > u32::MAX as usize {
        return Err(MetricsError::Input {
            frame: frame.to_string(),
            detail: format!(
                "{expected} voxels exceed the per-frame limit of {}",
                u32::MAX
            ),
        });
    }
    Ok(expected)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_follow_the_reference() {
        let l = LabelConfig::default();
        assert_eq!(l.kind(0), GtKind::Empty);
        assert_eq!(l.kind(7), GtKind::Class);
        assert_eq!(l.kind(19), GtKind::Class);
        assert_eq!(l.kind(20), GtKind::OodSeed);
        assert_eq!(l.kind(21), GtKind::OodOther);
        assert_eq!(l.kind(254), GtKind::OodOther);
        assert_eq!(l.kind(255), GtKind::Ignore);
        let narrow = LabelConfig {
            ood_id: 20,
            ood_range: [20, 30],
        };
        assert_eq!(narrow.kind(31), GtKind::Invalid);
    }

    #[test]
    fn bad_ranges_are_rejected() {
        assert!(
            LabelConfig {
                ood_id: 20,
                ood_range: [20, 255]
            }
            .validate()
            .is_err()
        );
        assert!(
            LabelConfig {
                ood_id: 19,
                ood_range: [20, 254]
            }
            .validate()
            .is_err()
        );
        assert!(
            LabelConfig {
                ood_id: 0,
                ood_range: [0, 254]
            }
            .validate()
            .is_err()
        );
        assert!(LabelConfig::default().validate().is_ok());
    }
}
