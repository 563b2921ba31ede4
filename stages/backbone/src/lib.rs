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
//! In: `features` f32 [C, x, y, z], `tail_indices` i64 [n], `label_hits` u8 [X, Y, Z] (points
//! per voxel, a head that takes them or `[score] depth_conflict` > 0), `seen`?, `gt`?
//! Out: `logits` f32 [K, X, Y, Z], `features` f32 [C, X, Y, Z] (EchoOOD only), `label_hits`
//! (`depth_conflict` > 0) and `seen`? (passed through for the score stage), `gt`?

use proood_model::{Backbone, LabelInputs, LoadedPart, ScoreMethod};
use proood_pipeline::schema::{FEATURES, GT, LABEL_COLOUR, LABEL_HITS, LOGITS, SEEN, TAIL_INDICES};
use proood_pipeline::support::{checkpoint, device, fatal, frame};
use proood_pipeline::tensors::{Outgoing, wrap};
use proood_pipeline::{ResolvedPipeline, StageName};
use proood_runtime::message::{FrameMeta, MessageView, MessageWriter};
use proood_runtime::{OutputPlan, Plan, Stage, StageError};

/// The backbone stage.
pub struct BackboneStage {
    backbone: LoadedPart<Backbone>,
    send_features: bool,
    /// With `[score] depth_conflict` > 0: pass the label-grid depth hits on to the score stage.
    pass_hits: bool,
    pending: Option<Outgoing>,
}

impl BackboneStage {
    /// Loads the backbone part of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<BackboneStage, StageError> {
        let backbone = checkpoint(cfg)?.load_backbone(device(cfg, StageName::Backbone)?).map_err(fatal)?;
        let send_features = cfg.methods.iter().any(|m| m.parse::<ScoreMethod>().is_ok_and(|m| m.needs_features()));
        Ok(BackboneStage { backbone, send_features, pass_hits: cfg.depth_conflict > 0, pending: None })
    }
}

impl Stage for BackboneStage {
    fn name(&self) -> &str {
        "backbone"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| fatal("backbone needs an input edge"))?;
        let features = wrap(input, FEATURES)?;
        let tail = wrap(input, TAIL_INDICES)?;
        let hits = if self.backbone.takes_depth_hits() { Some(wrap(input, LABEL_HITS)?) } else { None };
        let colour = if self.backbone.takes_hit_colour() { Some(wrap(input, LABEL_COLOUR)?) } else { None };
        let label = LabelInputs { hits: hits.as_deref(), colour: colour.as_deref() };
        // As ProoodModel::forward: inference mode, running batch-norm statistics.
        let y = tch::no_grad(|| self.backbone.forward_t(&features, &tail, label, false)).map_err(frame)?;
        let mut out = Outgoing::new().tensor(LOGITS, y.logits)?;
        if self.send_features {
            out = out.tensor(FEATURES, y.features)?;
        }
        if self.pass_hits {
            out = out.pass(input, LABEL_HITS);
        }
        let out = out.pass(input, SEEN).pass(input, GT);
        let layout = out.layout()?;
        self.pending = Some(out);
        Ok(Plan::Send(OutputPlan { meta: FrameMeta::frame(input.sequence(), input.frame()), layout }))
    }

    fn write(&mut self, input: Option<&MessageView<'_>>, out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        self.pending.take().ok_or_else(|| fatal("write without a planned frame"))?.write(input, out)
    }
}
