//! `ProoodModel`: all parts on one var store, for training and single-process inference.
//!
//! Inference: `forward(&inputs)` = lift -> refine (with the stored prototypes) -> backbone under
//! `tch::no_grad` with running batch-norm statistics. Training: `forward_train(&batch)` runs the
//! same graph with gradients and batch statistics, computes every loss term (`total_loss`),
//! then updates the EMA prototypes (Eq. 1) from the detached refined features and the ground
//! truth. The optimiser step is the caller's (e.g. `nn::AdamW` on `var_store()`).
//! Deterministic on CPU for a given `tch::manual_seed` before `new`.

use std::path::Path;

use tch::nn;
use tch::{Device, Tensor};

use crate::backbone::Backbone;
use crate::checkpoint::{Checkpoint, Part, save_checkpoint};
use crate::config::ModelConfig;
use crate::error::{Result, input_error};
use crate::interfaces::{FrameInputs, ModelOutputs};
use crate::labels::{downsample_labels, prepare_labels};
use crate::lift::Lift;
use crate::losses::{ClassWeights, LossTerms, total_loss};
use crate::prototypes::{PrototypeView, Prototypes};
use crate::refine::Refine;

/// One training example: the frame's inputs and its label grid.
#[derive(Debug)]
pub struct TrainBatch {
    /// Image, depth, projection.
    pub inputs: FrameInputs,
    /// SSC labels [X, Y, Z] on the label grid (0 = empty, 1..K-1, 255 = ignore); any integer
    /// dtype, or float32 holding integral ids (the released preprocessing's `_1_1.npy`).
    pub labels: Tensor,
}

/// The whole network.
#[derive(Debug)]
pub struct ProoodModel {
    vs: nn::VarStore,
    config: ModelConfig,
    lift: Lift,
    refine: Refine,
    backbone: Backbone,
    prototypes: Prototypes,
    class_weights: ClassWeights,
}

impl ProoodModel {
    /// Builds every part on a new var store on `device` (random initialisation).
    pub fn new(config: &ModelConfig, device: Device) -> Result<ProoodModel> {
        config.validate()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let lift = Lift::new(&(&root / Part::Lift.prefix()), config)?;
        let refine = Refine::new(&(&root / Part::Refine.prefix()), config)?;
        let backbone = Backbone::new(&(&root / Part::Backbone.prefix()), config)?;
        let prototypes = Prototypes::new(&(&root / Part::Prototypes.prefix()), config)?;
        Ok(ProoodModel {
            vs,
            config: config.clone(),
            lift,
            refine,
            backbone,
            prototypes,
            class_weights: ClassWeights::uniform(config.num_classes),
        })
    }

    /// Builds the model from a checkpoint's config and loads every part.
    pub fn load(path: impl AsRef<Path>, device: Device) -> Result<ProoodModel> {
        let ckpt = Checkpoint::read(path)?;
        let mut m = ProoodModel::new(ckpt.config(), device)?;
        ckpt.load_into(&m.vs, &Part::ALL)?;
        m.config = ckpt.config().clone();
        Ok(m)
    }

    /// Loads the given parts from a checkpoint written for this model's config (strict); the
    /// other parts keep their values. Errors name differing config fields or tensors.
    pub fn load_parts(&mut self, path: impl AsRef<Path>, parts: &[Part]) -> Result<()> {
        let ckpt = Checkpoint::read(path)?;
        ckpt.check_config(&self.config)?;
        // Load into a scratch store holding only the selected parts, then copy over, so the
        // strict check sees exactly those parts.
        let scratch = ckpt.build(self.vs.device(), parts, |root, cfg| {
            for p in parts {
                match p {
                    Part::Lift => drop(Lift::new(&(root / "lift"), cfg)?),
                    Part::Refine => drop(Refine::new(&(root / "refine"), cfg)?),
                    Part::Backbone => drop(Backbone::new(&(root / "backbone"), cfg)?),
                    Part::Prototypes => drop(Prototypes::new(&(root / "prototypes"), cfg)?),
                }
            }
            Ok(())
        })?;
        let src = scratch.vs.variables();
        let dst = self.vs.variables();
        tch::no_grad(|| -> Result<()> {
            for (name, t) in &src {
                match dst.get(name) {
                    Some(d) => {
                        let mut d = d.shallow_clone();
                        d.f_copy_(t)?;
                    }
                    None => {
                        return Err(input_error(
                            "checkpoint",
                            format!("model has no variable `{name}`"),
                        ));
                    }
                }
            }
            Ok(())
        })
    }

    /// Saves weights, buffers and config atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        save_checkpoint(path.as_ref(), &self.vs, &self.config)
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The var store (for optimisers).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Mutable var store (freeze, device moves).
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }

    /// The device of the variables.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The lift part.
    pub fn lift(&self) -> &Lift {
        &self.lift
    }

    /// The refine part.
    pub fn refine(&self) -> &Refine {
        &self.refine
    }

    /// The backbone part.
    pub fn backbone(&self) -> &Backbone {
        &self.backbone
    }

    /// The prototypes.
    pub fn prototypes(&self) -> &Prototypes {
        &self.prototypes
    }

    /// The prototypes, mutable (e.g. to update them outside `forward_train`).
    pub fn prototypes_mut(&mut self) -> &mut Prototypes {
        &mut self.prototypes
    }

    /// Sets the SSC cross-entropy class weights (default uniform).
    pub fn set_class_weights(&mut self, weights: ClassWeights) -> Result<()> {
        if weights.0.len() as i64 != self.config.num_classes {
            return Err(input_error(
                "class_weights",
                format!(
                    "expected {} weights, got {}",
                    self.config.num_classes,
                    weights.0.len()
                ),
            ));
        }
        self.class_weights = weights;
        Ok(())
    }

    /// Full forward pass with an explicit prototype view; `train` selects batch statistics.
    pub fn forward_t(
        &self,
        inputs: &FrameInputs,
        protos: &PrototypeView,
        train: bool,
    ) -> Result<ModelOutputs> {
        let lift = self.lift.forward_t(inputs, train)?;
        let refine = self.refine.forward_t(&lift, protos, train)?;
        let backbone = self
            .backbone
            .forward_refined(&refine, lift.label_hits.as_ref(), train)?;
        Ok(ModelOutputs {
            lift,
            refine,
            backbone,
        })
    }

    /// Inference: no gradients, running statistics, the stored prototypes.
    pub fn forward(&self, inputs: &FrameInputs) -> Result<ModelOutputs> {
        tch::no_grad(|| self.forward_t(inputs, &self.prototypes.view(), false))
    }

    /// One training forward pass: outputs, every loss term, then the prototype EMA update.
    pub fn forward_train(&mut self, batch: &TrainBatch) -> Result<(ModelOutputs, LossTerms)> {
        let cfg = &self.config;
        let labels = prepare_labels(
            &batch.labels,
            cfg.label_grid,
            cfg.num_classes,
            self.device(),
        )?;
        let coarse = downsample_labels(&labels, cfg.grid_factor(), cfg.num_classes);
        let view = self.prototypes.view();
        let outputs = self.forward_t(&batch.inputs, &view, true)?;
        let losses = total_loss(cfg, &outputs, &labels, &coarse, &view, &self.class_weights)?;
        self.prototypes
            .update(&outputs.backbone.features, &labels)?;
        Ok((outputs, losses))
    }
}
