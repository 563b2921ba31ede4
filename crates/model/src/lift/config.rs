//! The lift part's configuration (`ModelConfig::encoder` and `ModelConfig::lift`): the ResNet
//! image encoder and its neck ([`EncoderConfig`], [`StageConfig`], [`BlockKind`]), the FLoSP
//! view transform and the depth-guided proposal ([`LiftConfig`], [`ImageFeatures`]), each with
//! the checks of its own fields. Re-exported by [`crate::config`].

use serde::{Deserialize, Serialize};

use crate::error::{Result, config_error};

/// Residual block type of the image encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// Two 3x3 convolutions (ResNet-18/34 style); output channels = stage width.
    Basic,
    /// 1x1 - 3x3 - 1x1 with expansion 4 (ResNet-50 style, stride on the 3x3).
    Bottleneck,
}

/// One encoder stage (torchvision's `layerN`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    /// Stage width (bottleneck width for `Bottleneck`). Example: `64`.
    pub width: i64,
    /// Number of residual blocks. Example: `3`.
    pub blocks: usize,
    /// Stride of the first block (1 or 2).
    pub stride: i64,
}

/// ResNet-style 2D encoder with a small top-down fusion neck.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Residual block type.
    pub block: BlockKind,
    /// Channels of the 7x7/2 stem convolution (followed by a 3x3/2 max pool).
    pub stem_channels: i64,
    /// Stages after the stem.
    pub stages: Vec<StageConfig>,
    /// How many of the last stages are fused by the neck (1 = last stage only). The output
    /// has the resolution of the first fused stage.
    pub fuse_stages: usize,
    /// Channels of the fused 2D feature map F^2D.
    pub out_channels: i64,
    /// Per-channel mean subtracted from the RGB image in [0, 1] (ImageNet).
    pub pixel_mean: [f64; 3],
    /// Per-channel standard deviation the image is divided by (ImageNet).
    pub pixel_std: [f64; 3],
}

impl EncoderConfig {
    /// Checks the encoder's own fields (errors name them `encoder.*`).
    pub(crate) fn validate(&self) -> Result<()> {
        if self.stages.is_empty() {
            return Err(config_error("encoder.stages", "need at least one stage"));
        }
        if self.fuse_stages < 1 || self.fuse_stages > self.stages.len() {
            return Err(config_error(
                "encoder.fuse_stages",
                format!(
                    "must be in 1..={}, got {}",
                    self.stages.len(),
                    self.fuse_stages
                ),
            ));
        }
        for (i, s) in self.stages.iter().enumerate() {
            if s.width < 1 || s.blocks < 1 || !(s.stride == 1 || s.stride == 2) {
                return Err(config_error(
                    &format!("encoder.stages[{i}]"),
                    format!("width >= 1, blocks >= 1, stride 1 or 2; got {s:?}"),
                ));
            }
        }
        if self.stem_channels < 1 || self.out_channels < 1 {
            return Err(config_error(
                "encoder",
                "stem_channels and out_channels must be >= 1",
            ));
        }
        if self.pixel_std.iter().any(|s| s.is_nan() || *s <= 0.0) {
            return Err(config_error("encoder.pixel_std", "every entry must be > 0"));
        }
        Ok(())
    }
}

/// FLoSP view transform and depth-guided proposal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiftConfig {
    /// Pseudo-LiDAR filter: keep back-projected points with velodyne x >= this (metres).
    pub min_x: f64,
    /// Pseudo-LiDAR filter: keep back-projected points with velodyne z < this (metres),
    /// as the SSC code bases do (`max_high = 80`).
    pub max_height: f64,
    /// Kernel of the proposal convolution that fuses F^3D with the visible mask V (odd).
    pub proposal_kernel: i64,
    /// Which voxels keep their FLoSP image features before the proposal convolution:
    /// `visible` (only the voxels in V, as SGN's seed features; the rest enter as zeros and
    /// are filled by PGSI and the 3D network; both presets) or `all` (every voxel, as
    /// MonoScene; what a checkpoint without this field was trained with).
    #[serde(default)]
    pub image_features: ImageFeatures,
}

impl LiftConfig {
    /// Checks the lift's own fields (errors name them `lift.*`).
    pub(crate) fn validate(&self) -> Result<()> {
        if self.proposal_kernel < 1 || self.proposal_kernel % 2 == 0 {
            return Err(config_error("lift.proposal_kernel", "must be odd and >= 1"));
        }
        Ok(())
    }
}

/// The voxels that keep their FLoSP features in the depth-guided proposal (`lift.image_features`).
/// The serde default is `All`, what every checkpoint written before the field existed used;
/// the presets choose `Visible` (docs/results.md measures why).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageFeatures {
    /// Every voxel (MonoScene's FLoSP): occluded voxels see the features of the surface in front.
    #[default]
    All,
    /// Only the voxels hit by the depth map (SGN's seeds): occupancy elsewhere cannot be read
    /// from the image alone.
    Visible,
}

impl ImageFeatures {
    /// Parses `all` / `visible`.
    pub fn parse(s: &str) -> Option<ImageFeatures> {
        match s {
            "all" => Some(ImageFeatures::All),
            "visible" => Some(ImageFeatures::Visible),
            _ => None,
        }
    }
}
