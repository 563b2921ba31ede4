//! Heads on the 3D features (checkpoint prefix `backbone`): the SSC head producing the logits
//! at the label grid and the tail head phi of PGTM (Eq. 11).
//!
//! SSC head as SGN/VoxFormer's `Header`: per-voxel LayerNorm + Linear (`ssc_head.norm`,
//! `ssc_head.fc`; the LayerNorm is optional, `backbone.head_layer_norm`, off for `tiny`), with trilinear upsampling (`align_corners = true`) to the label grid, either
//! of the features before the head (`HeadPlacement::LabelGrid`, SGN) or of the logits after it
//! (`HeadPlacement::FeatureGrid`). The features returned for scoring are always the
//! trilinearly upsampled F_refined, in libtorch's channels-last layout (use `reshape`, not
//! `view`, on them); the logits are C-order (class-major). Tail head phi: LayerNorm + Linear on the coarse refined
//! features at I_tail (`tail_head.norm`, `tail_head.fc`), K outputs.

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

/// SSC head.
#[derive(Debug)]
pub(crate) struct SscHead {
    head: NormLinearHead,
    placement: HeadPlacement,
    label_grid: [i64; 3],
}

impl SscHead {
    pub(crate) fn new(
        p: &nn::Path,
        c: i64,
        classes: i64,
        placement: HeadPlacement,
        layer_norm: bool,
        label_grid: [i64; 3],
    ) -> SscHead {
        SscHead {
            head: NormLinearHead::new(p, c, classes, layer_norm),
            placement,
            label_grid,
        }
    }

    /// refined [1, C, x, y, z] -> (features [1, C, X, Y, Z], logits [1, K, X, Y, Z]).
    pub(crate) fn forward(&self, refined: &Tensor) -> (Tensor, Tensor) {
        let features = upsample_to(refined, self.label_grid);
        let logits = match self.placement {
            HeadPlacement::LabelGrid => head_per_voxel(&self.head, &features),
            HeadPlacement::FeatureGrid => {
                upsample_to(&head_per_voxel(&self.head, refined), self.label_grid)
            }
        };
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
