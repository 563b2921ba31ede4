//! What crosses each edge: tensor names, dtypes and the largest shapes, from which the
//! orchestrator sizes each edge's shared memory before any process starts.
//!
//! | edge | tensors (tiny model, 1226x370 image, 256x256x32 grid) |
//! |---|---|
//! | decode -> depth | `image` u8 [3,H,W] 1.4 MB, `image_from_velo` f64 [3,4], `gt` u8 [X,Y,Z] 2 MB |
//! | depth -> lift | + `depth` f32 [H,W] 1.8 MB |
//! | lift -> refine | `coarse` f32 [C,x,y,z] 16 MB, `visible` bool [x,y,z] 0.26 MB, `label_hits` u8 [X,Y,Z] 2 MB (points per voxel; heads that take them, or `[score] depth_conflict` > 0), `seen` bool [X,Y,Z] 2 MB (`unseen = "floor"`), `gt` |
//! | refine -> backbone | `features` f32 [C,x,y,z] 16 MB, `tail_indices` i64 [n], `label_hits`, `seen`, `gt` |
//! | backbone -> score | `logits` f32 [K,X,Y,Z] 168 MB, `features` f32 [C,X,Y,Z] 134 MB (EchoOOD only), `label_hits` (`depth_conflict` > 0), `seen`, `gt` |
//! | score -> metrics | `pred` u8 2 MB, `scores` f32 8 MB, `scored_pred` u8 2 MB (`depth_conflict` > 0, runs that record an MCAP), `probs` f32 [K,X,Y,Z] 168 MB (frames with GT), `gt` |
//!
//! A tensor produced by libtorch in a layout other than C order (the backbone's
//! channels-last features) travels in its own memory order with a companion
//! `<name>.strides` i64 tensor, so the consumer rebuilds exactly the same strides and
//! libtorch runs exactly the same kernels as in `proood infer` (byte-identical results).
//! `gt` is optional on every edge (frames without ground truth carry none).

use proood_runtime::message::{DType, MessageLayout, TensorSpec};

use crate::resolved::StageName;

/// Camera image, u8 [3, H, W] (C, H, W order, as the model takes it).
pub const IMAGE: &str = "image";
/// P2 @ [Tr; 0 0 0 1], f64 [3, 4].
pub const IMAGE_FROM_VELO: &str = "image_from_velo";
/// Depth map in metres, f32 [H, W].
pub const DEPTH: &str = "depth";
/// Ground truth in training ids, u8 [X, Y, Z] (only for frames that have it).
pub const GT: &str = "gt";
/// F_coarse, f32 [C, x, y, z].
pub const COARSE: &str = "coarse";
/// Visible set V, bool [x, y, z].
pub const VISIBLE: &str = "visible";
/// The depth hits at the label grid as points per voxel, u8 [X, Y, Z] saturated at 255
/// (lift -> refine -> backbone for an SSC head that takes them; on to score with the
/// `[score] depth_conflict` rule).
pub const LABEL_HITS: &str = "label_hits";
/// The mean colour of the pixels whose depth points fall in each label voxel, u8 [3, X, Y, Z]
/// (lift -> refine -> backbone, only for an SSC head that takes it).
pub const LABEL_COLOUR: &str = "label_colour";
/// The frame's seen space at the label grid, bool [X, Y, Z] (lift -> refine -> backbone ->
/// score, only with `[score] unseen = "floor"`).
pub const SEEN: &str = "seen";
/// F' (refine -> backbone, feature grid) or upsampled F_refined (backbone -> score, label
/// grid), f32.
pub const FEATURES: &str = "features";
/// I_tail, i64 [n].
pub const TAIL_INDICES: &str = "tail_indices";
/// SSC logits, f32 [K, X, Y, Z].
pub const LOGITS: &str = "logits";
/// Predicted training ids, u8 [X, Y, Z].
pub const PRED: &str = "pred";
/// The primary OOD score, f32 [X, Y, Z].
pub const SCORES: &str = "scores";
/// The classes the scores saw, u8 [X, Y, Z]: `pred` with the voxels of the `[score]
/// depth_conflict` rule occupied (score -> metrics, only with the rule in a run that records
/// an MCAP, for its OOD points; the edge is sized for it whenever the rule is on).
pub const SCORED_PRED: &str = "scored_pred";
/// Softmax probabilities, f32 [K, X, Y, Z] (class-major).
pub const PROBS: &str = "probs";

/// The companion tensor holding the strides of `name`.
pub fn strides_name(name: &str) -> String {
    format!("{name}.strides")
}

/// The shapes every edge size depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct Shapes {
    /// Largest camera image (width, height).
    pub image: (u32, u32),
    /// Label grid [X, Y, Z].
    pub label_grid: [i64; 3],
    /// Feature grid [x, y, z].
    pub feature_grid: [i64; 3],
    /// Feature channels C.
    pub channels: i64,
    /// Classes K.
    pub classes: i64,
    /// Whether the backbone sends the upsampled features (EchoOOD needs them).
    pub features_to_score: bool,
    /// Whether lift and refine send the label-grid depth hits.
    pub label_hits: bool,
    /// Whether lift and refine send the hit voxels' colour.
    pub label_colour: bool,
    /// Whether lift, refine and backbone send the seen space.
    pub seen: bool,
    /// Whether the backbone passes the label-grid depth hits on to the score stage (its
    /// depth-conflict rule; `label_hits` must then be set too).
    pub hits_to_score: bool,
}

fn u(v: i64) -> u64 {
    v.max(0) as u64
}

/// A tensor and its strides companion.
fn strided(out: &mut Vec<TensorSpec>, name: &str, dtype: DType, shape: &[u64]) {
    out.push(TensorSpec::new(name, dtype, shape));
    out.push(TensorSpec::new(&strides_name(name), DType::I64, &[shape.len() as u64]));
}

/// The largest message `from` sends (every optional tensor present, `tail_indices` as long
/// as the feature grid). `None` for metrics, which sends nothing.
pub fn max_output(from: StageName, s: &Shapes) -> Option<Vec<TensorSpec>> {
    let (w, h) = (u64::from(s.image.0), u64::from(s.image.1));
    let [gx, gy, gz] = s.label_grid.map(u);
    let [fx, fy, fz] = s.feature_grid.map(u);
    let (c, k) = (u(s.channels), u(s.classes));
    let gt = TensorSpec::new(GT, DType::U8, &[gx, gy, gz]);
    let mut v = Vec::new();
    match from {
        StageName::Decode | StageName::Depth => {
            v.push(TensorSpec::new(IMAGE, DType::U8, &[3, h, w]));
            v.push(TensorSpec::new(IMAGE_FROM_VELO, DType::F64, &[3, 4]));
            if from == StageName::Depth {
                v.push(TensorSpec::new(DEPTH, DType::F32, &[h, w]));
            }
        }
        StageName::Lift => {
            strided(&mut v, COARSE, DType::F32, &[c, fx, fy, fz]);
            strided(&mut v, VISIBLE, DType::Bool, &[fx, fy, fz]);
            if s.label_hits {
                strided(&mut v, LABEL_HITS, DType::U8, &[gx, gy, gz]);
            }
            if s.label_colour {
                strided(&mut v, LABEL_COLOUR, DType::U8, &[3, gx, gy, gz]);
            }
            if s.seen {
                strided(&mut v, SEEN, DType::Bool, &[gx, gy, gz]);
            }
        }
        StageName::Refine => {
            strided(&mut v, FEATURES, DType::F32, &[c, fx, fy, fz]);
            strided(&mut v, TAIL_INDICES, DType::I64, &[fx * fy * fz]);
            if s.label_hits {
                strided(&mut v, LABEL_HITS, DType::U8, &[gx, gy, gz]);
            }
            if s.label_colour {
                strided(&mut v, LABEL_COLOUR, DType::U8, &[3, gx, gy, gz]);
            }
            if s.seen {
                strided(&mut v, SEEN, DType::Bool, &[gx, gy, gz]);
            }
        }
        StageName::Backbone => {
            strided(&mut v, LOGITS, DType::F32, &[k, gx, gy, gz]);
            if s.features_to_score {
                strided(&mut v, FEATURES, DType::F32, &[c, gx, gy, gz]);
            }
            if s.hits_to_score {
                strided(&mut v, LABEL_HITS, DType::U8, &[gx, gy, gz]);
            }
            if s.seen {
                strided(&mut v, SEEN, DType::Bool, &[gx, gy, gz]);
            }
        }
        StageName::Score => {
            v.push(TensorSpec::new(PRED, DType::U8, &[gx, gy, gz]));
            v.push(TensorSpec::new(SCORES, DType::F32, &[gx, gy, gz]));
            if s.hits_to_score {
                v.push(TensorSpec::new(SCORED_PRED, DType::U8, &[gx, gy, gz]));
            }
            v.push(TensorSpec::new(PROBS, DType::F32, &[k, gx, gy, gz]));
        }
        StageName::Metrics => return None,
    }
    v.push(gt);
    Some(v)
}

/// Bytes of the largest message `from` sends.
pub fn max_message_len(from: StageName, s: &Shapes) -> Option<usize> {
    let specs = max_output(from, s)?;
    MessageLayout::new(&specs).ok().map(|l| l.total_len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_size_edges_have_the_documented_sizes() {
        // tiny at 256x256x32, 1226x370: hand-computed tensor bytes (64-byte alignment and
        // the 1920-byte header add at most a few KB).
        let s = Shapes {
            image: (1226, 370),
            label_grid: [256, 256, 32],
            feature_grid: [128, 128, 16],
            channels: 16,
            classes: 20,
            features_to_score: true,
            label_hits: false,
            label_colour: false,
            seen: false,
            hits_to_score: false,
        };
        let n = 256 * 256 * 32usize;
        let f = 128 * 128 * 16usize;
        let mb = |x: usize| x as f64 / 1e6;
        let check = |stage, tensor_bytes: usize| {
            let len = max_message_len(stage, &s).unwrap();
            assert!(len >= tensor_bytes && len < tensor_bytes + 4096, "{stage}: {len} vs {tensor_bytes} ({} MB)", mb(len));
        };
        let image = 3 * 370 * 1226;
        check(StageName::Decode, image + 96 + n);
        check(StageName::Depth, image + 96 + 4 * 370 * 1226 + n);
        check(StageName::Lift, 16 * f * 4 + 32 + f + 24 + n);
        check(StageName::Refine, 16 * f * 4 + 32 + 8 * f + 8 + n);
        check(StageName::Backbone, 20 * n * 4 + 32 + 16 * n * 4 + 32 + n);
        check(StageName::Score, n + 4 * n + 20 * n * 4 + n);
        assert_eq!(max_message_len(StageName::Metrics, &s), None);
        // logits alone: 167.8 MB, as the issue says.
        assert!((mb(20 * n * 4) - 167.77).abs() < 0.01);
        // A head that takes the label-grid depth hits: one byte per label voxel more on the
        // lift and refine edges (and their strides companions), nothing more elsewhere.
        let hits = Shapes { label_hits: true, ..s };
        let more = |stage| max_message_len(stage, &hits).unwrap() - max_message_len(stage, &s).unwrap();
        for stage in [StageName::Lift, StageName::Refine] {
            assert!((n + 24..n + 24 + 256).contains(&more(stage)), "{stage}: {} more bytes", more(stage));
        }
        for stage in [StageName::Decode, StageName::Depth, StageName::Backbone, StageName::Score] {
            assert_eq!(more(stage), 0, "{stage}");
        }
        // A head that also takes the hit colour: three more bytes (RGB) per label voxel on the
        // same two edges, nothing more elsewhere.
        let colour = Shapes { label_hits: true, label_colour: true, ..s.clone() };
        let more = |stage| max_message_len(stage, &colour).unwrap() - max_message_len(stage, &hits).unwrap();
        for stage in [StageName::Lift, StageName::Refine] {
            assert!((3 * n + 32..3 * n + 32 + 256).contains(&more(stage)), "{stage}: {} more bytes", more(stage));
        }
        for stage in [StageName::Decode, StageName::Depth, StageName::Backbone, StageName::Score] {
            assert_eq!(more(stage), 0, "{stage}");
        }
        // `unseen = "floor"`: one bool per label voxel more from lift, refine and backbone
        // (the seen space travels to the score stage), nothing more elsewhere.
        let seen = Shapes { seen: true, ..s.clone() };
        let more = |stage| max_message_len(stage, &seen).unwrap() - max_message_len(stage, &s).unwrap();
        for stage in [StageName::Lift, StageName::Refine, StageName::Backbone] {
            assert!((n + 24..n + 24 + 256).contains(&more(stage)), "{stage}: {} more bytes", more(stage));
        }
        for stage in [StageName::Decode, StageName::Depth, StageName::Score] {
            assert_eq!(more(stage), 0, "{stage}");
        }
        // `depth_conflict` > 0: the hits travel on from the backbone to the score stage too,
        // and the score stage sends the classes its scores saw: one byte per label voxel more
        // on each of those two edges than for a head that takes the hits.
        let to_score = Shapes { label_hits: true, hits_to_score: true, ..s };
        let more = |stage| max_message_len(stage, &to_score).unwrap() - max_message_len(stage, &hits).unwrap();
        for stage in [StageName::Backbone, StageName::Score] {
            assert!((n..n + 24 + 256).contains(&more(stage)), "{stage}: {} more bytes", more(stage));
        }
        for stage in [StageName::Decode, StageName::Depth, StageName::Lift, StageName::Refine] {
            assert_eq!(more(stage), 0, "{stage}");
        }
    }
}
