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

/// The head's outputs for scoring a frame (unbatched).
#[derive(Debug)]
pub struct ScoringOutputs {
    /// The features at the label grid [C, X, Y, Z] (channels-last storage on the CPU).
    pub features: Tensor,
    /// The logits [K, X, Y, Z], class-major.
    pub logits: Tensor,
    /// Their arg-max, int64 [X, Y, Z] (ties to the lowest class), when the one-pass form
    /// computed it beside them.
    pub classes: Option<Tensor>,
}

impl SscHead {
    /// The head at the label grid for scoring, without gradients: refined [1, C, x, y, z] and
    /// the hits as [`SscHead::forward`] takes them. On the CPU in float32 with the head at the
    /// label grid this is one pass over the label voxels (`label_grid_head`), which also
    /// gives the arg-max; elsewhere [`SscHead::forward`].
    pub fn scoring_outputs(&self, refined: &Tensor, hits: Option<&Tensor>) -> ScoringOutputs {
        tch::no_grad(|| {
            if let Some(out) = self.one_pass(refined, hits) {
                return out;
            }
            let (features, logits) = self.forward(refined, hits);
            ScoringOutputs {
                features: features.squeeze_dim(0),
                logits: logits.squeeze_dim(0),
                classes: None,
            }
        })
    }

    /// [`SscHead::scoring_outputs`] through `label_grid_head`, where it applies.
    fn one_pass(&self, refined: &Tensor, hits: Option<&Tensor>) -> Option<ScoringOutputs> {
        use crate::cpu_values::{cpu_values, cpu_values_mut};
        use crate::label_grid_head::{Grids, HeadWeights, Outputs, label_grid_head};
        use tch::{Device, Kind};
        let s = refined.size();
        let (weight, bias, norm) = self.head.parts();
        let on_cpu = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
        if self.placement != HeadPlacement::LabelGrid
            || s.len() != 5
            || s[0] != 1
            || !on_cpu(refined)
            || !on_cpu(weight)
        {
            return None;
        }
        let (c, k) = (s[1], weight.size()[0]);
        let [xl, yl, zl] = self.label_grid;
        let n = xl * yl * zl;
        // [x, y, z, C]: free for the channels-last features the backbone sends.
        let features = refined.squeeze_dim(0).permute([1, 2, 3, 0]).contiguous();
        let (weight, bias) = (weight.contiguous(), bias.contiguous());
        let norm = norm.map(|(w, b)| (w.contiguous(), b.contiguous()));
        let hit_weight = self.hit_weight.as_ref().map(Tensor::contiguous);
        let hits = match (&hit_weight, hits) {
            (Some(_), Some(h)) => Some(h.gt(0).to_kind(Kind::Uint8).contiguous().view([-1])),
            _ => None,
        };
        if hits.as_ref().is_some_and(|h| h.size() != [n]) {
            return None;
        }
        let mut rows = Tensor::empty([n, c], (Kind::Float, Device::Cpu));
        let mut logits = Tensor::empty([k, xl, yl, zl], (Kind::Float, Device::Cpu));
        let mut classes = Tensor::empty([xl, yl, zl], (Kind::Int64, Device::Cpu));
        let u = |v: i64| v as usize;
        // SAFETY: every tensor read here lives to the end of this function and nothing writes
        // to it; the three outputs are new, and only `label_grid_head` touches them until it
        // returns.
        let nan = unsafe {
            let head = HeadWeights {
                weight: cpu_values(&weight)?,
                bias: cpu_values(&bias)?,
                norm: match &norm {
                    Some((w, b)) => Some((cpu_values(w)?, cpu_values(b)?)),
                    None => None,
                },
                hit_weight: match (&hit_weight, &hits) {
                    (Some(w), Some(_)) => Some(cpu_values(w)?),
                    _ => None,
                },
            };
            let grids = Grids {
                feature: [u(s[2]), u(s[3]), u(s[4])],
                label: [u(xl), u(yl), u(zl)],
                channels: u(c),
                classes: u(k),
            };
            let out = Outputs {
                rows: cpu_values_mut(&mut rows)?,
                logits: cpu_values_mut(&mut logits)?,
                classes: cpu_values_mut(&mut classes)?,
            };
            let hits = match &hits {
                Some(h) => Some(cpu_values::<u8>(h)?),
                None => None,
            };
            label_grid_head(cpu_values(&features)?, hits, &head, grids, out)
        };
        Some(ScoringOutputs {
            features: rows.view([xl, yl, zl, c]).permute([3, 0, 1, 2]),
            classes: (!nan).then_some(classes),
            logits,
        })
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

#[cfg(test)]
mod one_pass {
    use super::*;
    use tch::{Device, Kind};

    fn head(norm: bool, hits: bool, label_grid: [i64; 3]) -> (nn::VarStore, SscHead) {
        tch::manual_seed(11);
        let vs = nn::VarStore::new(Device::Cpu);
        let h = SscHead::new(
            &(vs.root() / "h"),
            6,
            5,
            HeadPlacement::LabelGrid,
            norm,
            label_grid,
            hits,
        );
        if let Some(w) = &h.hit_weight {
            let mut w = w.shallow_clone();
            tch::no_grad(|| w.copy_(&Tensor::from_slice(&[0.5f32, -1.0, 2.0, 0.0, 3.0])));
        }
        (vs, h)
    }

    /// The one pass against libtorch's upsampling and head: features and logits within float32
    /// rounding and its arg-max that of its own logits exactly, for odd scales, the identity
    /// scale, a LayerNorm, depth hits and C-order as well as channels-last features.
    #[test]
    fn one_pass_equals_the_tensor_head() {
        let o = (Kind::Float, Device::Cpu);
        for (norm, hits, feature, label) in [
            (false, false, [5i64, 7, 3], [10i64, 13, 6]),
            (true, false, [4, 4, 2], [9, 5, 4]),
            (false, true, [6, 3, 2], [6, 3, 2]),
            (true, true, [3, 5, 4], [7, 11, 9]),
        ] {
            let (_vs, h) = head(norm, hits, label);
            tch::manual_seed(5);
            let c_order = Tensor::randn([1, 6, feature[0], feature[1], feature[2]], o);
            let hit_map = Tensor::randint(
                3,
                [label[0], label[1], label[2]],
                (Kind::Uint8, Device::Cpu),
            );
            for refined in [
                c_order.shallow_clone(),
                crate::layers::channels_last(&c_order),
            ] {
                let hits = hits.then_some(&hit_map);
                let fast = h.one_pass(&refined, hits).expect("applies on the CPU");
                let (features, logits) = tch::no_grad(|| h.forward(&refined, hits));
                let d = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
                assert!(d(&fast.features, &features.squeeze_dim(0)) < 1e-5);
                assert!(d(&fast.logits, &logits.squeeze_dim(0)) < 1e-5);
                let classes = fast.classes.as_ref().unwrap();
                assert!(classes.equal(&crate::score::predicted_classes(&fast.logits)));
            }
        }
    }

    #[test]
    fn the_tensor_form_runs_where_the_one_pass_does_not_apply() {
        let (_vs, h) = head(false, false, [4, 4, 2]);
        let refined = Tensor::randn([1, 6, 2, 2, 1], (Kind::Double, Device::Cpu));
        assert!(h.one_pass(&refined, None).is_none());
        let out = h.scoring_outputs(&refined.to_kind(Kind::Float), None);
        assert_eq!(out.logits.size(), [5, 4, 4, 2]);
        assert!(out.classes.is_some());
    }
}
