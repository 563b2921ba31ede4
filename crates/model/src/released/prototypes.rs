//! The released prototype modules' buffers and their readiness gate.
//!
//! The released head has three prototype modules, each `prototypes` [K-1, D] (row i = class
//! i + 1), `prototype_initialized` bool [K-1], `prototype_quality` [K-1], `prototype_step`
//! int64 scalar and `alpha_scalar`:
//!
//! - `pts_bbox_head.input_prototype_module` (D = 128, PGSI) and
//!   `pts_bbox_head.tail_voxel_selector.prototype_module` (the same module registered twice;
//!   tail mining ranks with it). Loading a released state dict writes the tail selector's copy
//!   last, so that copy is the one in force (docs/released-sgn.md, quirk 7);
//! - `pts_bbox_head.output_prototype_module` (D = 64): EchoOOD's prototypes, and the gate of
//!   tail mining (quirk 9).
//!
//! `prototype_proj.*` of each module is never used at inference and is not built here.

use tch::nn;
use tch::{Kind, Tensor};

use super::config::{EMBED, HEAD_CHANNELS, ReleasedConfig};
use super::dense::buffer;

/// Training step from which the released code uses a prototype module (both datasets).
pub const PROTOTYPE_WARMUP_STEPS: i64 = 750;
/// Share of initialised rows the released gate requires.
pub const MIN_INITIALISED_SHARE: f64 = 0.7;
/// Mean quality of the initialised rows the released gate requires.
pub const MIN_MEAN_QUALITY: f64 = 0.3;

/// One released prototype module's buffers (the inference-time ones).
#[derive(Debug)]
pub struct ReleasedPrototypeModule {
    prototypes: Tensor,
    initialized: Tensor,
    quality: Tensor,
    step: Tensor,
    alpha: Tensor,
}

impl ReleasedPrototypeModule {
    /// The module's buffers under `p` (e.g. `root / "pts_bbox_head" / "output_prototype_module"`):
    /// `rows` prototypes of `dim` channels.
    pub fn new(p: &nn::Path, rows: i64, dim: i64) -> ReleasedPrototypeModule {
        ReleasedPrototypeModule {
            prototypes: buffer(p, "prototypes", &[rows, dim], Kind::Float),
            initialized: buffer(p, "prototype_initialized", &[rows], Kind::Bool),
            quality: buffer(p, "prototype_quality", &[rows], Kind::Float),
            step: buffer(p, "prototype_step", &[], Kind::Int64),
            alpha: buffer(p, "alpha_scalar", &[], Kind::Float),
        }
    }

    /// `pts_bbox_head.output_prototype_module` under the checkpoint root: [K-1, 64].
    pub fn output(root: &nn::Path, cfg: &ReleasedConfig) -> ReleasedPrototypeModule {
        ReleasedPrototypeModule::new(
            &(root / "pts_bbox_head" / "output_prototype_module"),
            cfg.num_classes - 1,
            HEAD_CHANNELS,
        )
    }

    /// A 128-d input prototype module (`input_prototype_module` or
    /// `tail_voxel_selector.prototype_module`) under `p`.
    pub(crate) fn input(p: &nn::Path, cfg: &ReleasedConfig) -> ReleasedPrototypeModule {
        ReleasedPrototypeModule::new(p, cfg.num_classes - 1, EMBED)
    }

    /// All K-1 prototype rows [K-1, D], initialised or not.
    pub fn prototypes(&self) -> &Tensor {
        &self.prototypes
    }

    /// Which rows are initialised, bool [K-1].
    pub fn initialized(&self) -> &Tensor {
        &self.initialized
    }

    /// The module's training step.
    pub fn step(&self) -> i64 {
        self.step.int64_value(&[])
    }

    /// PGSI's weight `alpha_scalar` (a scalar tensor).
    pub fn alpha(&self) -> &Tensor {
        &self.alpha
    }

    /// The released readiness gate: step >= 750, at least one row initialised, the share of
    /// initialised rows >= 0.7 and the mean quality of the initialised rows >= 0.3. Both
    /// statistics are float32 means (as the released code takes them) compared in double.
    pub fn in_use(&self) -> bool {
        if self.step() < PROTOTYPE_WARMUP_STEPS {
            return false;
        }
        let init = self.initialized.to_kind(Kind::Bool);
        if init.any().int64_value(&[]) == 0 {
            return false;
        }
        let share = init
            .to_kind(Kind::Float)
            .mean(Kind::Float)
            .double_value(&[]);
        let quality = self
            .quality
            .masked_select(&init)
            .mean(Kind::Float)
            .double_value(&[]);
        share >= MIN_INITIALISED_SHARE && quality >= MIN_MEAN_QUALITY
    }
}

/// The prototypes EchoOOD scores with, as released: every one of the K-1 rows of
/// `output_prototype_module.prototypes` [K-1, 64], initialised or not (an uninitialised row is
/// whatever the checkpoint holds; zero rows give cosine 0). A copy, float32, on the module's
/// device.
pub fn scoring_prototypes(output: &ReleasedPrototypeModule) -> Tensor {
    output.prototypes().to_kind(Kind::Float).copy()
}
