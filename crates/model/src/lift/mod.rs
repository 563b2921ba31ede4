//! The `lift` part (checkpoint prefix `lift`): image, depth and projection -> F_coarse and the
//! visible set V. Paper Sec. 3.2 (2D encoder, view transformation, depth-guided proposal).
//!
//! Runnable alone: build it on `&vs.root() / "lift"` and load only the `lift` tensors.

pub(crate) mod config;
mod encoder;
mod flosp;
pub(crate) mod proposal;

use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::config::ModelConfig;
use crate::depth_rules::DepthRules;
use crate::error::{Result, input_error, shape_error};
use crate::geometry::voxel_centres;
use crate::interfaces::{FrameInputs, LiftOutput};
use crate::seen::SeenGrid;

use encoder::ImageEncoder;
use flosp::Flosp;
use proposal::{GridGeometry, PointFilter, Proposal};

/// What the depth map's points hit (see [`LiftOutput`]).
struct DepthHits {
    visible: Tensor,
    label_hits: Option<Tensor>,
}

/// Smallest accepted image side (pixels).
pub const MIN_IMAGE_SIDE: i64 = 8;

/// The lift part: encoder, FLoSP, depth-guided proposal.
#[derive(Debug)]
pub struct Lift {
    encoder: ImageEncoder,
    flosp: Flosp,
    proposal: Proposal,
    geometry: GridGeometry,
    /// The label grid's geometry when the SSC head takes the depth hits there.
    label_geometry: Option<GridGeometry>,
    /// The product's rules over the label grid (hits, seen space), with this model's filter.
    rules: DepthRules,
    filter: PointFilter,
    device: Device,
}

impl Lift {
    /// Builds the part on `p` (use `&vs.root() / "lift"`).
    pub fn new(p: &nn::Path, cfg: &ModelConfig) -> Result<Lift> {
        cfg.validate()?;
        let device = p.device();
        let geometry = GridGeometry {
            dims: cfg.feature_grid,
            voxel: cfg.feature_voxel_size(),
            origin: cfg.grid_origin,
        };
        let centres = voxel_centres(cfg.feature_grid, geometry.voxel, cfg.grid_origin, device);
        Ok(Lift {
            encoder: ImageEncoder::new(&(p / "encoder"), &cfg.encoder),
            flosp: Flosp::new(&centres, cfg.feature_grid, cfg.encoder_stride(), device),
            proposal: Proposal::new(
                &(p / "proposal"),
                cfg.encoder.out_channels,
                cfg.feat_channels,
                cfg.lift.proposal_kernel,
                cfg.lift.image_features,
            ),
            geometry,
            label_geometry: cfg.backbone.head_depth_hits.then_some(GridGeometry {
                dims: cfg.label_grid,
                voxel: [cfg.voxel_size; 3],
                origin: cfg.grid_origin,
            }),
            rules: DepthRules::with_filter(
                SeenGrid {
                    dims: cfg.label_grid,
                    voxel: cfg.voxel_size,
                    origin: cfg.grid_origin,
                },
                PointFilter {
                    min_x: cfg.lift.min_x,
                    max_height: cfg.lift.max_height,
                },
                device,
            ),
            filter: PointFilter {
                min_x: cfg.lift.min_x,
                max_height: cfg.lift.max_height,
            },
            device,
        })
    }

    /// Checks the inputs and brings them to the model's device and float32.
    fn prepare(&self, inputs: &FrameInputs) -> Result<(Tensor, Tensor)> {
        let depth = self.prepare_depth(inputs)?;
        let image = inputs.image.to_device(self.device).to_kind(Kind::Float);
        let image = if inputs.image.kind() == Kind::Uint8 {
            image / 255.0
        } else {
            image
        };
        Ok((image, depth))
    }

    /// Checks every input (as [`Lift::prepare`]) and brings only the depth map to the
    /// model's device and float32: what the depth-only outputs (V, the seen space) need.
    fn prepare_depth(&self, inputs: &FrameInputs) -> Result<Tensor> {
        let s = inputs.image.size();
        if s.len() != 3 || s[0] != 3 {
            return Err(shape_error("image", "[3, H, W]", s));
        }
        if s[1] < MIN_IMAGE_SIDE || s[2] < MIN_IMAGE_SIDE {
            return Err(input_error(
                "image",
                format!(
                    "image {}x{} is smaller than {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}",
                    s[2], s[1]
                ),
            ));
        }
        let d = inputs.depth.size();
        if d != [s[1], s[2]] {
            return Err(shape_error(
                "depth",
                format!("[{}, {}] (the image's H, W)", s[1], s[2]),
                d,
            ));
        }
        inputs.image_from_velo.validate()?;
        match inputs.image.kind() {
            Kind::Uint8 | Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16 => {}
            k => {
                return Err(input_error(
                    "image",
                    format!("dtype {k:?} unsupported; pass float32 in [0, 1] or uint8"),
                ));
            }
        }
        match inputs.depth.kind() {
            Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16 => {
                Ok(inputs.depth.to_device(self.device).to_kind(Kind::Float))
            }
            k => Err(input_error(
                "depth",
                format!("dtype {k:?} unsupported; pass float32 metres"),
            )),
        }
    }

    /// The visible set V of a depth map (bool [x, y, z]); also used by tests and tools.
    pub fn visible_set(&self, inputs: &FrameInputs) -> Result<Tensor> {
        let depth = self.prepare_depth(inputs)?;
        Ok(self.visible_from_depth(&depth, inputs).visible)
    }

    /// The frame's seen space at the label grid (bool [X, Y, Z], [`crate::seen`]): what
    /// `ScoreOptions::unseen = Floor` keeps. Not a part of the network.
    pub fn seen_space(&self, inputs: &FrameInputs, margin: f64) -> Result<Tensor> {
        let depth = self.prepare_depth(inputs)?;
        self.rules.seen(&depth, &inputs.image_from_velo, margin)
    }

    /// The depth map's points per label voxel (uint8 [X, Y, Z], saturated at 255), whether or
    /// not the SSC head takes them: what the score's depth-conflict rule reads
    /// ([`crate::score::DepthConflict`]). Not a part of the network.
    pub fn label_hit_counts(&self, inputs: &FrameInputs) -> Result<Tensor> {
        let depth = self.prepare_depth(inputs)?;
        self.rules.hits(&depth, &inputs.image_from_velo)
    }

    /// V at the feature grid and, when the head takes them, the hits at the label grid (points
    /// per voxel, uint8).
    fn visible_from_depth(&self, depth: &Tensor, inputs: &FrameInputs) -> DepthHits {
        // validate() has checked invertibility, so the inverse exists here.
        match inputs.image_from_velo.velo_from_pixel_depth() {
            Some((inv, p4)) => {
                let pts = proposal::pseudo_lidar(depth, inv, p4, self.filter);
                DepthHits {
                    visible: proposal::visible_mask(&pts, self.geometry),
                    label_hits: self.label_geometry.map(|g| proposal::hit_counts(&pts, g)),
                }
            }
            None => DepthHits {
                visible: Tensor::zeros(self.geometry.dims, (Kind::Bool, self.device)),
                label_hits: self
                    .label_geometry
                    .map(|g| Tensor::zeros(g.dims, (Kind::Uint8, self.device))),
            },
        }
    }

    /// FLoSP's projection of every feature-grid voxel centre (C order): pixel (u, v) [N, 2]
    /// and whether it lies in an image of `image_hw` = [H, W] in front of the camera [N].
    pub fn voxel_pixels(
        &self,
        proj: &crate::geometry::ImageFromVelo,
        image_hw: [i64; 2],
    ) -> (Tensor, Tensor) {
        self.flosp.project(proj, image_hw)
    }

    /// Forward pass; `train` selects batch-norm batch statistics.
    pub fn forward_t(&self, inputs: &FrameInputs, train: bool) -> Result<LiftOutput> {
        let (image, depth) = self.prepare(inputs)?;
        let hw = [image.size()[1], image.size()[2]];
        let feat2d = self.encoder.forward(&image.unsqueeze(0), train);
        let f3d = self.flosp.forward(&feat2d, &inputs.image_from_velo, hw);
        let hits = self.visible_from_depth(&depth, inputs);
        let coarse = self.proposal.forward(&f3d, &hits.visible, train);
        Ok(LiftOutput {
            coarse,
            visible: hits.visible,
            label_hits: hits.label_hits,
        })
    }

    /// Inference forward pass (no gradients, running batch-norm statistics).
    pub fn forward(&self, inputs: &FrameInputs) -> Result<LiftOutput> {
        tch::no_grad(|| self.forward_t(inputs, false))
    }
}
