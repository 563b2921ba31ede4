//! Stage `backbone`: the model's backbone part, loaded alone from the checkpoint. For the
//! project's network (paper Sec. 3.2 "3D backbone": the 3D network; `backbone.*`), F' to
//! F_refined at the feature grid; for the released ProOOD-SGN, SDB over the refined features
//! and the guidance (`pts_bbox_head.sdb.*`).
//!
//! The SSC head (and the released x2 upsampling and header) runs in the score stage, where
//! its logits and the upsampled features are consumed: this edge carries the feature grid
//! (16.8 MB a frame for `tiny`, 67 MB for the released network at full size) instead of the
//! label-grid logits and features (168 MB + 134 MB for `tiny`). The tail head is a training
//! output and does not run here.
//!
//! In: `features` f32 [C, x, y, z], `tail_indices` i64 [n], the released network's
//! `guidance` f32 [8, x, y, z], `label_hits`?, `seen`?, `gt`?
//! Out: the project's `features` f32 [C, x, y, z] (channels-last strides) or the released
//! `head_features` f32 [64, x, y, z]; `label_hits`, `seen`, `gt` carried on by the runtime.

use proood_config::edges::{FEATURES, GUIDANCE, HEAD_FEATURES};
use proood_config::{ResolvedPipeline, StageName};
use proood_model::released::checkpoint::prefixes;
use proood_model::released::{LoadedReleased, ReleasedBackbone};
use proood_model::{AnyCheckpoint, Backbone, LoadedPart};
use proood_runtime::message::MessageView;
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};

/// The backbone part of either network.
enum Network {
    Proood(LoadedPart<Backbone>),
    Released(LoadedReleased<ReleasedBackbone>),
}

/// The backbone stage.
pub struct BackboneStage {
    network: Network,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

impl BackboneStage {
    /// Loads the backbone part of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<BackboneStage, StageError> {
        let device = cfg.device(StageName::Backbone).map_err(fatal)?;
        let network = match AnyCheckpoint::read(&cfg.checkpoint).map_err(fatal)? {
            AnyCheckpoint::Proood(c) => Network::Proood(c.load_backbone(device).map_err(fatal)?),
            AnyCheckpoint::Released(c) => Network::Released(
                c.build(device, prefixes::BACKBONE, ReleasedBackbone::new)
                    .map_err(fatal)?
                    .at_precision(cfg.stage(StageName::Backbone).precision),
            ),
        };
        Ok(BackboneStage { network })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<BackboneStage>, StageError> {
        Ok(ProcessStage::new(
            BackboneStage::new(cfg)?,
            cfg.edge_out(StageName::Backbone).map_err(fatal)?.contract(),
        ))
    }
}

impl Process for BackboneStage {
    fn name(&self) -> &str {
        "backbone"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let features = wrap(input, FEATURES)?;
        match &self.network {
            Network::Proood(backbone) => {
                let refined = backbone.refined_features(&features).map_err(failed)?;
                Outgoing::new().tensor(FEATURES, refined.squeeze_dim(0))
            }
            Network::Released(backbone) => {
                let guidance = wrap(input, GUIDANCE)?;
                let sdb = backbone
                    .sdb_features(&features, &guidance)
                    .map_err(failed)?;
                Outgoing::new().tensor(HEAD_FEATURES, sdb)
            }
        }
    }
}
