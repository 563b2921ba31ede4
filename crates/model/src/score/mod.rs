//! Voxel OOD scores, all float32 [X, Y, Z], higher = more anomalous: EchoOOD (paper Sec. 3.5,
//! Eqs. 15-19, as released by default: REFERENCE.md section 4) and the baselines (max softmax,
//! max logit, entropy, energy, OccOoD's ASS).
//!
//! Inputs: logits L [K, X, Y, Z] (class 0 = empty), refined features F [C, X, Y, Z] and global
//! prototypes P [K-1, C] (row k-1 for class k; a zero row = no prototype, e.g. an uninitialised class in
//! `Prototypes::for_scoring`). Everything runs on the logits' device in float32. Ties in the
//! arg-max go to the lowest class id (torch's documented `argmax`).

mod baselines;
mod common;
mod depth_conflict;
mod echo_fused;
mod echo_ood;
mod frame;
mod names;
mod options;

use tch::Tensor;

use crate::error::{Result, shape_error};

pub use baselines::{ass, energy, entropy, max_logit, msp};
pub use depth_conflict::{
    DepthConflict, SEMANTIC_KITTI_GROUND, conflicting_voxels, occupy_depth_conflicts,
};
pub use echo_ood::{EchoComponents, EchoPart, echo_ood, echo_ood_components};
pub use frame::{ScoreInputs, ScoredFrame, score_frame};
pub use names::{CueNorm, LogitCue, ScoreMethod, UnknownScoreMethod, Unseen};
pub use options::{
    DEFAULT_DEPTH_CONFLICT_HEIGHT, DEMO_DEPTH_CONFLICT, ScoreOptionError, ScoreOptions,
};

/// Sets the voxels of `scores` [X, Y, Z] outside `seen` (bool, same shape) to the grid's
/// minimum score, taken before the assignment ([`Unseen::Floor`]).
pub fn floor_unseen(scores: &Tensor, seen: &Tensor) -> Result<Tensor> {
    if seen.size() != scores.size() {
        return Err(shape_error(
            "seen",
            format!("{:?} (the score grid)", scores.size()),
            seen.size(),
        ));
    }
    if seen.kind() != tch::Kind::Bool {
        return Err(crate::error::input_error(
            "seen",
            format!("bool mask expected, got {:?}", seen.kind()),
        ));
    }
    Ok(common::empty_to_grid_min(
        scores,
        &seen.to_device(scores.device()).logical_not(),
    ))
}

/// Computes `method`; `features` and `prototypes` are required for `echo` only.
pub fn score(
    method: ScoreMethod,
    logits: &Tensor,
    features: Option<&Tensor>,
    prototypes: Option<&Tensor>,
    opts: &ScoreOptions,
) -> Result<Tensor> {
    match method {
        ScoreMethod::Echo => {
            let f = features.ok_or_else(|| {
                crate::error::input_error("features", "EchoOOD needs the refined features")
            })?;
            let p = prototypes.ok_or_else(|| {
                crate::error::input_error("prototypes", "EchoOOD needs the global prototypes")
            })?;
            echo_ood(logits, f, p, opts)
        }
        ScoreMethod::EchoGlobal | ScoreMethod::EchoLocalProto | ScoreMethod::EchoLocalLogit => {
            let f = features.ok_or_else(|| {
                crate::error::input_error("features", "EchoOOD's cues need the refined features")
            })?;
            let p = prototypes.ok_or_else(|| {
                crate::error::input_error("prototypes", "EchoOOD's cues need the global prototypes")
            })?;
            let part = match method {
                ScoreMethod::EchoGlobal => EchoPart::Global,
                ScoreMethod::EchoLocalProto => EchoPart::LocalProto,
                _ => EchoPart::LocalLogit,
            };
            Ok(echo_ood_components(logits, f, p, opts)?.part(part))
        }
        ScoreMethod::Msp => msp(logits, opts),
        ScoreMethod::MaxLogit => max_logit(logits, opts),
        ScoreMethod::Entropy => entropy(logits, opts),
        ScoreMethod::Energy => energy(logits, opts),
        ScoreMethod::Ass => ass(logits, opts),
    }
}

/// The predicted class of every voxel of logits [K, ...] (class first): the index of the first
/// maximum, ties to the lowest class id, int64 [...]. The same as `argmax(0)`, which libtorch's
/// CPU kernels compute about three times slower over the class dimension of a class-major grid
/// (0.5 s against 0.18 s for 20 x 256 x 256 x 32 on one thread).
pub fn predicted_classes(logits: &Tensor) -> Tensor {
    logits.max_dim(0, false).1
}

/// Checks logits [K, X, Y, Z] and returns them as class-major float32 [K, N] plus the grid.
pub(crate) fn flat_logits(logits: &Tensor) -> Result<(Tensor, [i64; 3])> {
    let s = logits.size();
    if s.len() != 4 || s[0] < 2 {
        return Err(shape_error("logits", "[K, X, Y, Z] with K >= 2", s));
    }
    if !logits.is_floating_point() {
        return Err(crate::error::input_error(
            "logits",
            format!("float logits expected, got {:?}", logits.kind()),
        ));
    }
    Ok((common::class_major(logits), [s[1], s[2], s[3]]))
}

#[cfg(test)]
mod unseen_rule {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn floor_puts_unseen_voxels_at_the_grid_minimum_and_keeps_the_rest() {
        let s = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 0.25]).view([2, 2, 1]);
        let seen = Tensor::from_slice(&[true, true, false, false]).view([2, 2, 1]);
        let f = floor_unseen(&s, &seen).unwrap();
        assert_eq!(
            Vec::<f32>::try_from(&f.view([-1])).unwrap(),
            [0.5, -1.0, -1.0, -1.0]
        );
        // Nothing seen: the whole grid at the minimum; everything seen: unchanged.
        let none = Tensor::zeros([2, 2, 1], (Kind::Bool, Device::Cpu));
        assert_eq!(
            Vec::<f32>::try_from(&floor_unseen(&s, &none).unwrap().view([-1])).unwrap(),
            [-1.0; 4]
        );
        assert!(floor_unseen(&s, &none.logical_not()).unwrap().equal(&s));
    }

    #[test]
    fn a_mask_of_another_shape_or_kind_is_refused_by_name() {
        let s = Tensor::zeros([2, 2, 1], (Kind::Float, Device::Cpu));
        let e = floor_unseen(&s, &Tensor::ones([2, 2, 2], (Kind::Bool, Device::Cpu))).unwrap_err();
        assert!(e.to_string().contains("seen"), "{e}");
        let e = floor_unseen(&s, &Tensor::ones([2, 2, 1], (Kind::Uint8, Device::Cpu))).unwrap_err();
        assert!(e.to_string().contains("bool"), "{e}");
    }
}

#[cfg(test)]
mod prediction {
    use super::predicted_classes;
    use tch::{Device, Kind, Tensor};

    #[test]
    fn predicted_classes_equal_argmax_and_ties_go_to_the_lowest_class() {
        tch::manual_seed(3);
        let l = Tensor::randn([5, 4, 3, 2], (Kind::Float, Device::Cpu));
        assert!(predicted_classes(&l).equal(&l.argmax(0, false)));
        // Exact ties: classes 1 and 3 share the top in every voxel; all five tie in voxel 0.
        let t = Tensor::from_slice(&[0f32, 2.0, 1.0, 2.0, 0.0])
            .view([5, 1])
            .repeat([1, 6]);
        let _ = t.get(0).get(0).fill_(2.0);
        let _ = t.get(2).get(0).fill_(2.0);
        let _ = t.get(4).get(0).fill_(2.0);
        let p = Vec::<i64>::try_from(&predicted_classes(&t)).unwrap();
        assert_eq!(p, [0, 1, 1, 1, 1, 1]);
        assert!(predicted_classes(&t).equal(&t.argmax(0, false)));
    }
}
