//! `proood-model`: the ProOOD network (paper: `shared/paper/proood-paper.tex`, Sec. 3) in tch,
//! its checkpoints, and the voxel OOD scores.
//!
//! The network is three separately runnable parts, each on its own checkpoint prefix, with
//! explicit tensors between them (`interfaces`):
//!
//! | part | prefix | in -> out |
//! |---|---|---|
//! | [`Lift`] | `lift` | image, depth, P2 @ [Tr; 0001] -> F_coarse [C,x,y,z], visible set V |
//! | [`Refine`] | `refine` (+ `prototypes`) | F_coarse, V, prototypes -> F', aux occupancy, I_tail |
//! | [`Backbone`] | `backbone` | F', I_tail -> F_refined [C,X,Y,Z], logits [K,X,Y,Z], tail logits |
//!
//! [`ProoodModel`] owns all parts plus the EMA [`Prototypes`] for training
//! (`forward_train`) and single-process inference (`forward`). [`ModelConfig`] has the presets
//! `tiny` (CPU) and `sgn-dense` (the paper's SGN dimensions) and the ablation switches. Scores are in
//! [`score`]: EchoOOD and the baselines. Build with libtorch from the venv
//! (`source scripts/env.sh`); see `build.rs` for the rpath the binaries need.
#![deny(missing_docs)]

pub mod backbone;
pub mod checkpoint;
pub mod config;
pub mod cpu_values;
pub mod depth_rules;
pub mod error;
pub mod fixtures;
pub mod geometry;
mod heads;
pub mod interfaces;
mod label_grid_head;
pub mod labels;
mod layers;
pub mod lift;
pub mod losses;
pub mod model;
pub mod pbcl;
pub mod precision;
mod precision_kind;
pub mod prototypes;
pub mod refine;
pub mod released;
pub mod scal;
pub mod score;
pub mod seen;
pub mod sparse;
pub mod summary;
#[cfg(test)]
mod thread_check;

pub use backbone::Backbone;
pub use checkpoint::{
    AnyCheckpoint, Checkpoint, LoadedPart, NetworkFacts, NetworkKind, Part, RefineWithPrototypes,
    save_checkpoint,
};
pub use config::{HeadPlacement, ImageFeatures, ModelConfig, ModuleSwitches};
pub use depth_rules::DepthRules;
pub use error::{ModelError, Result};
pub use geometry::ImageFromVelo;
pub use heads::{ScoringOutputs, SscHead};
pub use interfaces::{BackboneOutput, FrameInputs, LiftOutput, ModelOutputs, RefineOutput};
pub use lift::Lift;
pub use losses::{ClassWeights, LossTerms, LossValues, total_loss};
pub use model::{ProoodModel, TrainBatch};
pub use precision::Precision;
pub use prototypes::{PrototypeView, Prototypes};
pub use refine::Refine;
pub use score::{CueNorm, LogitCue, ScoreMethod, ScoreOptionError, ScoreOptions, Unseen};
pub use summary::{ModelSummary, ModuleCost};
