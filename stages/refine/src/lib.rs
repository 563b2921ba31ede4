//! Stage `refine`: the model's refine part, loaded alone from the checkpoint. For the
//! project's network (paper Sec. 3.4: auxiliary occupancy g, PGSI Eqs. 3-5, PGTM Eqs. 6-10)
//! with the stored EMA prototypes (`refine.*`, `prototypes.*`); for the released ProOOD-SGN,
//! SGB over the seeds, the prior MLP for the other voxels, PGSI and tail mining as released
//! (`pts_bbox_head.{sgb,mlp_prior,aux_occ_head,input_prototype_module,tail_voxel_selector,
//! output_prototype_module}.*`).
//!
//! The inputs are read in place from the message; F' and I_tail are copied once into the
//! loan. `guidance`, `label_hits`, `seen` and `gt` are carried on by the runtime.
//!
//! In: `coarse` f32 [C, x, y, z]; the project's network `visible` bool [x, y, z], the released
//! network `occupancy` f32 [x, y, z] and `guidance` f32 [8, x, y, z]; `label_hits`?, `seen`?,
//! `gt`?
//! Out: `features` f32 [C, x, y, z], `tail_indices` i64 [n], `guidance`?, `label_hits`?,
//! `seen`?, `gt`?

use proood_config::edges::{COARSE, FEATURES, GUIDANCE, OCCUPANCY, TAIL_INDICES, VISIBLE};
use proood_config::{ResolvedPipeline, StageName};
use proood_model::released::checkpoint::prefixes;
use proood_model::released::{LiftOut, LoadedReleased, ReleasedRefine};
use proood_model::{AnyCheckpoint, LiftOutput, LoadedPart, RefineWithPrototypes};
use proood_runtime::message::MessageView;
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};

/// The refine part of either network.
enum Network {
    Proood(LoadedPart<RefineWithPrototypes>),
    Released(LoadedReleased<ReleasedRefine>),
}

/// The refine stage.
pub struct RefineStage {
    network: Network,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

impl RefineStage {
    /// Loads the refine part (and the prototypes) of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<RefineStage, StageError> {
        let device = cfg.device(StageName::Refine).map_err(fatal)?;
        let network = match AnyCheckpoint::read(&cfg.checkpoint).map_err(fatal)? {
            AnyCheckpoint::Proood(c) => Network::Proood(c.load_refine(device).map_err(fatal)?),
            AnyCheckpoint::Released(c) => Network::Released(
                c.build(device, prefixes::REFINE, ReleasedRefine::new)
                    .map_err(fatal)?
                    .at_precision(cfg.stage(StageName::Refine).precision),
            ),
        };
        Ok(RefineStage { network })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<RefineStage>, StageError> {
        Ok(ProcessStage::new(
            RefineStage::new(cfg)?,
            cfg.edge_out(StageName::Refine).map_err(fatal)?.contract(),
        ))
    }
}

impl Process for RefineStage {
    fn name(&self) -> &str {
        "refine"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let (features, tail_indices) = match &self.network {
            Network::Proood(refine) => {
                let lifted = LiftOutput {
                    coarse: wrap(input, COARSE)?.handle(),
                    visible: wrap(input, VISIBLE)?.handle(),
                    label_hits: None,
                };
                let refined = refine.forward(&lifted).map_err(failed)?;
                (refined.features, refined.tail_indices)
            }
            Network::Released(refine) => {
                let lifted = LiftOut {
                    features: wrap(input, COARSE)?.handle(),
                    occupancy: wrap(input, OCCUPANCY)?.handle(),
                    guidance: wrap(input, GUIDANCE)?.handle(),
                };
                let refined = refine.forward(&lifted).map_err(failed)?;
                (refined.features, refined.tail_indices)
            }
        };
        // F' may be a view of the input (modules off, prototypes not mature): the runtime copies
        // it into the output while the input message is still held.
        Outgoing::new()
            .tensor(FEATURES, features)?
            .tensor(TAIL_INDICES, tail_indices)
    }
}
