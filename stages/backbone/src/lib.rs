//! Stage `backbone`: the model's backbone part (paper Sec. 3.2 "3D backbone": the 3D
//! network, the SSC head at the label grid and the tail head phi of Eq. 11), loaded alone
//! from the checkpoint (`backbone.*`).
//!
//! F' and I_tail are read in place; the logits (and, for EchoOOD, the upsampled features,
//! in libtorch's channels-last layout with their strides) are copied once into the loan.
//! They are the largest messages of the pipeline (tiny at 256x256x32: logits 168 MB,
//! features 134 MB); the upsampled features are sent only when a score needs them. The
//! tail logits are a training output and are not sent.
//!
//! In: `features` f32 [C, x, y, z], `tail_indices` i64 [n], `label_hits` u8 [X, Y, Z] (a head
//! that takes them, or `[score] depth_conflict` > 0), `seen`?, `gt`?
//! Out: `logits` f32 [K, X, Y, Z], `features` f32 [C, X, Y, Z] (EchoOOD), `label_hits`
//! (`depth_conflict` > 0), `seen`?, `gt`? (the last three carried on by the runtime).

use proood_config::edges::{FEATURES, LABEL_HITS, LOGITS, TAIL_INDICES};
use proood_config::{ResolvedPipeline, StageName};
use proood_model::{Backbone, Checkpoint, LoadedPart};
use proood_runtime::message::MessageView;
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};

/// The backbone stage.
pub struct BackboneStage {
    backbone: LoadedPart<Backbone>,
    send_features: bool,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

impl BackboneStage {
    /// Loads the backbone part of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<BackboneStage, StageError> {
        let backbone = Checkpoint::read(&cfg.checkpoint).map_err(fatal)?.load_backbone(cfg.device(StageName::Backbone).map_err(fatal)?).map_err(fatal)?;
        let send_features = cfg.edge_out(StageName::Backbone).map_err(fatal)?.has(FEATURES);
        Ok(BackboneStage { backbone, send_features })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<BackboneStage>, StageError> {
        Ok(ProcessStage::new(BackboneStage::new(cfg)?, cfg.edge_out(StageName::Backbone).map_err(fatal)?.contract()))
    }
}

impl Process for BackboneStage {
    fn name(&self) -> &str {
        "backbone"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let features = wrap(input, FEATURES)?;
        let tail = wrap(input, TAIL_INDICES)?;
        let hits = if self.backbone.takes_depth_hits() { Some(wrap(input, LABEL_HITS)?) } else { None };
        // As ProoodModel::forward: inference mode, running batch-norm statistics.
        let y = tch::no_grad(|| self.backbone.forward_t(&features, &tail, hits.as_deref(), false)).map_err(|e| StageError::Frame(e.to_string()))?;
        let mut out = Outgoing::new().tensor(LOGITS, y.logits)?;
        if self.send_features {
            out = out.tensor(FEATURES, y.features)?;
        }
        Ok(out)
    }
}
