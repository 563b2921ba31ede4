//! `ModelConfig`: every shape and hyper-parameter of the ProOOD network, with the two presets
//! `tiny` (CPU-sized, one code path with `sgn-dense`) and `sgn-dense` (the paper's SGN dimensions), the
//! ablation switches, the checks between parts and the field-by-field differences.
//!
//! Each part's own config lives beside the part and checks its own fields: the encoder and the
//! lift in `lift/config.rs`, refine in `refine/config.rs`, the backbone in `backbone.rs`, the
//! prototypes in `prototypes.rs`, the losses in `losses.rs`; all are re-exported here.
//! `set.rs` reads a config from a TOML file and sets fields by their dotted paths.
//!
//! The config travels inside every checkpoint (safetensors metadata) and is compared field by
//! field on load. Defaults of the method's hyper-parameters are the paper's (Sec. 3 and the
//! implementation details of the supplement) and the released code's where the paper is silent
//! (see REFERENCE.md section 3).

mod set;

use serde::{Deserialize, Serialize};

pub use crate::backbone::{BackboneConfig, HeadPlacement, LevelConfig};
pub use crate::lift::config::{BlockKind, EncoderConfig, ImageFeatures, LiftConfig, StageConfig};
pub use crate::losses::LossConfig;
pub use crate::prototypes::PrototypeConfig;
pub use crate::refine::config::RefineConfig;

use crate::error::{ModelError, Result, config_error};

/// SemanticKITTI tail classes (share < 0.60 %), training ids: other-ground, truck, bicycle,
/// motorcycle, other-vehicle, trunk, person, bicyclist, motorcyclist, pole, traffic-sign.
pub const SEMANTIC_KITTI_TAIL: [i64; 11] = [12, 4, 2, 3, 5, 16, 6, 7, 8, 18, 19];

/// The whole network configuration. All shapes are parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Name of the preset this config started from (informational, but compared on load).
    /// Example: `"tiny"`.
    pub name: String,
    /// Number of classes K including the empty class 0. Example: `20` (SemanticKITTI).
    pub num_classes: i64,
    /// Tail classes C_tail (training ids, each in 1..K-1) used by PGTM (Eqs. 8-10).
    pub tail_classes: Vec<i64>,
    /// Label (output) grid [X, Y, Z]. Example: `[256, 256, 32]`.
    pub label_grid: [i64; 3],
    /// 3D feature grid [x, y, z] of F_coarse / F_refined; each axis must divide the label grid.
    /// Example: `[128, 128, 16]`.
    pub feature_grid: [i64; 3],
    /// Edge of one label-grid voxel in metres. Example: `0.2`.
    pub voxel_size: f64,
    /// Velodyne-frame position of the grid corner (voxel (0,0,0)'s lower corner), metres.
    /// Example: `[0.0, -25.6, -2.0]`.
    pub grid_origin: [f64; 3],
    /// Channels C of the 3D features (F_coarse, F_refined and the prototypes).
    pub feat_channels: i64,
    /// 2D image encoder.
    pub encoder: EncoderConfig,
    /// View transform and depth-guided proposal.
    pub lift: LiftConfig,
    /// Auxiliary occupancy head, PGSI and PGTM.
    pub refine: RefineConfig,
    /// 3D backbone and heads.
    pub backbone: BackboneConfig,
    /// Global EMA prototypes and their maturity gate.
    pub prototypes: PrototypeConfig,
    /// Loss weights and the PBCL temperature.
    pub loss: LossConfig,
    /// Ablation switches (baseline = all off).
    pub modules: ModuleSwitches,
}

/// Ablation switches; the baseline has all three off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModuleSwitches {
    /// Prototype-Guided Semantic Imputation (Eqs. 3-5).
    pub pgsi: bool,
    /// Prototype-Guided Tail Mining (Eqs. 6-11).
    pub pgtm: bool,
    /// Prototype-Based Contrastive Learning (Eqs. 12-14).
    pub pbcl: bool,
}

impl ModuleSwitches {
    /// All modules on (full ProOOD).
    pub const ALL: ModuleSwitches = ModuleSwitches {
        pgsi: true,
        pgtm: true,
        pbcl: true,
    };
    /// All modules off (the baseline network).
    pub const BASELINE: ModuleSwitches = ModuleSwitches {
        pgsi: false,
        pgtm: false,
        pbcl: false,
    };
}

fn imagenet_mean() -> [f64; 3] {
    [0.485, 0.456, 0.406]
}

fn imagenet_std() -> [f64; 3] {
    [0.229, 0.224, 0.225]
}

fn method_refine(aux_hidden: i64, psi_hidden: i64) -> RefineConfig {
    RefineConfig {
        occ_threshold: 0.5,
        aux_hidden,
        tau_att: 0.2,
        alpha_init: 0.2,
        eta: 0.3,
        delta: 0.1,
        topk_ratio: 0.02,
        tau_tail: 0.1,
        psi_hidden,
    }
}

fn method_prototypes() -> PrototypeConfig {
    PrototypeConfig {
        beta: 0.05,
        ema_start_step: 500,
        warmup_steps: 750,
        min_initialised_ratio: 0.7,
        min_quality: 0.3,
        quality_momentum: 0.9,
        min_voxels: 10,
        variance_eps: 1e-5,
    }
}

fn method_loss() -> LossConfig {
    LossConfig {
        ssc_weight: 3.0,
        aux_weight: 0.2,
        tail_weight: 1.0,
        proto_weight: 1.0,
        tau_cl: 0.1,
        sem_scal_weight: 1.0,
        geo_scal_weight: 1.0,
    }
}

impl ModelConfig {
    /// The CPU-sized model: 16-channel 3D features at 128x128x16, a two-level light U-Net,
    /// a two-stage ResNet-18-style encoder at 1/8 image resolution with 16 output channels,
    /// a 1x1x1 proposal conv, and a Linear SSC head (no LayerNorm) on the trilinearly
    /// upsampled features at the label grid.
    pub fn tiny() -> ModelConfig {
        ModelConfig {
            name: "tiny".into(),
            num_classes: 20,
            tail_classes: SEMANTIC_KITTI_TAIL.to_vec(),
            label_grid: [256, 256, 32],
            feature_grid: [128, 128, 16],
            voxel_size: 0.2,
            grid_origin: [0.0, -25.6, -2.0],
            feat_channels: 16,
            encoder: EncoderConfig {
                block: BlockKind::Basic,
                stem_channels: 16,
                stages: vec![
                    StageConfig {
                        width: 24,
                        blocks: 1,
                        stride: 2,
                    },
                    StageConfig {
                        width: 32,
                        blocks: 1,
                        stride: 2,
                    },
                ],
                fuse_stages: 2,
                out_channels: 16,
                pixel_mean: imagenet_mean(),
                pixel_std: imagenet_std(),
            },
            lift: LiftConfig {
                min_x: 0.0,
                max_height: 80.0,
                proposal_kernel: 1,
                image_features: ImageFeatures::Visible,
            },
            refine: method_refine(8, 16),
            backbone: BackboneConfig {
                levels: vec![
                    LevelConfig {
                        channels: 16,
                        blocks: 1,
                    },
                    LevelConfig {
                        channels: 32,
                        blocks: 1,
                    },
                ],
                decoder_blocks: 0,
                head: HeadPlacement::LabelGrid,
                head_layer_norm: false,
                head_depth_hits: false,
            },
            prototypes: method_prototypes(),
            loss: method_loss(),
            modules: ModuleSwitches::ALL,
        }
    }

    /// The project's network at the paper's SGN dimensions: ResNet-50 encoder (fused at 1/8),
    /// 128 channels at 128x128x16, logits at 256x256x32 through SGN's header (trilinear x2
    /// upsampling of the features, then LayerNorm + Linear). Dense 3x3x3 convolutions replace
    /// SGN's sparse ones; it is not the authors' released network (`proood-sgn`, see
    /// `crate::released`).
    pub fn sgn_dense() -> ModelConfig {
        ModelConfig {
            name: "sgn-dense".into(),
            num_classes: 20,
            tail_classes: SEMANTIC_KITTI_TAIL.to_vec(),
            label_grid: [256, 256, 32],
            feature_grid: [128, 128, 16],
            voxel_size: 0.2,
            grid_origin: [0.0, -25.6, -2.0],
            feat_channels: 128,
            encoder: EncoderConfig {
                block: BlockKind::Bottleneck,
                stem_channels: 64,
                stages: vec![
                    StageConfig {
                        width: 64,
                        blocks: 3,
                        stride: 1,
                    },
                    StageConfig {
                        width: 128,
                        blocks: 4,
                        stride: 2,
                    },
                    StageConfig {
                        width: 256,
                        blocks: 6,
                        stride: 2,
                    },
                    StageConfig {
                        width: 512,
                        blocks: 3,
                        stride: 2,
                    },
                ],
                fuse_stages: 3,
                out_channels: 128,
                pixel_mean: imagenet_mean(),
                pixel_std: imagenet_std(),
            },
            lift: LiftConfig {
                min_x: 0.0,
                max_height: 80.0,
                proposal_kernel: 3,
                image_features: ImageFeatures::Visible,
            },
            refine: method_refine(64, 64),
            backbone: BackboneConfig {
                levels: vec![
                    LevelConfig {
                        channels: 128,
                        blocks: 2,
                    },
                    LevelConfig {
                        channels: 128,
                        blocks: 1,
                    },
                ],
                decoder_blocks: 1,
                head: HeadPlacement::LabelGrid,
                head_layer_norm: true,
                head_depth_hits: false,
            },
            prototypes: method_prototypes(),
            loss: method_loss(),
            modules: ModuleSwitches::ALL,
        }
    }

    /// A preset by name (`tiny` or `sgn-dense`).
    pub fn preset(name: &str) -> Result<ModelConfig> {
        let valid = match name {
            "tiny" => return Ok(Self::tiny()),
            "sgn-dense" => return Ok(Self::sgn_dense()),
            "sgn" => {
                "the project's dense network at SGN's dimensions is `sgn-dense`; the authors' \
                      released network is `proood-sgn` (bring its .pth with `proood model import`)"
            }
            n if n.starts_with("proood-sgn") => {
                "that is the authors' released network, not one of the project's presets: import \
                 its checkpoint with `proood model import --from FILE.pth` and pass the \
                 .safetensors file"
            }
            _ => "the project's presets are tiny and sgn-dense (or give a model config .toml)",
        };
        Err(ModelError::UnknownPreset {
            name: name.to_string(),
            valid: valid.to_string(),
        })
    }

    /// The same config on other grids (label grid and feature grid), keeping voxel size and
    /// origin; for tests and small experiments.
    pub fn with_grids(mut self, label_grid: [i64; 3], feature_grid: [i64; 3]) -> ModelConfig {
        self.label_grid = label_grid;
        self.feature_grid = feature_grid;
        self
    }

    /// The same config with other ablation switches.
    pub fn with_modules(mut self, modules: ModuleSwitches) -> ModelConfig {
        self.modules = modules;
        self
    }

    /// Label-grid voxels per feature-grid voxel along each axis.
    pub fn grid_factor(&self) -> [i64; 3] {
        [
            self.label_grid[0] / self.feature_grid[0].max(1),
            self.label_grid[1] / self.feature_grid[1].max(1),
            self.label_grid[2] / self.feature_grid[2].max(1),
        ]
    }

    /// Edge lengths (metres) of one feature-grid voxel along x, y, z.
    pub fn feature_voxel_size(&self) -> [f64; 3] {
        let f = self.grid_factor();
        [
            self.voxel_size * f[0] as f64,
            self.voxel_size * f[1] as f64,
            self.voxel_size * f[2] as f64,
        ]
    }

    /// Number of voxels of the feature grid.
    pub fn feature_voxels(&self) -> i64 {
        self.feature_grid.iter().product()
    }

    /// Number of voxels of the label grid.
    pub fn label_voxels(&self) -> i64 {
        self.label_grid.iter().product()
    }

    /// Whether the auxiliary occupancy head g exists (it serves PGSI and PGTM).
    pub fn has_aux_head(&self) -> bool {
        self.modules.pgsi || self.modules.pgtm
    }

    /// Image-to-feature-map stride of the encoder output (stem 4 x strides up to the first
    /// fused stage).
    pub fn encoder_stride(&self) -> i64 {
        let first_fused = self
            .encoder
            .stages
            .len()
            .saturating_sub(self.encoder.fuse_stages);
        4 * self.encoder.stages[..=first_fused.min(self.encoder.stages.len().saturating_sub(1))]
            .iter()
            .map(|s| s.stride)
            .product::<i64>()
    }

    /// Checks every constraint between fields; called by every constructor. Each part checks
    /// its own fields; here are the network-wide fields and the checks between parts.
    pub fn validate(&self) -> Result<()> {
        self.validate_classes()?;
        self.validate_grids()?;
        if self.voxel_size.is_nan() || self.voxel_size <= 0.0 {
            return Err(config_error(
                "voxel_size",
                format!("must be > 0, got {}", self.voxel_size),
            ));
        }
        if self.feat_channels < 1 {
            return Err(config_error("feat_channels", "must be >= 1"));
        }
        self.encoder.validate()?;
        self.lift.validate()?;
        self.refine.validate()?;
        self.validate_levels()?;
        self.prototypes.validate()?;
        self.loss.validate()
    }

    /// At least 3 classes; the tail classes are distinct non-empty classes.
    fn validate_classes(&self) -> Result<()> {
        let k = self.num_classes;
        if k < 3 {
            return Err(config_error(
                "num_classes",
                format!("need at least 3 (empty + 2), got {k}"),
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        for &t in &self.tail_classes {
            if t < 1 || t >= k {
                return Err(config_error(
                    "tail_classes",
                    format!("class {t} is outside 1..{} (the non-empty classes)", k - 1),
                ));
            }
            if !seen.insert(t) {
                return Err(config_error(
                    "tail_classes",
                    format!("class {t} is listed twice"),
                ));
            }
        }
        Ok(())
    }

    /// Positive grid sizes; each feature-grid axis divides the label-grid axis.
    fn validate_grids(&self) -> Result<()> {
        for a in 0..3 {
            let (l, f) = (self.label_grid[a], self.feature_grid[a]);
            if l < 1 || f < 1 {
                return Err(config_error(
                    "label_grid/feature_grid",
                    format!("axis {a}: sizes must be positive, got label {l}, feature {f}"),
                ));
            }
            if l % f != 0 {
                return Err(config_error(
                    "feature_grid",
                    format!("axis {a}: feature size {f} does not divide label size {l}"),
                ));
            }
        }
        Ok(())
    }

    /// The backbone's levels: level 0 has `feat_channels` (the prototypes' space), and every
    /// feature-grid axis halves once per further level.
    fn validate_levels(&self) -> Result<()> {
        let b = &self.backbone;
        if let Some(first) = b.levels.first()
            && first.channels != self.feat_channels
        {
            return Err(config_error(
                "backbone.levels[0].channels",
                format!(
                    "must equal feat_channels ({}), got {} (prototypes live in this space)",
                    self.feat_channels, first.channels
                ),
            ));
        }
        b.validate()?;
        let div = 1i64 << (b.levels.len() - 1);
        for a in 0..3 {
            if self.feature_grid[a] % div != 0 {
                return Err(config_error(
                    "backbone.levels",
                    format!(
                        "{} levels need every feature-grid axis divisible by {div}; axis {a} is {}",
                        b.levels.len(),
                        self.feature_grid[a]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Field-by-field differences `field: self X, other Y` (empty when equal).
    pub fn differences(
        &self,
        other: &ModelConfig,
        self_label: &str,
        other_label: &str,
    ) -> Vec<String> {
        let a = serde_json::to_value(self).unwrap_or(serde_json::Value::Null);
        let b = serde_json::to_value(other).unwrap_or(serde_json::Value::Null);
        let mut out = Vec::new();
        diff_values("", &a, &b, self_label, other_label, &mut out);
        out
    }

    /// The config as JSON (as stored in checkpoints).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses and validates a config from JSON.
    pub fn from_json(text: &str) -> Result<ModelConfig> {
        let cfg: ModelConfig = serde_json::from_str(text)
            .map_err(|e| config_error("<json>", format!("cannot parse model config: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }
}

fn diff_values(
    path: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
    la: &str,
    lb: &str,
    out: &mut Vec<String>,
) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(ma), Value::Object(mb)) => {
            let mut keys: Vec<&String> = ma.keys().chain(mb.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match (ma.get(k), mb.get(k)) {
                    (Some(x), Some(y)) => diff_values(&p, x, y, la, lb, out),
                    (x, y) => out.push(format!("{p}: {la} {}, {lb} {}", show(x), show(y))),
                }
            }
        }
        (Value::Array(va), Value::Array(vb)) if va.len() == vb.len() && !is_scalar_array(va) => {
            for (i, (x, y)) in va.iter().zip(vb).enumerate() {
                diff_values(&format!("{path}[{i}]"), x, y, la, lb, out);
            }
        }
        _ => {
            if a != b {
                out.push(format!("{path}: {la} {a}, {lb} {b}"));
            }
        }
    }
}

fn is_scalar_array(v: &[serde_json::Value]) -> bool {
    v.iter().all(|x| !(x.is_object() || x.is_array()))
}

fn show(v: Option<&serde_json::Value>) -> String {
    v.map(|x| x.to_string())
        .unwrap_or_else(|| "<absent>".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate() {
        ModelConfig::tiny().validate().unwrap();
        ModelConfig::sgn_dense().validate().unwrap();
        assert_eq!(ModelConfig::tiny().encoder_stride(), 8);
        assert_eq!(ModelConfig::sgn_dense().encoder_stride(), 8);
    }

    #[test]
    fn json_round_trip_and_differences() {
        let a = ModelConfig::tiny();
        let b = ModelConfig::from_json(&a.to_json()).unwrap();
        assert_eq!(a, b);
        let mut c = a.clone();
        c.backbone.levels[1].channels = 40;
        c.refine.eta = 0.5;
        let d = a.differences(&c, "checkpoint", "model");
        assert_eq!(
            d,
            vec![
                "backbone.levels[1].channels: checkpoint 32, model 40".to_string(),
                "refine.eta: checkpoint 0.3, model 0.5".to_string()
            ]
        );
    }

    #[test]
    fn a_config_without_image_features_is_one_trained_with_all() {
        let tiny = ModelConfig::tiny();
        assert_eq!(tiny.lift.image_features, ImageFeatures::Visible);
        let json = tiny.to_json();
        assert!(json.contains("\"image_features\":\"visible\""), "{json}");
        let old = json.replace(",\"image_features\":\"visible\"", "");
        assert_ne!(old, json);
        assert_eq!(
            ModelConfig::from_json(&old).unwrap().lift.image_features,
            ImageFeatures::All
        );
        let typo = json.replace("\"visible\"", "\"visble\"");
        assert!(ModelConfig::from_json(&typo).is_err());
    }

    #[test]
    fn every_part_checks_its_fields_under_their_paths() {
        for (key, value, field) in [
            ("tail_classes", "[4, 4]", "tail_classes"),
            ("encoder.fuse_stages", "3", "encoder.fuse_stages"),
            ("lift.proposal_kernel", "2", "lift.proposal_kernel"),
            ("refine.topk_ratio", "0.0", "refine.topk_ratio"),
            ("feat_channels", "8", "backbone.levels[0].channels"),
            ("backbone.levels[1].channels", "0", "backbone.levels"),
            ("feature_grid", "[128, 128, 1]", "backbone.levels"),
            ("prototypes.min_quality", "-0.5", "prototypes.min_quality"),
            ("loss.tau_cl", "0", "loss.tau_cl"),
            ("loss.sem_scal_weight", "-1", "loss.sem_scal_weight"),
        ] {
            let e = ModelConfig::tiny().set(key, value).unwrap_err().to_string();
            assert!(e.contains(&format!("`{field}`: ")), "{key}={value}: {e}");
        }
    }

    #[test]
    fn invalid_grid_is_named() {
        let c = ModelConfig::tiny().with_grids([32, 32, 4], [12, 16, 2]);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("feature_grid") && e.contains("axis 0"), "{e}");
        assert!(ModelConfig::preset("huge").is_err());
    }
}
