//! The tensors between the released network's three parts, as the pipeline's lift, refine and
//! backbone stages pass them. Every tensor is unbatched, float32 unless stated, on the part's
//! device; grids are [C, X, Y, Z] in C order (z fastest), the half grid 128 x 128 x 16 at full
//! size.

use tch::Tensor;

/// A camera: the sequence's P0, P2 and Tr, each 3 x 4 row-major (velodyne to camera 0 for
/// Tr), as `calib.txt` holds them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// P0 (its intrinsics back-project the depth map, as the released preprocessing does).
    pub p0: [[f64; 4]; 3],
    /// P2 (its 3 x 3 block projects the voxel centres; its translation is not used).
    pub p2: [[f64; 4]; 3],
    /// Tr, velodyne to camera 0.
    pub tr: [[f64; 4]; 3],
}

/// One frame's inputs to the lift part.
#[derive(Debug)]
pub struct LiftInputs<'a> {
    /// Camera-2 image, uint8 RGB [3, H, W], at least the crop's size.
    pub image: &'a Tensor,
    /// Depth map [H, W] in metres (0 = none), back-projected with the released
    /// pseudo-LiDAR arithmetic; or `None` when `points` are given.
    pub depth: Option<&'a Tensor>,
    /// Precomputed pseudo-LiDAR points [N, 3] (the released point files), instead of a depth
    /// map.
    pub points: Option<&'a Tensor>,
    /// The camera.
    pub calib: Calibration,
}

/// Output of the lift part, input of refine.
#[derive(Debug)]
pub struct LiftOut {
    /// View-transformed image features after the 3x3x3 bottleneck, [128, x, y, z].
    pub features: Tensor,
    /// The depth branch's occupancy logit [x, y, z]; seeds are the voxels with logit > 0.
    pub occupancy: Tensor,
    /// The depth branch's guidance feature [8, x, y, z] (concatenated before SDB).
    pub guidance: Tensor,
}

impl LiftOut {
    /// Every tensor as float32 (the part's outputs when it computes in bf16).
    pub(crate) fn to_float(self) -> LiftOut {
        LiftOut {
            features: self.features.to_kind(tch::Kind::Float),
            occupancy: self.occupancy.to_kind(tch::Kind::Float),
            guidance: self.guidance.to_kind(tch::Kind::Float),
        }
    }
}

/// Output of the refine part, input of backbone (with the guidance).
#[derive(Debug)]
pub struct RefineOut {
    /// SGB at the seeds, the prior MLP elsewhere, then PGSI and PGTM: [128, x, y, z].
    pub features: Tensor,
    /// The flat half-grid indices tail mining took, int64 [k], in rank order.
    pub tail_indices: Tensor,
}

/// Output of the backbone part.
#[derive(Debug)]
pub struct BackboneOut {
    /// SDB's output at the half grid [64, x, y, z]; upsampled x2 (trilinear, corners aligned)
    /// it is the header's input and the features EchoOOD scores.
    pub features: Tensor,
    /// SSC logits [K, X, Y, Z] at the label grid.
    pub logits: Tensor,
}
