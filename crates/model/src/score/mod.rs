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
mod echo_ood;

use std::str::FromStr;

use tch::Tensor;

use crate::error::{ModelError, Result, shape_error};

pub use baselines::{ass, energy, entropy, max_logit, msp};
pub use depth_conflict::{DepthConflict, SEMANTIC_KITTI_GROUND, conflicting_voxels, occupy_depth_conflicts};
pub use echo_ood::{EchoComponents, EchoPart, echo_ood, echo_ood_components};

/// Which form of EchoOOD's local logit cue (Eq. 15).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogitCue {
    /// As released: 1 - cos(l_i, mean(l_i) * 1) per voxel (= 1 - |mu| / sqrt(mu^2 + sigma^2)).
    #[default]
    Voxel,
    /// The paper's Eq. 15 read literally: 1 - cos(l_i, mu_{y_i}) with mu_k the mean logit
    /// vector over Omega_k = { j | y_j = k, gap_j > tau_conf } (the set Eq. 16 defines; a class
    /// with empty Omega_k has mu = 0, cosine 0, score 1).
    ClassMean,
}

impl LogitCue {
    /// The names the command line and `pipeline.toml` take, in the order of the variants.
    pub const NAMES: [&'static str; 2] = ["voxel", "class-mean"];

    /// The cue of a name of [`LogitCue::NAMES`]; `None` for any other.
    pub fn parse(name: &str) -> Option<LogitCue> {
        match name {
            "voxel" => Some(LogitCue::Voxel),
            "class-mean" => Some(LogitCue::ClassMean),
            _ => None,
        }
    }
}

/// How EchoOOD normalises its three cues before the max fusion (Eq. 19).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CueNorm {
    /// As released: the global prototype cue min-max over the whole grid, predicted-empty
    /// voxels included (their cosine counts as 0, score 1); the local prototype cue min-max
    /// separately per predicted class; the local logit cue min-max over the whole grid with
    /// predicted-empty voxels at 0.
    #[default]
    Released,
    /// The paper's text (Sec. 3.5, before Eq. 19): "each component score is min-max normalized
    /// to [0, 1] over the scene", the scores being defined for voxels with y_i > 0: each cue
    /// min-max over the frame's predicted-occupied voxels, one range per cue (no per-class
    /// ranges, no empty voxels in the range); predicted-empty voxels 0 in every cue.
    Scene,
}

impl CueNorm {
    /// The names the command line and `pipeline.toml` take, in the order of the variants.
    pub const NAMES: [&'static str; 2] = ["released", "scene"];

    /// The normalisation of a name of [`CueNorm::NAMES`]; `None` for any other.
    pub fn parse(name: &str) -> Option<CueNorm> {
        match name {
            "released" => Some(CueNorm::Released),
            "scene" => Some(CueNorm::Scene),
            _ => None,
        }
    }

    /// The name of [`CueNorm::NAMES`] this normalisation goes by.
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
}

/// What a score map says about voxels the camera did not see in this frame (a product
/// addition, not the paper's method; [`crate::seen`] defines the seen space).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Unseen {
    /// Every voxel keeps its score (EchoOOD and the baselines as published).
    #[default]
    Keep,
    /// Voxels outside the seen space take the grid minimum, as predicted-empty voxels do in
    /// EchoOOD: the map claims nothing where the frame holds no evidence.
    Floor,
}

impl Unseen {
    /// The names the command line and `pipeline.toml` take, in the order of the variants.
    pub const NAMES: [&'static str; 2] = ["keep", "floor"];

    /// The rule of a name of [`Unseen::NAMES`]; `None` for any other.
    pub fn parse(name: &str) -> Option<Unseen> {
        match name {
            "keep" => Some(Unseen::Keep),
            "floor" => Some(Unseen::Floor),
            _ => None,
        }
    }

    /// The name of [`Unseen::NAMES`] this rule goes by.
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
}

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
    Ok(common::empty_to_grid_min(scores, &seen.to_device(scores.device()).logical_not()))
}

/// Options of the scores.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreOptions {
    /// Form of the local logit cue.
    pub logit_cue: LogitCue,
    /// EchoOOD's normalisation of its cues.
    pub cue_norm: CueNorm,
    /// tau_conf of Eq. 16 (softmax top-2 gap above which a voxel builds local prototypes).
    pub tau_conf: f64,
    /// ASS: classes scored with the logit cue (SemanticKITTI instance classes 1..8); other
    /// non-empty classes use the entropy cue.
    pub ass_instance_classes: Vec<i64>,
    /// Baselines (msp, maxlogit, entropy, energy): set predicted-empty voxels to the grid
    /// minimum taken before that assignment, as EchoOOD does. Off: plain per-voxel scores.
    pub baseline_empty_to_min: bool,
    /// What the map says about voxels the camera did not see (applied by the callers that
    /// hold the frame's depth map: `proood infer` and the pipeline, after the score).
    pub unseen: Unseen,
    /// Metres behind the depth surface still counted as seen ([`crate::seen::seen_space`]).
    pub unseen_margin: f64,
    /// The depth-conflict rule ([`DepthConflict`]): the depth points a predicted-empty voxel
    /// just above the ground must hold to be scored as occupied; 0 = off (as published).
    /// Applied by the callers that hold the frame's depth map, before the score.
    pub depth_conflict: u8,
    /// The rule's highest voxel above the column's ground, in metres.
    pub depth_conflict_height: f64,
    /// The classes the rule counts as ground.
    pub ground_classes: Vec<i64>,
}

impl ScoreOptions {
    /// The depth-conflict rule of these options on a grid of `voxel_size` metres.
    pub fn depth_conflict_rule(&self, voxel_size: f64) -> DepthConflict {
        DepthConflict {
            min_points: self.depth_conflict,
            max_voxels: (self.depth_conflict_height / voxel_size + 1e-6).floor() as i64,
            ground_classes: self.ground_classes.clone(),
        }
    }
}

impl Default for ScoreOptions {
    fn default() -> Self {
        ScoreOptions {
            logit_cue: LogitCue::Voxel,
            cue_norm: CueNorm::Released,
            tau_conf: 0.1,
            ass_instance_classes: (1..=8).collect(),
            baseline_empty_to_min: false,
            unseen: Unseen::Keep,
            unseen_margin: crate::seen::DEFAULT_MARGIN,
            depth_conflict: 0,
            depth_conflict_height: DEFAULT_DEPTH_CONFLICT_HEIGHT,
            ground_classes: SEMANTIC_KITTI_GROUND.to_vec(),
        }
    }
}

/// The depth-conflict rule's default height above the ground, metres (four 0.2 m voxels).
pub const DEFAULT_DEPTH_CONFLICT_HEIGHT: f64 = 0.8;

/// A score by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScoreMethod {
    /// EchoOOD.
    Echo,
    /// 1 - max softmax probability ("Postpro").
    Msp,
    /// -max logit.
    MaxLogit,
    /// Softmax entropy (natural log).
    Entropy,
    /// Energy: -logsumexp(L) (temperature 1).
    Energy,
    /// OccOoD's anomaly score.
    Ass,
}

impl ScoreMethod {
    /// All methods.
    pub const ALL: [ScoreMethod; 6] = [
        ScoreMethod::Echo,
        ScoreMethod::Msp,
        ScoreMethod::MaxLogit,
        ScoreMethod::Entropy,
        ScoreMethod::Energy,
        ScoreMethod::Ass,
    ];

    /// The method's name.
    pub fn name(self) -> &'static str {
        match self {
            ScoreMethod::Echo => "echo",
            ScoreMethod::Msp => "msp",
            ScoreMethod::MaxLogit => "maxlogit",
            ScoreMethod::Entropy => "entropy",
            ScoreMethod::Energy => "energy",
            ScoreMethod::Ass => "ass",
        }
    }

    /// Whether the method needs features and prototypes.
    pub fn needs_features(self) -> bool {
        self == ScoreMethod::Echo
    }
}

impl std::fmt::Display for ScoreMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ScoreMethod {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<ScoreMethod> {
        let key = s.trim().to_ascii_lowercase();
        ScoreMethod::ALL
            .into_iter()
            .find(|m| m.name() == key)
            .ok_or_else(|| ModelError::UnknownScoreMethod {
                name: s.to_string(),
                valid: ScoreMethod::ALL.iter().map(|m| m.name()).collect(),
            })
    }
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
        assert_eq!(Vec::<f32>::try_from(&f.view([-1])).unwrap(), [0.5, -1.0, -1.0, -1.0]);
        // Nothing seen: the whole grid at the minimum; everything seen: unchanged.
        let none = Tensor::zeros([2, 2, 1], (Kind::Bool, Device::Cpu));
        assert_eq!(Vec::<f32>::try_from(&floor_unseen(&s, &none).unwrap().view([-1])).unwrap(), [-1.0; 4]);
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

    #[test]
    fn every_name_parses_to_its_variant_and_back() {
        assert_eq!(Unseen::NAMES.map(Unseen::parse), [Some(Unseen::Keep), Some(Unseen::Floor)]);
        assert_eq!([Unseen::Keep.name(), Unseen::Floor.name()], Unseen::NAMES);
        for bad in ["", "Floor", "mask", "drop"] {
            assert_eq!(Unseen::parse(bad), None, "{bad:?}");
        }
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
        let t = Tensor::from_slice(&[0f32, 2.0, 1.0, 2.0, 0.0]).view([5, 1]).repeat([1, 6]);
        let _ = t.get(0).get(0).fill_(2.0);
        let _ = t.get(2).get(0).fill_(2.0);
        let _ = t.get(4).get(0).fill_(2.0);
        let p = Vec::<i64>::try_from(&predicted_classes(&t)).unwrap();
        assert_eq!(p, [0, 1, 1, 1, 1, 1]);
        assert!(predicted_classes(&t).equal(&t.argmax(0, false)));
    }
}

#[cfg(test)]
mod logit_cue_names {
    use super::LogitCue;

    #[test]
    fn every_name_parses_to_its_variant_and_nothing_else_does() {
        assert_eq!(LogitCue::NAMES.map(LogitCue::parse), [Some(LogitCue::Voxel), Some(LogitCue::ClassMean)]);
        for bad in ["", "Voxel", "class_mean", "classmean", "paper"] {
            assert_eq!(LogitCue::parse(bad), None, "{bad:?}");
        }
    }
}
