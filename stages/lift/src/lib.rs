//! Stage `lift`: the model's lift part (paper Sec. 3.2: 2D encoder, FLoSP view
//! transformation, depth-guided proposal), loaded alone from the checkpoint (`lift.*`).
//!
//! The image, depth map and projection are read in place from the message (`from_blob`, no
//! copy); F_coarse and V are computed by libtorch and copied once into the loan (the
//! model's layers allocate their outputs). `gt` is passed through (one copy).
//!
//! In: `image` u8 [3, H, W], `depth` f32 [H, W], `image_from_velo` f64 [3, 4], `gt`?
//! Out: `coarse` f32 [C, x, y, z], `visible` bool [x, y, z], `label_hits` u8 [X, Y, Z] (points
//! per voxel, a head that takes them or `[score] depth_conflict` > 0), `seen` bool [X, Y, Z]
//! (the frame's seen space, with `[score] unseen = "floor"`), `gt`?

use proood_model::{FrameInputs, ImageFromVelo, LoadedPart, Lift, Unseen};
use proood_pipeline::schema::{COARSE, DEPTH, GT, IMAGE, IMAGE_FROM_VELO, LABEL_COLOUR, LABEL_HITS, SEEN, VISIBLE};
use proood_pipeline::support::{checkpoint, device, fatal, frame};
use proood_pipeline::tensors::{Outgoing, wrap};
use proood_pipeline::{ResolvedPipeline, StageName};
use proood_runtime::message::{FrameMeta, MessageView, MessageWriter};
use proood_runtime::{OutputPlan, Plan, Stage, StageError};

/// The lift stage.
pub struct LiftStage {
    lift: LoadedPart<Lift>,
    /// With `[score] unseen = "floor"`: the depth margin of the seen space it sends.
    seen_margin: Option<f64>,
    /// With `[score] depth_conflict` > 0: send the label-grid depth hits even when the SSC
    /// head does not take them.
    hits_for_score: bool,
    pending: Option<Outgoing>,
}

impl LiftStage {
    /// Loads the lift part of the run's checkpoint.
    pub fn new(cfg: &ResolvedPipeline) -> Result<LiftStage, StageError> {
        let lift = checkpoint(cfg)?.load_lift(device(cfg, StageName::Lift)?).map_err(fatal)?;
        let seen_margin = (cfg.unseen == Unseen::Floor.name()).then_some(cfg.unseen_margin);
        Ok(LiftStage { lift, seen_margin, hits_for_score: cfg.depth_conflict > 0, pending: None })
    }
}

impl Stage for LiftStage {
    fn name(&self) -> &str {
        "lift"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| fatal("lift needs an input edge"))?;
        let image = wrap(input, IMAGE)?;
        let depth = wrap(input, DEPTH)?;
        let p: &[f64] = input.require_as(IMAGE_FROM_VELO)?;
        if p.len() != 12 {
            return Err(frame(format!("image_from_velo has {} values, expected 3 x 4", p.len())));
        }
        let rows = [[p[0], p[1], p[2], p[3]], [p[4], p[5], p[6], p[7]], [p[8], p[9], p[10], p[11]]];
        let inputs = FrameInputs { image: image.handle(), depth: depth.handle(), image_from_velo: ImageFromVelo(rows) };
        let lifted = self.lift.forward(&inputs).map_err(frame)?;
        let mut out = Outgoing::new().tensor(COARSE, lifted.coarse)?.tensor(VISIBLE, lifted.visible)?;
        match lifted.label_hits {
            Some(hits) => out = out.tensor(LABEL_HITS, hits)?,
            None if self.hits_for_score => out = out.tensor(LABEL_HITS, self.lift.label_hit_counts(&inputs).map_err(frame)?)?,
            None => {}
        }
        if let Some(colour) = lifted.label_colour {
            out = out.tensor(LABEL_COLOUR, colour)?;
        }
        if let Some(margin) = self.seen_margin {
            out = out.tensor(SEEN, self.lift.seen_space(&inputs, margin).map_err(frame)?)?;
        }
        let out = out.pass(input, GT);
        let layout = out.layout()?;
        self.pending = Some(out);
        Ok(Plan::Send(OutputPlan { meta: FrameMeta::frame(input.sequence(), input.frame()), layout }))
    }

    fn write(&mut self, input: Option<&MessageView<'_>>, out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        self.pending.take().ok_or_else(|| fatal("write without a planned frame"))?.write(input, out)
    }
}
