//! Stage `lift`: the model's lift part (paper Sec. 3.2: 2D encoder, FLoSP view
//! transformation, depth-guided proposal), loaded alone from the checkpoint (`lift.*`).
//!
//! The image, depth map and projection are read in place from the message (`from_blob`, no
//! copy); F_coarse and V are computed by libtorch and copied once into the loan (the
//! model's layers allocate their outputs). `gt` is carried on by the runtime.
//!
//! In: `image` u8 [3, H, W], `depth` f32 [H, W], `image_from_velo` f64 [3, 4], `gt`?
//! Out: `coarse` f32 [C, x, y, z], `visible` bool [x, y, z], `label_hits` u8 [X, Y, Z] (points
//! per voxel; a head that takes them, or `[score] depth_conflict` > 0), `seen` bool [X, Y, Z]
//! (the frame's seen space, with `[score] unseen = "floor"`), `gt`?

use proood_config::edges::{COARSE, DEPTH, IMAGE, IMAGE_FROM_VELO, LABEL_HITS, SEEN, VISIBLE};
use proood_config::{ResolvedPipeline, StageName};
use proood_model::{Checkpoint, FrameInputs, ImageFromVelo, LoadedPart, Lift};
use proood_runtime::message::MessageView;
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};

/// The lift stage.
pub struct LiftStage {
    lift: LoadedPart<Lift>,
    /// Send the label-grid depth hits (the output edge has them).
    send_hits: bool,
    /// With `[score] unseen = "floor"`: the depth margin of the seen space it sends.
    seen_margin: Option<f64>,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

impl LiftStage {
    /// Loads the lift part of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<LiftStage, StageError> {
        let lift = Checkpoint::read(&cfg.checkpoint).map_err(fatal)?.load_lift(cfg.device(StageName::Lift).map_err(fatal)?).map_err(fatal)?;
        let out = cfg.edge_out(StageName::Lift).map_err(fatal)?;
        let seen_margin = out.has(SEEN).then_some(cfg.score.unseen_margin);
        Ok(LiftStage { lift, send_hits: out.has(LABEL_HITS), seen_margin })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<LiftStage>, StageError> {
        Ok(ProcessStage::new(LiftStage::new(cfg)?, cfg.edge_out(StageName::Lift).map_err(fatal)?.contract()))
    }
}

impl Process for LiftStage {
    fn name(&self) -> &str {
        "lift"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let image = wrap(input, IMAGE)?;
        let depth = wrap(input, DEPTH)?;
        let p: &[f64] = input.require_as(IMAGE_FROM_VELO)?;
        if p.len() != 12 {
            return Err(failed(format!("image_from_velo has {} values, expected 3 x 4", p.len())));
        }
        let rows = [[p[0], p[1], p[2], p[3]], [p[4], p[5], p[6], p[7]], [p[8], p[9], p[10], p[11]]];
        let inputs = FrameInputs { image: image.handle(), depth: depth.handle(), image_from_velo: ImageFromVelo(rows) };
        let lifted = self.lift.forward(&inputs).map_err(failed)?;
        let mut out = Outgoing::new().tensor(COARSE, lifted.coarse)?.tensor(VISIBLE, lifted.visible)?;
        if self.send_hits {
            let hits = match lifted.label_hits {
                Some(h) => h,
                None => self.lift.label_hit_counts(&inputs).map_err(failed)?,
            };
            out = out.tensor(LABEL_HITS, hits)?;
        }
        if let Some(margin) = self.seen_margin {
            out = out.tensor(SEEN, self.lift.seen_space(&inputs, margin).map_err(failed)?)?;
        }
        Ok(out)
    }
}
