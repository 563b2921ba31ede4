//! Stage `backbone`: the model's backbone part, loaded alone from the checkpoint. For the
//! project's network (paper Sec. 3.2 "3D backbone": the 3D network, the SSC head at the label
//! grid and the tail head phi of Eq. 11; `backbone.*`); for the released ProOOD-SGN, SDB over
//! the refined features and the guidance, the x2 trilinear upsampling and the LayerNorm +
//! Linear header (`pts_bbox_head.{sdb,ssc_header}.*`).
//!
//! The inputs are read in place; the logits (and, for EchoOOD, the features) are copied once
//! into the loan. They are the largest messages of the pipeline (at 256x256x32: logits 168 MB;
//! the project's upsampled features 134 MB for `tiny`). The released network sends SDB's
//! output at the half grid (64 x 128 x 128 x 16, 67 MB) instead of the 537 MB upsampled
//! features: the score stage upsamples it where it is consumed. Features are sent only when a
//! score needs them. The tail logits are a training output and are not sent.
//!
//! In: `features` f32 [C, x, y, z], `tail_indices` i64 [n], the released network's
//! `guidance` f32 [8, x, y, z], `label_hits` u8 [X, Y, Z] (a head that takes them, or
//! `[score] depth_conflict` > 0), `seen`?, `gt`?
//! Out: `logits` f32 [K, X, Y, Z]; for EchoOOD the project's `features` f32 [C, X, Y, Z] or
//! the released `head_features` f32 [64, x, y, z]; `label_hits` (`depth_conflict` > 0),
//! `seen`?, `gt`? (the last three carried on by the runtime).

use proood_config::edges::{FEATURES, GUIDANCE, HEAD_FEATURES, LABEL_HITS, LOGITS, TAIL_INDICES};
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
    send_features: bool,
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
        let out = cfg.edge_out(StageName::Backbone).map_err(fatal)?;
        let (network, send_features) = match AnyCheckpoint::read(&cfg.checkpoint).map_err(fatal)? {
            AnyCheckpoint::Proood(c) => (
                Network::Proood(c.load_backbone(device).map_err(fatal)?),
                out.has(FEATURES),
            ),
            AnyCheckpoint::Released(c) => (
                Network::Released(
                    c.build(device, prefixes::BACKBONE, ReleasedBackbone::new)
                        .map_err(fatal)?
                        .at_precision(cfg.stage(StageName::Backbone).precision),
                ),
                out.has(HEAD_FEATURES),
            ),
        };
        Ok(BackboneStage {
            network,
            send_features,
        })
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
        let (logits, sent, name) = match &self.network {
            Network::Proood(backbone) => {
                let tail = wrap(input, TAIL_INDICES)?;
                let hits = if backbone.takes_depth_hits() {
                    Some(wrap(input, LABEL_HITS)?)
                } else {
                    None
                };
                // As ProoodModel::forward: inference mode, running batch-norm statistics.
                let y =
                    tch::no_grad(|| backbone.forward_t(&features, &tail, hits.as_deref(), false))
                        .map_err(failed)?;
                (y.logits, y.features, FEATURES)
            }
            Network::Released(backbone) => {
                let guidance = wrap(input, GUIDANCE)?;
                let y = backbone.forward(&features, &guidance).map_err(failed)?;
                (y.logits, y.features, HEAD_FEATURES)
            }
        };
        let mut out = Outgoing::new().tensor(LOGITS, logits)?;
        if self.send_features {
            out = out.tensor(name, sent)?;
        }
        Ok(out)
    }
}
