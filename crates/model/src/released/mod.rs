//! The authors' released ProOOD-SGN network (github 7uHeng/ProOOD, tag v1.0; SGN's modules),
//! ported to tch module by module in the released order and shapes, so that its four
//! published checkpoints run in every stage of the product. `docs/released-sgn.md` states the
//! network (graph, shapes, keys, every quirk); `scripts/reference/released_sgn/` is the
//! independent plain-PyTorch statement of the forward the port is tested against.
//!
//! Variable paths equal the released state-dict keys (`img_backbone.layer1.0.conv1.weight`,
//! `pts_bbox_head.sdb.aspp.reduce.weight`, ...), so an imported checkpoint loads by name.
//! Where the released code behaves oddly, the port reproduces it and says so at the code
//! (the zero input prototypes that make PGSI a no-op, tail mining over all-zero similarities
//! and its tie-breaking, the projection without P2's translation, the pseudo-LiDAR with P0's
//! intrinsics, the 1x1x1 sparse convolution's transposed weight). The paper's intended
//! behaviour stays in the project's own presets (`tiny`, `sgn-dense`).
//!
//! The network is three parts, as the pipeline's model stages run them ([`parts`]):
//! lift (image branch, view transform, depth branch), refine (SGB over the seeds, the prior
//! MLP for the others, PGSI, PGTM) and backbone (SDB, the x2 upsampling, the SSC header).
//!
//! The lift part is [`ReleasedLift`] ([`lift`]): the image branch ([`image`]), the view
//! transform ([`view`]) with the camera each data set's loader uses ([`camera`]), the
//! pseudo-LiDAR, voxelisation and point MLP ([`points`]), and the BEV U-Net and seg head of
//! the depth branch. The refine part is [`ReleasedRefine`] ([`refine`], with the prototype
//! modules of [`prototypes`]); the backbone part is [`ReleasedBackbone`] ([`backbone`]: SDB,
//! the x2 upsampling, the header).

pub mod backbone;
pub mod camera;
pub mod checkpoint;
pub mod config;
mod dense;
mod depth_branch;
pub mod image;
pub mod import;
pub mod lift;
pub mod network;
pub mod parts;
pub mod point_stage;
pub mod points;
pub mod prototypes;
pub mod refine;
mod sdb;
pub mod sgb;
pub mod sgfe;
mod site_coords;
pub mod sparse_block;
pub mod unused_keys;
pub mod view;

pub use backbone::{ReleasedBackbone, ReleasedHeader, upsample_features};
pub use camera::ReleasedCamera;
pub use checkpoint::{LoadedReleased, ReleasedCheckpoint, Source};
pub use config::{CalibrationSource, ReleasedConfig, TailTieBreak};
pub use import::{ExpectedTensor, ImportSummary, import, preset_of_raw};
pub use lift::{LiftTrace, ReleasedLift};
pub use network::inference_tensors;
pub use parts::{BackboneOut, Calibration, LiftInputs, LiftOut, RefineOut};
pub use point_stage::{POINT_CHANNELS, PointStage};
pub use prototypes::{ReleasedPrototypeModule, scoring_prototypes};
pub use refine::{ReleasedRefine, Seeds};
pub use sgb::{SGB_CELL, Sgb};
pub use sgfe::{SGFE_SCALES, Sgfe};
pub use sparse_block::SparseBlock;

/// `read_pth.py`: reads a released (mmcv) `.pth` into a plain safetensors file; run by
/// `proood model import` with the project's Python.
pub const READ_PTH_PY: &str = include_str!("read_pth.py");
