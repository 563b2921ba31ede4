//! Stage `lift`: the model's lift part, loaded alone from the checkpoint. For the project's
//! network (paper Sec. 3.2: 2D encoder, FLoSP view transformation, depth-guided proposal;
//! tensors `lift.*`); for the released ProOOD-SGN, its image branch, view transform and
//! depth branch (`img_backbone.*`, `img_neck.*`, `pts_bbox_head.{bottleneck,pts_header}.*`).
//!
//! The image, depth map and camera are read in place from the message (`from_blob`, no
//! copy); the outputs are computed by libtorch and copied once into the loan (the model's
//! layers allocate their outputs). `gt` is carried on by the runtime.
//!
//! In: `image` u8 [3, H, W], `depth` f32 [H, W] (the released network: or `points` f32 [N, 3],
//! the released point file's), `image_from_velo` f64 [3, 4], `calib` f64 [3, 3, 4] (P0, P2,
//! Tr), `gt`?
//! Out: `coarse` f32 [C, x, y, z]; the project's network `visible` bool [x, y, z], the
//! released network `occupancy` f32 [x, y, z] and `guidance` f32 [8, x, y, z]; `label_hits`
//! u8 [X, Y, Z] (points per voxel; a head that takes them, or `[score] depth_conflict` > 0),
//! `seen` bool [X, Y, Z] (the frame's seen space, with `[score] unseen = "floor"`), `gt`?

use proood_config::edges::{
    CALIB, COARSE, DEPTH, GUIDANCE, IMAGE, IMAGE_FROM_VELO, LABEL_HITS, OCCUPANCY, POINTS, SEEN,
    VISIBLE,
};
use proood_config::{ResolvedPipeline, StageName};
use proood_model::released::checkpoint::prefixes;
use proood_model::released::{Calibration, LiftInputs, LoadedReleased, ReleasedLift};
use proood_model::{AnyCheckpoint, DepthRules, FrameInputs, ImageFromVelo, Lift, LoadedPart};
use proood_runtime::message::MessageView;
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};

/// The lift part of either network.
enum Network {
    Proood(LoadedPart<Lift>),
    Released {
        lift: LoadedReleased<ReleasedLift>,
        rules: DepthRules,
    },
}

/// The lift stage.
pub struct LiftStage {
    network: Network,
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
        let device = cfg.device(StageName::Lift).map_err(fatal)?;
        let network = match AnyCheckpoint::read(&cfg.checkpoint).map_err(fatal)? {
            AnyCheckpoint::Proood(c) => Network::Proood(c.load_lift(device).map_err(fatal)?),
            AnyCheckpoint::Released(c) => {
                let r = c.config();
                let rules = DepthRules::new(r.label_grid, r.voxel_size, r.grid_origin(), device);
                Network::Released {
                    lift: c
                        .build(device, prefixes::LIFT, ReleasedLift::new)
                        .map_err(fatal)?
                        .at_precision(cfg.stage(StageName::Lift).precision),
                    rules,
                }
            }
        };
        let out = cfg.edge_out(StageName::Lift).map_err(fatal)?;
        let seen_margin = out.has(SEEN).then_some(cfg.score.unseen_margin);
        Ok(LiftStage {
            network,
            send_hits: out.has(LABEL_HITS),
            seen_margin,
        })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<LiftStage>, StageError> {
        Ok(ProcessStage::new(
            LiftStage::new(cfg)?,
            cfg.edge_out(StageName::Lift).map_err(fatal)?.contract(),
        ))
    }
}

/// A 3 x 4 matrix from 12 row-major values.
fn rows(p: &[f64]) -> [[f64; 4]; 3] {
    [
        [p[0], p[1], p[2], p[3]],
        [p[4], p[5], p[6], p[7]],
        [p[8], p[9], p[10], p[11]],
    ]
}

/// `image_from_velo` of the message.
fn projection(input: &MessageView<'_>) -> Result<ImageFromVelo, StageError> {
    let p: &[f64] = input.require_as(IMAGE_FROM_VELO)?;
    if p.len() != 12 {
        return Err(failed(format!(
            "image_from_velo has {} values, expected 3 x 4",
            p.len()
        )));
    }
    Ok(ImageFromVelo(rows(p)))
}

/// `calib` of the message: P0, P2, Tr.
fn calibration(input: &MessageView<'_>) -> Result<Calibration, StageError> {
    let c: &[f64] = input.require_as(CALIB)?;
    if c.len() != 36 {
        return Err(failed(format!(
            "calib has {} values, expected 3 x 3 x 4 (P0, P2, Tr)",
            c.len()
        )));
    }
    Ok(Calibration {
        p0: rows(&c[..12]),
        p2: rows(&c[12..24]),
        tr: rows(&c[24..]),
    })
}

impl Process for LiftStage {
    fn name(&self) -> &str {
        "lift"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let image = wrap(input, IMAGE)?;
        let proj = projection(input)?;
        match &self.network {
            Network::Proood(lift) => {
                let depth = wrap(input, DEPTH)?;
                let inputs = FrameInputs {
                    image: image.handle(),
                    depth: depth.handle(),
                    image_from_velo: proj,
                };
                let lifted = lift.forward(&inputs).map_err(failed)?;
                let mut out = Outgoing::new()
                    .tensor(COARSE, lifted.coarse)?
                    .tensor(VISIBLE, lifted.visible)?;
                if self.send_hits {
                    let hits = match lifted.label_hits {
                        Some(h) => h,
                        None => lift.label_hit_counts(&inputs).map_err(failed)?,
                    };
                    out = out.tensor(LABEL_HITS, hits)?;
                }
                if let Some(margin) = self.seen_margin {
                    out = out.tensor(SEEN, lift.seen_space(&inputs, margin).map_err(failed)?)?;
                }
                Ok(out)
            }
            Network::Released { lift, rules } => {
                let image = image.handle();
                // The depth map, or the released point file's points (`source = "points"`).
                let (depth, points) = if input.tensor(POINTS).is_some() {
                    (None, Some(wrap(input, POINTS)?.handle()))
                } else {
                    (Some(wrap(input, DEPTH)?.handle()), None)
                };
                let inputs = LiftInputs {
                    image: &image,
                    depth: depth.as_ref(),
                    points: points.as_ref(),
                    calib: calibration(input)?,
                };
                let no_depth = || failed("the frame has neither a depth map nor points");
                let lifted = lift.forward(&inputs).map_err(failed)?;
                let mut out = Outgoing::new()
                    .tensor(COARSE, lifted.features)?
                    .tensor(OCCUPANCY, lifted.occupancy)?
                    .tensor(GUIDANCE, lifted.guidance)?;
                if self.send_hits {
                    let hits = match (&depth, &points) {
                        (Some(d), _) => rules.hits(d, &proj),
                        (None, Some(p)) => rules.hits_of_points(p),
                        (None, None) => return Err(no_depth()),
                    };
                    out = out.tensor(LABEL_HITS, hits.map_err(failed)?)?;
                }
                if let Some(margin) = self.seen_margin {
                    let depth = depth
                        .as_ref()
                        .ok_or_else(|| failed("the seen space needs a depth map"))?;
                    out = out.tensor(SEEN, rules.seen(depth, &proj, margin).map_err(failed)?)?;
                }
                Ok(out)
            }
        }
    }
}
