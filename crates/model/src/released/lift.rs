//! The released network's lift part: image branch, view transform, bottleneck and depth
//! branch, in the released order and shapes (docs/released-sgn.md sec. 1, from "image" to
//! "3-D seg head"). It gives [`LiftOut`]: the lifted image features, the occupancy logit
//! whose positive voxels are the seeds, and the guidance feature.
//!
//! ```text
//! image u8 [3,H0,W0] -> normalise [3,H,W] -> ResNet-50 layer3 [1024,h,w] -> FPN [128,h,w]
//!   -> view transform (nearest gather) [128,x,y,z] -> bottleneck Conv3d  = features
//! depth [H0,W0] (or points) -> pseudo-LiDAR [N,3] -> voxelise on the point grid [V,3]
//!   -> point MLP, mean per voxel [V,16] -> sparse point stage -> soft occupancy [X,Y,Z]
//!   -> BEV U-Net [16,x,y] -> seg head -> occupancy logit [x,y,z], guidance [8,x,y,z]
//! ```
//!
//! Variables sit on the released keys (`img_backbone.*`, `img_neck.*`,
//! `pts_bbox_head.bottleneck`, `pts_bbox_head.pts_header.*`), so `VarStore::load` of an
//! imported checkpoint fills them (it ignores the file's other tensors). The sparse point
//! stage (`pts_bbox_head.pts_header.voxelize.soft_model.*`) is [`PointStage`];
//! [`ReleasedLift::trace`] can take its output from elsewhere instead (a reference dump).

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::camera::ReleasedCamera;
use super::config::{EMBED, ReleasedConfig};
use super::depth_branch::OccupancyHead;
use super::image::{ImageBranch, check_image, normalise_image};
use super::parts::{LiftInputs, LiftOut};
use super::point_stage::PointStage;
use super::points::{
    PointMlp, Voxelised, check_depth, check_points, point_features, pseudo_lidar, voxelise,
};
use super::view::{ViewIndex, lift_features, view_index};
use crate::error::{Result, input_error, shape_error};

/// Every intermediate of one lift forward, for comparisons against the reference
/// (`scripts/reference/released_sgn/run_reference.py` names in brackets). Tensors are
/// unbatched float32 unless stated; the index tensors live on the CPU, the rest on the
/// part's device.
#[derive(Debug)]
pub struct LiftTrace {
    /// The normalised, cropped image [3, H, W] (`image`), CPU.
    pub image: Tensor,
    /// ResNet-50 layer3 [1024, h, w] (`layer3`).
    pub layer3: Tensor,
    /// FPN output [128, h, w] (`img_feat`).
    pub image_features: Tensor,
    /// The view transform's index (`vt_pixel`, `vt_fov`, `vt_gather`).
    pub view: ViewIndex,
    /// View-transformed features [128, x, y, z] (`x3d_view`).
    pub lifted: Tensor,
    /// The pseudo-LiDAR points fed to the depth branch, [N, 3] (`points`), CPU.
    pub points: Tensor,
    /// The voxelisation (`pts_voxels` = `voxels.voxels`), CPU.
    pub voxels: Voxelised,
    /// Per-voxel mean of the point MLP [V, 16] (`pts_voxel_feats`).
    pub voxel_features: Tensor,
    /// The sparse stage's dense soft occupancy [X, Y, Z] (`pts_soft_occ`), computed or given.
    pub soft_occupancy: Tensor,
    /// BEV U-Net output [16, x, y], channels = half-grid z (`pts_bev_1_2`).
    pub bev: Tensor,
    /// The part's outputs (`x3d_bottleneck`, `occ_logit`, `occ_guidance`).
    pub out: LiftOut,
}

/// The released lift part (see the module docs).
#[derive(Debug)]
pub struct ReleasedLift {
    cfg: ReleasedConfig,
    image: ImageBranch,
    bottleneck: nn::Conv3D,
    point_mlp: PointMlp,
    point_stage: PointStage,
    occupancy: OccupancyHead,
    device: Device,
}

impl ReleasedLift {
    /// Builds the part's variables on `root` (the VarStore root: paths are the released
    /// keys).
    pub fn new(root: &nn::Path, cfg: &ReleasedConfig) -> Result<ReleasedLift> {
        cfg.validate()?;
        let head = root / "pts_bbox_head";
        let header = &head / "pts_header";
        Ok(ReleasedLift {
            cfg: cfg.clone(),
            image: ImageBranch::new(root),
            bottleneck: nn::conv3d(
                &head / "bottleneck",
                EMBED,
                EMBED,
                3,
                nn::ConvConfig {
                    padding: 1,
                    ..Default::default()
                },
            ),
            point_mlp: PointMlp::new(&(&header / "voxelize" / "PPmodel")),
            point_stage: PointStage::new(&(&header / "voxelize" / "soft_model"), cfg)?,
            occupancy: OccupancyHead::new(&header, cfg.label_grid[2]),
            device: root.device(),
        })
    }

    /// The configuration the part was built for.
    pub fn config(&self) -> &ReleasedConfig {
        &self.cfg
    }

    /// Inference (no grad, batch norm in eval mode): [`LiftOut`] with `features`
    /// [128, x, y, z], `occupancy` [x, y, z] (logit) and `guidance` [8, x, y, z] on the part's
    /// device, x, y, z the half grid.
    pub fn forward(&self, inputs: &LiftInputs<'_>) -> Result<LiftOut> {
        self.check_inputs(inputs, None)?;
        tch::no_grad(|| {
            let camera = ReleasedCamera::resolve(&inputs.calib, self.cfg.calibration);
            let image = normalise_image(inputs.image, self.cfg.image_crop)?;
            let features = {
                let (_, feat) = self.image.forward(&image.to_device(self.device));
                let view = view_index(&self.cfg, &camera, [feat.size()[1], feat.size()[2]])?;
                let lifted = lift_features(&feat, &view, self.cfg.feature_grid())?;
                self.bottleneck_forward(&lifted)
            };
            let points = self.input_points(inputs, &camera)?;
            let voxels = voxelise(&self.cfg, &points)?;
            let voxel_features = self.voxel_features(&voxels);
            let soft = self.point_stage(&voxels.voxels, &voxel_features)?;
            let (_, occupancy, guidance) = self.occupancy_from_soft(&soft)?;
            Ok(LiftOut {
                features,
                occupancy,
                guidance,
            }
            .to_float())
        })
    }

    /// The kind the part computes in: float32, or bfloat16 once its var store is cast
    /// ([`super::LoadedReleased::at_precision`]); its outputs are float32 either way.
    pub fn kind(&self) -> Kind {
        self.image.kind()
    }

    /// The forward with every intermediate kept. `soft_occupancy`, when given ([X, Y, Z]
    /// float32 at the point grid), replaces the sparse point stage's output (to test the
    /// rest of the branch against a reference, or to run it before the sparse stage exists);
    /// without it the sparse stage runs.
    pub fn trace(
        &self,
        inputs: &LiftInputs<'_>,
        soft_occupancy: Option<&Tensor>,
    ) -> Result<LiftTrace> {
        self.check_inputs(inputs, soft_occupancy)?;
        tch::no_grad(|| {
            let camera = ReleasedCamera::resolve(&inputs.calib, self.cfg.calibration);
            let image = normalise_image(inputs.image, self.cfg.image_crop)?;
            let (layer3, image_features) = self.image.forward(&image.to_device(self.device));
            let view = view_index(
                &self.cfg,
                &camera,
                [image_features.size()[1], image_features.size()[2]],
            )?;
            let lifted = lift_features(&image_features, &view, self.cfg.feature_grid())?;
            let features = self.bottleneck_forward(&lifted);
            let points = self.input_points(inputs, &camera)?;
            let voxels = voxelise(&self.cfg, &points)?;
            let voxel_features = self.voxel_features(&voxels);
            let soft = match soft_occupancy {
                Some(s) => s.to_device(self.device).to_kind(self.kind()),
                None => self.point_stage(&voxels.voxels, &voxel_features)?,
            };
            let (bev, occupancy, guidance) = self.occupancy_from_soft(&soft)?;
            Ok(LiftTrace {
                image,
                layer3,
                image_features,
                view,
                lifted,
                points,
                voxels,
                voxel_features,
                soft_occupancy: soft,
                bev,
                out: LiftOut {
                    features,
                    occupancy,
                    guidance,
                }
                .to_float(),
            })
        })
    }

    /// The sparse point stage (two sparse blocks and an SGFE on the point grid, sigmoid),
    /// scattered to the dense grid: `voxel_coords` int64 [V, 3] (x, y, z), sorted and unique,
    /// `voxel_feats` float32 [V, 16] on the part's device -> soft occupancy [X, Y, Z]
    /// ([`PointStage::forward`]).
    pub fn point_stage(&self, voxel_coords: &Tensor, voxel_feats: &Tensor) -> Result<Tensor> {
        self.point_stage.forward(voxel_coords, voxel_feats)
    }

    /// Every input check, before any work.
    fn check_inputs(&self, inputs: &LiftInputs<'_>, soft_occupancy: Option<&Tensor>) -> Result<()> {
        check_image(inputs.image, self.cfg.image_crop)?;
        match (inputs.depth, inputs.points) {
            (Some(depth), None) => check_depth(depth)?,
            (None, Some(points)) => check_points(points)?,
            (Some(_), Some(_)) => {
                return Err(input_error(
                    "depth / points",
                    "give either a depth map or pseudo-LiDAR points, not both",
                ));
            }
            (None, None) => {
                return Err(input_error(
                    "depth / points",
                    "the depth branch needs a depth map or pseudo-LiDAR points",
                ));
            }
        }
        if let Some(soft) = soft_occupancy {
            let grid = self.cfg.label_grid;
            if soft.size() != grid {
                return Err(shape_error(
                    "soft occupancy",
                    format!("{grid:?} (the point grid)"),
                    soft.size(),
                ));
            }
        }
        Ok(())
    }

    fn bottleneck_forward(&self, lifted: &Tensor) -> Tensor {
        self.bottleneck.forward(&lifted.unsqueeze(0)).squeeze_dim(0)
    }

    /// The depth branch's points: back-projected from the depth map, or the given points.
    fn input_points(&self, inputs: &LiftInputs<'_>, camera: &ReleasedCamera) -> Result<Tensor> {
        match (inputs.depth, inputs.points) {
            (Some(depth), None) => pseudo_lidar(depth, camera),
            (None, Some(points)) => {
                check_points(points)?;
                Ok(points
                    .to_device(Device::Cpu)
                    .narrow(1, 0, 3)
                    .to_kind(Kind::Float)
                    .contiguous())
            }
            _ => Err(input_error(
                "depth / points",
                "give exactly one of a depth map and pseudo-LiDAR points",
            )),
        }
    }

    /// Per-voxel mean of the point MLP, [V, 16] on the part's device.
    fn voxel_features(&self, voxels: &Voxelised) -> Tensor {
        let features = point_features(&self.cfg, voxels);
        self.point_mlp.forward(
            &features,
            &voxels.inverse,
            voxels.voxels.size()[0],
            self.device,
        )
    }

    /// BEV U-Net and seg head on the dense soft occupancy [X, Y, Z]: (bev [16, x, y],
    /// occupancy logit [x, y, z], guidance [8, x, y, z]).
    fn occupancy_from_soft(&self, soft: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let grid = self.cfg.label_grid;
        if soft.size() != grid {
            return Err(shape_error(
                "soft occupancy",
                format!("{grid:?} (the point grid)"),
                soft.size(),
            ));
        }
        let bev = self.occupancy.bev(soft);
        let (occupancy, guidance) = self.occupancy.seg_head(&bev);
        Ok((bev, occupancy, guidance))
    }
}

/// The variables the lift part expects, (released key, shape), sorted by key: what an
/// importer must find in a checkpoint for this part (the sparse stage's keys not included
/// yet). The checkpoints' `num_batches_tracked` are not variables.
pub fn variable_names(cfg: &ReleasedConfig) -> Result<Vec<(String, Vec<i64>)>> {
    let vs = nn::VarStore::new(Device::Cpu);
    ReleasedLift::new(&vs.root(), cfg)?;
    let mut names: Vec<(String, Vec<i64>)> = vs
        .variables()
        .into_iter()
        .map(|(k, t)| (k, t.size()))
        .collect();
    names.sort();
    Ok(names)
}
