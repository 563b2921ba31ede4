//! Heads on the 3D features (checkpoint prefix `backbone`): the SSC head producing the logits
//! at the label grid and the tail head phi of PGTM (Eq. 11).
//!
//! SSC head as SGN/VoxFormer's `Header`: per-voxel LayerNorm + Linear (`ssc_head.norm`,
//! `ssc_head.fc`; the LayerNorm is optional, `backbone.head_layer_norm`, off for `tiny`),
//! with trilinear upsampling (`align_corners = true`) to the label grid, either of the
//! features before the head (`HeadPlacement::LabelGrid`, SGN) or of the logits after it
//! (`HeadPlacement::FeatureGrid`). The features returned for scoring are the trilinearly
//! upsampled F_refined, in libtorch's channels-last layout (use `reshape`, not `view`, on
//! them); the logits are C-order (class-major). With `backbone.head_depth_hits` the head also
//! takes the depth hits at the label grid h (0 or 1 per voxel) as one more input:
//! logits = fc(norm(f)) + w_hit h, with `ssc_head.depth_hit.weight` w_hit [K] initialised to
//! zero (a Linear over [f, h] when there is no LayerNorm). The hits arrive as points per voxel
//! (uint8; h = count > 0; a bool mask is taken as it is).
//!
//! Tail head phi: LayerNorm + Linear on the coarse refined features at I_tail
//! (`tail_head.norm`, `tail_head.fc`), K outputs.

use tch::Tensor;
use tch::nn;

use crate::config::HeadPlacement;
use crate::layers::NormLinearHead;

/// Applies a per-voxel head to [1, C, X, Y, Z] through its rows (a free view for
/// channels-last storage) and returns C-order logits [1, K, X, Y, Z] (class-major, the layout
/// the scores reduce over fastest).
fn head_per_voxel(head: &NormLinearHead, x: &Tensor) -> Tensor {
    let s = x.size();
    let rows = x.permute([0, 2, 3, 4, 1]).reshape([-1, s[1]]);
    let logits = head.forward_rows_class_major(&rows);
    let k = logits.size()[0];
    logits.view([1, k, s[2], s[3], s[4]])
}

/// Trilinear upsampling [1, C, x, y, z] -> [1, C, X, Y, Z] (identity when equal).
pub(crate) fn upsample_to(x: &Tensor, grid: [i64; 3]) -> Tensor {
    let s = x.size();
    if s[2..] == grid {
        return x.shallow_clone();
    }
    x.upsample_trilinear3d(grid, true, None, None, None)
}

/// The SSC head (`backbone.ssc_head.*`): refined features at the feature grid -> the
/// features at the label grid and the logits. Built alone ([`SscHead::new_for`], loaded by
/// [`crate::Checkpoint::load_ssc_head`]) it runs where the logits are consumed, so that only
/// the feature grid crosses the backbone -> score edge.
#[derive(Debug)]
pub struct SscHead {
    head: NormLinearHead,
    placement: HeadPlacement,
    label_grid: [i64; 3],
    /// w_hit [K] when the head takes the label-grid depth hits.
    hit_weight: Option<Tensor>,
}

impl SscHead {
    pub(crate) fn new(
        p: &nn::Path,
        c: i64,
        classes: i64,
        placement: HeadPlacement,
        layer_norm: bool,
        label_grid: [i64; 3],
        depth_hits: bool,
    ) -> SscHead {
        let head = NormLinearHead::new(p, c, classes, layer_norm);
        // Created after the Linear and constant, so the other weights' random initialisation
        // is the same with and without it.
        let hit_weight =
            depth_hits.then(|| (p / "depth_hit").var("weight", &[classes], nn::Init::Const(0.0)));
        SscHead {
            head,
            placement,
            label_grid,
            hit_weight,
        }
    }

    /// The head of `cfg` on `p` (use `&vs.root() / "backbone" / "ssc_head"`).
    pub fn new_for(p: &nn::Path, cfg: &crate::ModelConfig) -> SscHead {
        SscHead::new(
            p,
            cfg.feat_channels,
            cfg.num_classes,
            cfg.backbone.head,
            cfg.backbone.head_layer_norm,
            cfg.label_grid,
            cfg.backbone.head_depth_hits,
        )
    }

    /// The label grid [X, Y, Z] of the logits.
    pub fn label_grid(&self) -> [i64; 3] {
        self.label_grid
    }

    /// Whether the head takes the label-grid depth hits.
    pub fn takes_depth_hits(&self) -> bool {
        self.hit_weight.is_some()
    }

    /// refined [1, C, x, y, z] (channels-last storage is the fast case) and, when the head
    /// takes them, the label-grid depth hits [X, Y, Z] (points per voxel, or a bool mask) ->
    /// (features [1, C, X, Y, Z], logits [1, K, X, Y, Z]).
    pub fn forward(&self, refined: &Tensor, hits: Option<&Tensor>) -> (Tensor, Tensor) {
        let features = upsample_to(refined, self.label_grid);
        let mut logits = match self.placement {
            HeadPlacement::LabelGrid => head_per_voxel(&self.head, &features),
            HeadPlacement::FeatureGrid => {
                upsample_to(&head_per_voxel(&self.head, refined), self.label_grid)
            }
        };
        if let (Some(w), Some(hits)) = (&self.hit_weight, hits) {
            let [x, y, z] = self.label_grid;
            let hit = if hits.kind() == tch::Kind::Bool {
                hits.shallow_clone()
            } else {
                hits.gt(0)
            };
            let h = hit.to_kind(logits.kind()).view([1, 1, x, y, z]);
            // One fused multiply-add: no [1, K, X, Y, Z] product beside the result (168 MB at
            // 256 x 256 x 32 with 20 classes). h is 0 or 1, so this equals logits + w h exactly.
            logits = logits.addcmul(&w.view([1, -1, 1, 1, 1]), &h);
        }
        (features, logits)
    }
}

/// Tail head phi.
#[derive(Debug)]
pub(crate) struct TailHead {
    head: NormLinearHead,
    classes: i64,
}

impl TailHead {
    pub(crate) fn new(p: &nn::Path, c: i64, classes: i64) -> TailHead {
        TailHead {
            head: NormLinearHead::new(p, c, classes, true),
            classes,
        }
    }

    /// refined rows [N, C], idx [n] -> logits [n, K].
    pub(crate) fn forward(&self, refined_rows: &Tensor, idx: &Tensor) -> Tensor {
        if idx.size()[0] == 0 {
            return Tensor::zeros([0, self.classes], (tch::Kind::Float, refined_rows.device()));
        }
        self.head.forward_rows(&refined_rows.index_select(0, idx))
    }
}
