//! [`ReleasedConfig`]: what the released ProOOD-SGN forward depends on besides its weights,
//! with the presets of the four published checkpoints (`proood-sgn` for SemanticKITTI,
//! 20 classes; `proood-sgn-kitti360`, 19 classes) and their small variants for tests (the same
//! weight shapes on a 12.8 m x 12.8 m x 6.4 m scene and a 96 x 320 image crop).
//!
//! The channel widths are fixed by the released weights: 128 channels of lifted 3-D features,
//! 64 at the header, 8 of guidance; the label grid's Z must be 32 (the depth branch uses the
//! 32 point-grid levels as 2-D channels) and X, Y multiples of 16.

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result, config_error};

/// Channels of the lifted 3-D features (view transform, SGB, PGSI, PGTM).
pub const EMBED: i64 = 128;
/// Channels of the SDB output and the SSC header's input.
pub const HEAD_CHANNELS: i64 = 64;
/// Channels of the depth branch's guidance feature, concatenated before SDB.
pub const GUIDANCE_CHANNELS: i64 = 8;
/// Stride of the image features (ResNet-50 layer3 through the one-level FPN).
pub const IMAGE_STRIDE: i64 = 16;

/// Which k voxels tail mining takes when their similarities tie (as released they all do:
/// the tail prototypes are zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TailTieBreak {
    /// A stable descending sort: the k lowest flat indices among equal similarities (what a
    /// stable or radix sort gives, and, as far as is known, the authors' CUDA runs).
    #[default]
    Stable,
    /// libtorch's default CPU sort (2.15), as the released code picks on a CPU.
    TorchCpu,
}

/// Where the view transform and the pseudo-LiDAR take the camera from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CalibrationSource {
    /// The sequence's `calib.txt` (P0, P2, Tr): SemanticKITTI's loader.
    #[default]
    File,
    /// The released KITTI-360 loader's hard-coded matrices (it ignores calibration files):
    /// camera 00's P as P2 (and P0), Tr the inverse of its camera-to-velodyne matrix.
    Kitti360Released,
}

/// The released network's configuration (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReleasedConfig {
    /// Preset name. Example: `"proood-sgn"`.
    pub name: String,
    /// Classes K including the empty class 0 (20 SemanticKITTI, 19 KITTI-360).
    pub num_classes: i64,
    /// Tail class ids (in id order), whose prototypes tail mining ranks with.
    pub tail_classes: Vec<i64>,
    /// Share of the seed voxels tail mining takes (0.02; 0.0078 on KITTI-360), at least
    /// `min_tail_voxels` of the checkpoint.
    pub tail_topk_ratio: f64,
    /// Which voxels tail mining takes among equal similarities.
    #[serde(default)]
    pub tail_tie_break: TailTieBreak,
    /// Top-left image crop [height, width] (370 x 1220; KITTI-360 376 x 1408).
    pub image_crop: [i64; 2],
    /// Label (output) grid [X, Y, Z], also the depth branch's point grid.
    pub label_grid: [i64; 3],
    /// Edge of a label voxel, metres (0.2).
    pub voxel_size: f64,
    /// The point-cloud range as the released config writes it: (x_lo, y_lo, z_lo, x_hi,
    /// y_hi, z_hi) in metres; the grids' origin is its low corner.
    pub point_range: [f64; 6],
    /// Where the camera comes from.
    #[serde(default)]
    pub calibration: CalibrationSource,
}

/// SemanticKITTI's tail classes as ids: bicycle, motorcycle, truck, other-vehicle, person,
/// bicyclist, motorcyclist, other-ground, trunk, pole, traffic-sign.
const SEMKITTI_TAIL: [i64; 11] = [2, 3, 4, 5, 6, 7, 8, 12, 16, 18, 19];
/// KITTI-360's (SSCBench) tail classes as ids: bicycle, motorcycle, truck, person, pole,
/// traffic-sign, other-object.
const KITTI360_TAIL: [i64; 7] = [2, 3, 4, 6, 15, 16, 18];

impl ReleasedConfig {
    /// The preset names.
    pub const PRESETS: [&'static str; 4] = [
        "proood-sgn",
        "proood-sgn-kitti360",
        "proood-sgn-small",
        "proood-sgn-kitti360-small",
    ];

    /// A preset by name (see [`ReleasedConfig::PRESETS`]).
    pub fn preset(name: &str) -> Result<ReleasedConfig> {
        let full_range = [0.0, -25.6, -2.0, 51.2, 25.6, 4.4];
        let small_range = [0.0, -6.4, -2.0, 12.8, 6.4, 4.4];
        let semkitti = |name: &str, crop, grid, range| ReleasedConfig {
            name: name.to_owned(),
            num_classes: 20,
            tail_classes: SEMKITTI_TAIL.to_vec(),
            tail_topk_ratio: 0.02,
            tail_tie_break: TailTieBreak::Stable,
            image_crop: crop,
            label_grid: grid,
            voxel_size: 0.2,
            point_range: range,
            calibration: CalibrationSource::File,
        };
        let kitti360 = |name: &str, crop, grid, range| ReleasedConfig {
            num_classes: 19,
            tail_classes: KITTI360_TAIL.to_vec(),
            tail_topk_ratio: 0.0078,
            calibration: CalibrationSource::Kitti360Released,
            ..semkitti(name, crop, grid, range)
        };
        let c = match name {
            "proood-sgn" => semkitti(name, [370, 1220], [256, 256, 32], full_range),
            "proood-sgn-kitti360" => kitti360(name, [376, 1408], [256, 256, 32], full_range),
            "proood-sgn-small" => semkitti(name, [96, 320], [64, 64, 32], small_range),
            "proood-sgn-kitti360-small" => kitti360(name, [96, 320], [64, 64, 32], small_range),
            other => {
                return Err(ModelError::UnknownPreset {
                    name: other.to_owned(),
                    valid: "the released presets are proood-sgn, proood-sgn-kitti360, \
                            proood-sgn-small and proood-sgn-kitti360-small"
                        .to_owned(),
                });
            }
        };
        c.validate()?;
        Ok(c)
    }

    /// The half grid of the 3-D features [X/2, Y/2, Z/2].
    pub fn feature_grid(&self) -> [i64; 3] {
        self.label_grid.map(|d| d / 2)
    }

    /// The grids' origin (the point range's low corner), metres.
    pub fn grid_origin(&self) -> [f64; 3] {
        [
            self.point_range[0],
            self.point_range[1],
            self.point_range[2],
        ]
    }

    /// Checks the fields against each other.
    pub fn validate(&self) -> Result<()> {
        let k = self.num_classes;
        if k < 3 {
            return Err(config_error(
                "num_classes",
                format!("need at least 3, got {k}"),
            ));
        }
        if let Some(t) = self.tail_classes.iter().find(|&&t| t < 1 || t >= k) {
            return Err(config_error(
                "tail_classes",
                format!("class {t} is outside 1..{}", k - 1),
            ));
        }
        if !(self.tail_topk_ratio > 0.0 && self.tail_topk_ratio <= 1.0) {
            return Err(config_error(
                "tail_topk_ratio",
                format!("must be in (0, 1], got {}", self.tail_topk_ratio),
            ));
        }
        let [x, y, z] = self.label_grid;
        if z != 32 {
            return Err(config_error(
                "label_grid",
                format!(
                    "Z must be 32 (the depth branch takes the 32 point-grid levels as channels), got {z}"
                ),
            ));
        }
        if x < 16 || y < 16 || x % 16 != 0 || y % 16 != 0 {
            return Err(config_error(
                "label_grid",
                format!(
                    "X and Y must be positive multiples of 16 (the BEV U-Net's 1:8 level), got {x} x {y}"
                ),
            ));
        }
        let [h, w] = self.image_crop;
        if h < IMAGE_STRIDE || w < IMAGE_STRIDE {
            return Err(config_error(
                "image_crop",
                format!("must be at least {IMAGE_STRIDE} x {IMAGE_STRIDE}, got {h} x {w}"),
            ));
        }
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return Err(config_error(
                "voxel_size",
                format!("must be > 0, got {}", self.voxel_size),
            ));
        }
        let r = self.point_range;
        for (a, n) in [(0, x), (1, y), (2, z)] {
            let extent = r[a + 3] - r[a];
            if (extent - self.voxel_size * n as f64).abs() > 1e-6 {
                return Err(config_error(
                    "point_range",
                    format!(
                        "axis {a}: {} .. {} m is not {n} voxels of {} m",
                        r[a],
                        r[a + 3],
                        self.voxel_size
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The config as JSON (as stored in checkpoints).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses and validates a config from JSON.
    pub fn from_json(text: &str) -> Result<ReleasedConfig> {
        let c: ReleasedConfig = serde_json::from_str(text).map_err(|e| {
            config_error(
                "<json>",
                format!("cannot parse the released network's config: {e}"),
            )
        })?;
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip() {
        for name in ReleasedConfig::PRESETS {
            let c = ReleasedConfig::preset(name).unwrap();
            assert_eq!(ReleasedConfig::from_json(&c.to_json()).unwrap(), c);
            assert_eq!(c.feature_grid()[2], 16);
        }
        let k360 = ReleasedConfig::preset("proood-sgn-kitti360").unwrap();
        assert_eq!(
            (k360.num_classes, k360.image_crop, k360.tail_topk_ratio),
            (19, [376, 1408], 0.0078)
        );
        assert!(ReleasedConfig::preset("sgn").is_err());
        let bad = ReleasedConfig {
            label_grid: [64, 64, 16],
            ..ReleasedConfig::preset("proood-sgn-small").unwrap()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("Z must be 32")
        );
    }
}
