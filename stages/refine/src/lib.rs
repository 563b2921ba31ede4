//! Stage `refine`: the model's refine part (paper Sec. 3.4: auxiliary occupancy g, PGSI
//! Eqs. 3-5, PGTM Eqs. 6-10) with the stored EMA prototypes, loaded alone from the
//! checkpoint (`refine.*`, `prototypes.*`).
//!
//! F_coarse and V are read in place from the message; F' and I_tail are copied once into
//! the loan. `label_hits`, `seen` and `gt` are passed through.
//!
//! In: `coarse` f32 [C, x, y, z], `visible` bool [x, y, z], `label_hits`?, `seen`?, `gt`?
//! Out: `features` f32 [C, x, y, z], `tail_indices` i64 [n], `label_hits`? (passed through
//! for the backbone), `seen`? (for the score stage), `gt`?

use proood_model::{LiftOutput, LoadedPart, RefineWithPrototypes};
use proood_pipeline::schema::{COARSE, FEATURES, GT, LABEL_COLOUR, LABEL_HITS, SEEN, TAIL_INDICES, VISIBLE};
use proood_pipeline::support::{checkpoint, device, fatal, frame};
use proood_pipeline::tensors::{Outgoing, wrap};
use proood_pipeline::{ResolvedPipeline, StageName};
use proood_runtime::message::{FrameMeta, MessageView, MessageWriter};
use proood_runtime::{OutputPlan, Plan, Stage, StageError};

/// The refine stage.
pub struct RefineStage {
    refine: LoadedPart<RefineWithPrototypes>,
    pending: Option<Outgoing>,
}

impl RefineStage {
    /// Loads the refine part and the prototypes of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<RefineStage, StageError> {
        let refine = checkpoint(cfg)?.load_refine(device(cfg, StageName::Refine)?).map_err(fatal)?;
        Ok(RefineStage { refine, pending: None })
    }
}

impl Stage for RefineStage {
    fn name(&self) -> &str {
        "refine"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| fatal("refine needs an input edge"))?;
        let lifted = LiftOutput { coarse: wrap(input, COARSE)?.handle(), visible: wrap(input, VISIBLE)?.handle(), label_hits: None, label_colour: None };
        let refined = self.refine.forward(&lifted).map_err(frame)?;
        // F' may be a view of F_coarse (modules off, prototypes not mature): `write` copies
        // it while the input message is still held, and nothing is kept after that.
        let out = Outgoing::new().tensor(FEATURES, refined.features)?.tensor(TAIL_INDICES, refined.tail_indices)?.pass(input, LABEL_HITS).pass(input, LABEL_COLOUR).pass(input, SEEN).pass(input, GT);
        let layout = out.layout()?;
        self.pending = Some(out);
        Ok(Plan::Send(OutputPlan { meta: FrameMeta::frame(input.sequence(), input.frame()), layout }))
    }

    fn write(&mut self, input: Option<&MessageView<'_>>, out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        self.pending.take().ok_or_else(|| fatal("write without a planned frame"))?.write(input, out)
    }
}
