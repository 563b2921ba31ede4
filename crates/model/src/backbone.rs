//! The `backbone` part (checkpoint prefix `backbone`): F' -> F_refined, SSC logits at the label
//! grid and tail logits (paper Sec. 3.2 "3D backbone", Eq. 11 for the tail head).
//!
//! A dense 3D U-Net: level 0 at the feature grid with `feat_channels`, every further level a
//! stride-2 3x3x3 conv + BN + ReLU and residual blocks; the decoder goes back with 2x2x2
//! transposed convolutions + BN + ReLU, adds the skip, and runs `decoder_blocks` residual
//! blocks. Runs in libtorch's channels-last layout (faster on CPU).
//! Differs from SGN: SGN's backbone uses sparse convolutions and its geometry-aware
//! diffusion; here every convolution is dense (same receptive fields, more FLOPs).
//! Runnable alone: build it on `&vs.root() / "backbone"` and load the `backbone` tensors.
//!
//! Its configuration ([`BackboneConfig`], [`LevelConfig`], [`HeadPlacement`];
//! `ModelConfig::backbone`, re-exported by [`crate::config`]) is here too, with the checks of
//! its own fields.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module, ModuleT};
use tch::{Device, Kind, Tensor};

use crate::config::ModelConfig;
use crate::error::{Result, config_error, shape_error};
use crate::heads::{SscHead, TailHead};
use crate::interfaces::{BackboneOutput, RefineOutput};
use crate::layers::{ConvBn, ResBlock3d, bn_config, channels_last, voxel_rows};

/// One level of the 3D U-Net backbone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelConfig {
    /// Channels at this level (level 0 must equal `feat_channels`).
    pub channels: i64,
    /// Residual blocks (two 3x3x3 convolutions each) on the encoder side.
    pub blocks: usize,
}

/// Where the SSC head runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadPlacement {
    /// As SGN/VoxFormer: upsample the features trilinearly to the label grid, then
    /// LayerNorm + Linear per voxel.
    LabelGrid,
    /// LayerNorm + Linear per voxel at the feature grid, then upsample the logits trilinearly
    /// to the label grid (the features are upsampled too, for the scores). Fewer head FLOPs,
    /// but on a CPU upsampling K logit channels costs more than the head at the label grid.
    FeatureGrid,
}

/// 3D backbone producing F_refined, the SSC head and the tail head phi.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneConfig {
    /// Levels from fine to coarse; each further level halves the grid (stride-2 conv).
    pub levels: Vec<LevelConfig>,
    /// Residual blocks after each skip connection on the decoder side.
    pub decoder_blocks: usize,
    /// Where the SSC head runs (the upsampling is trilinear with `align_corners = true`).
    pub head: HeadPlacement,
    /// LayerNorm before the SSC head's Linear (SGN: true; `tiny`: false, it costs as much as
    /// the Linear at the label grid on a CPU).
    pub head_layer_norm: bool,
    /// The SSC head also sees the depth hits at the label grid: one more input per voxel,
    /// 1 where a pseudo-LiDAR point of the depth map falls in the label-grid voxel (the
    /// visible set V at the head's resolution). The feature grid's V reaches the head only
    /// through the U-Net and the trilinear upsampling, which blur a hit over 2x2x2 label
    /// voxels and its neighbours. Off in checkpoints written before the field existed.
    #[serde(default)]
    pub head_depth_hits: bool,
}

impl BackboneConfig {
    /// Checks the backbone's own fields (errors name them `backbone.*`); level 0's channels and
    /// the levels against the feature grid are checked by [`ModelConfig::validate`].
    pub(crate) fn validate(&self) -> Result<()> {
        if self.levels.is_empty() {
            return Err(config_error("backbone.levels", "need at least one level"));
        }
        if self.levels.iter().any(|l| l.channels < 1) {
            return Err(config_error("backbone.levels", "channels must be >= 1"));
        }
        Ok(())
    }
}

#[derive(Debug)]
struct EncoderLevel {
    down: Option<ConvBn<nn::Conv3D>>,
    blocks: Vec<ResBlock3d>,
}

#[derive(Debug)]
struct DecoderLevel {
    up: nn::ConvTranspose3D,
    up_bn: nn::BatchNorm,
    blocks: Vec<ResBlock3d>,
}

/// The backbone part with its heads.
#[derive(Debug)]
pub struct Backbone {
    encoder: Vec<EncoderLevel>,
    decoder: Vec<DecoderLevel>,
    ssc_head: SscHead,
    tail_head: Option<TailHead>,
    grid: [i64; 3],
    channels: i64,
    classes: i64,
    device: Device,
}

impl Backbone {
    /// Builds the part on `p` (use `&vs.root() / "backbone"`).
    pub fn new(p: &nn::Path, cfg: &ModelConfig) -> Result<Backbone> {
        cfg.validate()?;
        let levels = &cfg.backbone.levels;
        let mut encoder = Vec::new();
        for (l, lv) in levels.iter().enumerate() {
            let ep = p / format!("enc{l}");
            let down = (l > 0).then(|| {
                ConvBn::new3d(
                    &ep / "down",
                    &ep / "down_bn",
                    levels[l - 1].channels,
                    lv.channels,
                    3,
                    2,
                )
            });
            let blocks = (0..lv.blocks)
                .map(|b| ResBlock3d::new(&(&ep / "blocks" / b), lv.channels))
                .collect();
            encoder.push(EncoderLevel { down, blocks });
        }
        let mut decoder = Vec::new();
        for l in 0..levels.len().saturating_sub(1) {
            let dp = p / format!("dec{l}");
            let tcfg = nn::ConvTransposeConfig {
                stride: 2,
                bias: false,
                ..Default::default()
            };
            let up = nn::conv_transpose3d(
                &dp / "up",
                levels[l + 1].channels,
                levels[l].channels,
                2,
                tcfg,
            );
            let up_bn = nn::batch_norm3d(&dp / "up_bn", levels[l].channels, bn_config());
            let blocks = (0..cfg.backbone.decoder_blocks)
                .map(|b| ResBlock3d::new(&(&dp / "blocks" / b), levels[l].channels))
                .collect();
            decoder.push(DecoderLevel { up, up_bn, blocks });
        }
        let c = cfg.feat_channels;
        Ok(Backbone {
            encoder,
            decoder,
            ssc_head: SscHead::new(
                &(p / "ssc_head"),
                c,
                cfg.num_classes,
                cfg.backbone.head,
                cfg.backbone.head_layer_norm,
                cfg.label_grid,
                cfg.backbone.head_depth_hits,
            ),
            tail_head: cfg
                .modules
                .pgtm
                .then(|| TailHead::new(&(p / "tail_head"), c, cfg.num_classes)),
            grid: cfg.feature_grid,
            channels: c,
            classes: cfg.num_classes,
            device: p.device(),
        })
    }

    /// The U-Net: x [1, C, x, y, z] -> F_refined at the feature grid [1, C, x, y, z].
    fn unet(&self, x: &Tensor, train: bool) -> Tensor {
        let mut skips = Vec::with_capacity(self.encoder.len());
        let mut x = x.shallow_clone();
        for lv in &self.encoder {
            if let Some(d) = &lv.down {
                x = d.forward(&x, train, true);
            }
            for b in &lv.blocks {
                x = b.forward(&x, train);
            }
            skips.push(x.shallow_clone());
        }
        for l in (0..self.decoder.len()).rev() {
            let dl = &self.decoder[l];
            x = dl.up_bn.forward_t(&dl.up.forward(&x), train).relu() + &skips[l];
            for b in &dl.blocks {
                x = b.forward(&x, train);
            }
        }
        x
    }

    /// Whether the SSC head takes the label-grid depth hits (`backbone.head_depth_hits`):
    /// then [`Backbone::forward_t`] needs them.
    pub fn takes_depth_hits(&self) -> bool {
        self.ssc_head.takes_depth_hits()
    }

    /// Checks the label-grid depth hits against what the head takes.
    fn check_hits(&self, hits: Option<&Tensor>) -> Result<Option<Tensor>> {
        match (self.takes_depth_hits(), hits) {
            (true, Some(h)) => {
                let grid = self.ssc_head.label_grid();
                if h.size() != grid {
                    return Err(shape_error(
                        "label_hits",
                        format!("{grid:?} (the label grid)"),
                        h.size(),
                    ));
                }
                if !matches!(h.kind(), Kind::Uint8 | Kind::Bool) {
                    return Err(crate::error::input_error(
                        "label_hits",
                        format!(
                            "{:?} given; pass points per voxel as uint8 (LiftOutput::label_hits) or a bool mask",
                            h.kind()
                        ),
                    ));
                }
                Ok(Some(h.to_device(self.device)))
            }
            (true, None) => Err(crate::error::input_error(
                "label_hits",
                "this backbone's SSC head takes the label-grid depth hits \
                 (backbone.head_depth_hits); pass LiftOutput::label_hits",
            )),
            (false, _) => Ok(None),
        }
    }

    /// Inference up to the SSC head (no gradients, running batch-norm statistics): F'
    /// [C, x, y, z] -> F_refined [1, C, x, y, z] at the feature grid (channels-last storage),
    /// what [`SscHead::forward`] takes. The pipeline's backbone stage sends this and the score
    /// stage runs the head ([`crate::Checkpoint::load_ssc_head`]).
    pub fn refined_features(&self, features: &Tensor) -> Result<Tensor> {
        let f = self.unet_input(features)?;
        Ok(tch::no_grad(|| self.unet(&f, false)))
    }

    /// F' [C, x, y, z] checked against the feature grid, as the U-Net takes it: float32
    /// [1, C, x, y, z] on the part's device, channels-last storage.
    fn unet_input(&self, features: &Tensor) -> Result<Tensor> {
        let [x, y, z] = self.grid;
        let c = self.channels;
        if features.size() != [c, x, y, z] {
            return Err(shape_error(
                "features",
                format!("[{c}, {x}, {y}, {z}]"),
                features.size(),
            ));
        }
        Ok(channels_last(
            &features
                .to_device(self.device)
                .to_kind(Kind::Float)
                .unsqueeze(0),
        ))
    }

    /// Forward pass from F', I_tail and, when the head takes them
    /// ([`Backbone::takes_depth_hits`]), the label-grid depth hits; `train` selects batch-norm
    /// batch statistics.
    pub fn forward_t(
        &self,
        features: &Tensor,
        tail_indices: &Tensor,
        hits: Option<&Tensor>,
        train: bool,
    ) -> Result<BackboneOutput> {
        let f = self.unet_input(features)?;
        let [x, y, z] = self.grid;
        let ts = tail_indices.size();
        if ts.len() != 1 {
            return Err(shape_error("tail_indices", "[n]", ts));
        }
        let label_hits = self.check_hits(hits)?;
        let n = x * y * z;
        let idx = tail_indices.to_device(self.device).to_kind(Kind::Int64);
        if ts[0] > 0 {
            let (lo, hi) = (idx.min().int64_value(&[]), idx.max().int64_value(&[]));
            if lo < 0 || hi >= n {
                return Err(crate::error::input_error(
                    "tail_indices",
                    format!("indices must be in 0..{n}, found {lo}..={hi}"),
                ));
            }
        }
        let refined = self.unet(&f, train);
        let (up, logits) = self.ssc_head.forward(&refined, label_hits.as_ref());
        let tail_logits = match &self.tail_head {
            Some(h) => h.forward(&voxel_rows(&refined.squeeze_dim(0)), &idx),
            None => Tensor::zeros([0, self.classes], (Kind::Float, self.device)),
        };
        Ok(BackboneOutput {
            features: up.squeeze_dim(0),
            logits: logits.squeeze_dim(0),
            tail_logits,
            tail_indices: idx,
        })
    }

    /// Forward pass from the refine part's output and the lift's label-grid hits.
    pub fn forward_refined(
        &self,
        refine: &RefineOutput,
        hits: Option<&Tensor>,
        train: bool,
    ) -> Result<BackboneOutput> {
        self.forward_t(&refine.features, &refine.tail_indices, hits, train)
    }

    /// Inference forward pass (no gradients, running batch-norm statistics).
    pub fn forward(&self, refine: &RefineOutput, hits: Option<&Tensor>) -> Result<BackboneOutput> {
        tch::no_grad(|| self.forward_refined(refine, hits, false))
    }
}
