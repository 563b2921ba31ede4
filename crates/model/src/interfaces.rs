//! The tensors passed between the three separately runnable parts (`Lift` -> `Refine` ->
//! `Backbone`), as explicit structs. These are what the pipeline's stages send to each other;
//! every tensor is unbatched, float32 unless stated, on the model's device.

use tch::Tensor;

use crate::geometry::ImageFromVelo;

/// One frame's inputs to `Lift`.
#[derive(Debug)]
pub struct FrameInputs {
    /// RGB image [3, H, W]: float in [0, 1], or uint8 in [0, 255] (divided by 255).
    pub image: Tensor,
    /// Depth map [H, W] in metres (camera-2 z), 0 or non-finite where unknown.
    pub depth: Tensor,
    /// P2 @ [Tr; 0 0 0 1] of this frame.
    pub image_from_velo: ImageFromVelo,
}

impl FrameInputs {
    /// A shallow copy (tensors share storage).
    pub fn shallow_clone(&self) -> FrameInputs {
        FrameInputs {
            image: self.image.shallow_clone(),
            depth: self.depth.shallow_clone(),
            image_from_velo: self.image_from_velo,
        }
    }
}

/// Output of `Lift`, input of `Refine`.
#[derive(Debug)]
pub struct LiftOutput {
    /// F_coarse [C, x, y, z] on the feature grid.
    pub coarse: Tensor,
    /// Visible set V: bool [x, y, z], voxels hit by the depth map's pseudo-LiDAR points.
    pub visible: Tensor,
    /// The same hits at the label grid as points per voxel, uint8 [X, Y, Z] saturated at 255
    /// (nonzero = hit), for the SSC head; `Some` exactly when the config's
    /// `backbone.head_depth_hits` is on.
    pub label_hits: Option<Tensor>,
}

/// Output of `Refine`, input of `Backbone` (features and tail indices).
#[derive(Debug)]
pub struct RefineOutput {
    /// F' : PGSI/PGTM-refined coarse features [C, x, y, z] (equal to F_coarse when the modules
    /// are off or the prototypes are not mature).
    pub features: Tensor,
    /// Auxiliary occupancy logits g(x_coarse) [x, y, z]; `None` when PGSI and PGTM are off.
    pub occupancy_logits: Option<Tensor>,
    /// Unobserved set U of Eq. 3: bool [x, y, z] (all false without the auxiliary head).
    pub unobserved: Tensor,
    /// I_tail of Eq. 8: int64 [n] flat (C-order) feature-grid indices chosen by PGTM.
    pub tail_indices: Tensor,
    /// Whether the prototypes were mature (used) in this pass.
    pub prototypes_used: bool,
}

/// Output of `Backbone`.
#[derive(Debug)]
pub struct BackboneOutput {
    /// F_refined upsampled to the label grid [C, X, Y, Z] (what EchoOOD and the prototypes
    /// use).
    pub features: Tensor,
    /// SSC logits [K, X, Y, Z] on the label grid.
    pub logits: Tensor,
    /// Tail-head logits phi(x_refined) at `tail_indices` [n, K] (n may be 0).
    pub tail_logits: Tensor,
    /// The indices the tail logits belong to (copied from `RefineOutput`).
    pub tail_indices: Tensor,
}

/// Everything one full forward pass produces.
#[derive(Debug)]
pub struct ModelOutputs {
    /// Lift part output.
    pub lift: LiftOutput,
    /// Refine part output.
    pub refine: RefineOutput,
    /// Backbone part output.
    pub backbone: BackboneOutput,
}
