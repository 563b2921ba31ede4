//! Heads on the 3D features (checkpoint prefix `backbone`): the SSC head producing the logits
//! at the label grid and the tail head phi of PGTM (Eq. 11).
//!
//! SSC head as SGN/VoxFormer's `Header`: per-voxel LayerNorm + Linear (`ssc_head.norm`,
//! `ssc_head.fc`; the LayerNorm is optional, `backbone.head_layer_norm`, off for `tiny`),
//! with trilinear upsampling (`align_corners = true`) to the label grid, either of the
//! features before the head (`HeadPlacement::LabelGrid`, SGN) or of the logits after it
//! (`HeadPlacement::FeatureGrid`). The features returned for scoring are the trilinearly
//! upsampled F_refined (plus the hit-colour term below when the head takes it), in libtorch's
//! channels-last layout (use `reshape`, not `view`, on them); the logits are C-order
//! (class-major). With `backbone.head_depth_hits`
//! the head also takes the depth hits at the label grid h (0 or 1 per voxel) as one more
//! input: logits = fc(norm(f)) + w_hit h, with `ssc_head.depth_hit.weight` w_hit [K]
//! initialised to zero (a Linear over [f, h] when there is no LayerNorm). The hits arrive as
//! points per voxel (uint8; h = count > 0; a bool mask is taken as it is). With
//! `backbone.head_dense_hits` = N it adds w_dense d, d = 1 where N or more points fall in the
//! voxel (`ssc_head.dense_hit.weight` [K], zero-initialised). With `backbone.head_hit_colour`
//! the hit voxels' mean pixel colour c (uint8 RGB, [`crate::LiftOutput::label_colour`]) goes
//! through a two-layer MLP, f += fc2(relu(fc1(c / 127.5 - 1))) at every hit voxel, before the
//! head (`ssc_head.hit_colour.fc1` 3 -> 16, `.fc2` 16 -> C, zero-initialised, so training
//! starts from the head without it); the features returned for scoring include it.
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

/// SSC head.
#[derive(Debug)]
pub(crate) struct SscHead {
    head: NormLinearHead,
    placement: HeadPlacement,
    label_grid: [i64; 3],
    /// w_hit [K] when the head takes the label-grid depth hits.
    hit_weight: Option<Tensor>,
    /// (N, w_dense [K]) when it also takes the dense hits (N or more points).
    dense: Option<(u8, Tensor)>,
    /// The colour MLP when it takes the hit voxels' colour.
    colour: Option<HitColour>,
}

/// Hidden width of the hit-colour MLP (also counted by the model summary).
pub(crate) const HIT_COLOUR_HIDDEN: i64 = 16;

/// The hit voxels' colour into the label-grid features: f += fc2(relu(fc1(c / 127.5 - 1))).
#[derive(Debug)]
struct HitColour {
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl HitColour {
    fn new(p: &nn::Path, c: i64) -> HitColour {
        let zero = nn::LinearConfig {
            ws_init: nn::Init::Const(0.0),
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        };
        HitColour {
            fc1: nn::linear(p / "fc1", 3, HIT_COLOUR_HIDDEN, Default::default()),
            fc2: nn::linear(p / "fc2", HIT_COLOUR_HIDDEN, c, zero),
        }
    }

    /// features [1, C, X, Y, Z], colour uint8 [3, X, Y, Z], hit bool [X, Y, Z] -> features with
    /// the colour term added at the hit voxels (channels-last).
    fn add_to(&self, features: &Tensor, colour: &Tensor, hit: &Tensor) -> Tensor {
        let s = features.size();
        let idx = hit.view([-1]).nonzero().squeeze_dim(1);
        let rgb = colour.view([3, -1]).index_select(1, &idx).tr().to_kind(features.kind()) / 127.5 - 1.0;
        let delta = rgb.apply(&self.fc1).relu().apply(&self.fc2); // [n, C]
        let rows = features.permute([0, 2, 3, 4, 1]).reshape([-1, s[1]]).index_add(0, &idx, &delta);
        rows.view([1, s[2], s[3], s[4], s[1]]).permute([0, 4, 1, 2, 3])
    }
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
        dense_hits: u8,
        hit_colour: bool,
    ) -> SscHead {
        let head = NormLinearHead::new(p, c, classes, layer_norm);
        // Created after the Linear and constant, so the other weights' random initialisation
        // is the same with and without it.
        let hit_weight =
            depth_hits.then(|| (p / "depth_hit").var("weight", &[classes], nn::Init::Const(0.0)));
        let dense = (depth_hits && dense_hits > 0).then(|| {
            let w = (p / "dense_hit").var("weight", &[classes], nn::Init::Const(0.0));
            (dense_hits, w)
        });
        let colour = (depth_hits && hit_colour).then(|| HitColour::new(&(p / "hit_colour"), c));
        SscHead {
            head,
            placement,
            label_grid,
            hit_weight,
            dense,
            colour,
        }
    }

    /// The label grid [X, Y, Z] of the logits.
    pub(crate) fn label_grid(&self) -> [i64; 3] {
        self.label_grid
    }

    /// Whether the head takes the label-grid depth hits.
    pub(crate) fn takes_depth_hits(&self) -> bool {
        self.hit_weight.is_some()
    }

    /// Whether the head takes the hit voxels' colour.
    pub(crate) fn takes_colour(&self) -> bool {
        self.colour.is_some()
    }

    /// The dense-hit threshold N (points per voxel) when the head takes the dense hits.
    pub(crate) fn dense_hits(&self) -> Option<u8> {
        self.dense.as_ref().map(|(n, _)| *n)
    }

    /// refined [1, C, x, y, z] and, when the head takes them, the label-grid depth hits
    /// [X, Y, Z] (points per voxel, or a bool mask when the head takes no dense hits) and the
    /// hit voxels' colour [3, X, Y, Z] -> (features [1, C, X, Y, Z], logits [1, K, X, Y, Z]).
    pub(crate) fn forward(
        &self,
        refined: &Tensor,
        hits: Option<&Tensor>,
        colour: Option<&Tensor>,
    ) -> (Tensor, Tensor) {
        // The hit mask h, once for the colour term and w_hit.
        let hit = hits.map(|c| if c.kind() == tch::Kind::Bool { c.shallow_clone() } else { c.gt(0) });
        let mut features = upsample_to(refined, self.label_grid);
        if let (Some(mlp), Some(c), Some(h)) = (&self.colour, colour, &hit) {
            features = mlp.add_to(&features, c, h);
        }
        let mut logits = match self.placement {
            HeadPlacement::LabelGrid => head_per_voxel(&self.head, &features),
            HeadPlacement::FeatureGrid => {
                upsample_to(&head_per_voxel(&self.head, refined), self.label_grid)
            }
        };
        if let (Some(w), Some(counts), Some(hit)) = (&self.hit_weight, hits, &hit) {
            let [x, y, z] = self.label_grid;
            let h = hit.to_kind(logits.kind()).view([1, 1, x, y, z]);
            // One fused multiply-add: no [1, K, X, Y, Z] product beside the result (168 MB at
            // 256 x 256 x 32 with 20 classes). h is 0 or 1, so this equals logits + w h exactly.
            logits = logits.addcmul(&w.view([1, -1, 1, 1, 1]), &h);
            if let Some((n, wd)) = &self.dense {
                let d = counts.ge(i64::from(*n)).to_kind(logits.kind()).view([1, 1, x, y, z]);
                logits = logits.addcmul(&wd.view([1, -1, 1, 1, 1]), &d);
            }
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
