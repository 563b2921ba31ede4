//! Stage `refine`: the model's refine part (paper Sec. 3.4: auxiliary occupancy g, PGSI
//! Eqs. 3-5, PGTM Eqs. 6-10) with the stored EMA prototypes, loaded alone from the
//! checkpoint (`refine.*`, `prototypes.*`).
//!
//! F_coarse and V are read in place from the message; F' and I_tail are copied once into
//! the loan. `label_hits`, `seen` and `gt` are carried on by the runtime.
//!
//! In: `coarse` f32 [C, x, y, z], `visible` bool [x, y, z], `label_hits`?, `seen`?, `gt`?
//! Out: `features` f32 [C, x, y, z], `tail_indices` i64 [n], `label_hits`?, `seen`?, `gt`?

use proood_config::edges::{COARSE, FEATURES, TAIL_INDICES, VISIBLE};
use proood_config::{ResolvedPipeline, StageName};
use proood_model::{Checkpoint, LiftOutput, LoadedPart, RefineWithPrototypes};
use proood_runtime::message::MessageView;
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};

/// The refine stage.
pub struct RefineStage {
    refine: LoadedPart<RefineWithPrototypes>,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

impl RefineStage {
    /// Loads the refine part and the prototypes of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<RefineStage, StageError> {
        let refine = Checkpoint::read(&cfg.checkpoint).map_err(fatal)?.load_refine(cfg.device(StageName::Refine).map_err(fatal)?).map_err(fatal)?;
        Ok(RefineStage { refine })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<RefineStage>, StageError> {
        Ok(ProcessStage::new(RefineStage::new(cfg)?, cfg.edge_out(StageName::Refine).map_err(fatal)?.contract()))
    }
}

impl Process for RefineStage {
    fn name(&self) -> &str {
        "refine"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let lifted = LiftOutput { coarse: wrap(input, COARSE)?.handle(), visible: wrap(input, VISIBLE)?.handle(), label_hits: None };
        let refined = self.refine.forward(&lifted).map_err(|e| StageError::Frame(e.to_string()))?;
        // F' may be a view of F_coarse (modules off, prototypes not mature): the runtime copies
        // it into the output while the input message is still held.
        Outgoing::new().tensor(FEATURES, refined.features)?.tensor(TAIL_INDICES, refined.tail_indices)
    }
}
