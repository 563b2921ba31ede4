//! The names of the score options, one enum each, parsed by serde (from `pipeline.toml`) and by
//! clap (from the command line) under the same names. Plain Rust with no libtorch, so the
//! `pipeline.toml` fuzz target parses the real definitions.

use serde::{Deserialize, Serialize};

/// A score by name. The first of [`ScoreOptions::methods`] is the run's primary score
/// (written to `ood/` and evaluated).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    clap::ValueEnum,
)]
pub enum ScoreMethod {
    /// EchoOOD (Eqs. 15-19): the max fusion of its three cues.
    #[serde(rename = "echo")]
    #[value(name = "echo")]
    Echo,
    /// EchoOOD's global prototype cue alone (Eq. 18), with the fusion's empty-voxel rule.
    #[serde(rename = "echo-global")]
    #[value(name = "echo-global")]
    EchoGlobal,
    /// EchoOOD's local prototype cue alone (Eq. 17), with the fusion's empty-voxel rule.
    #[serde(rename = "echo-local-proto")]
    #[value(name = "echo-local-proto")]
    EchoLocalProto,
    /// EchoOOD's local logit cue alone (Eq. 15), with the fusion's empty-voxel rule.
    #[serde(rename = "echo-local-logit")]
    #[value(name = "echo-local-logit")]
    EchoLocalLogit,
    /// 1 - max softmax probability ("Postpro").
    #[serde(rename = "msp")]
    #[value(name = "msp")]
    Msp,
    /// -max logit.
    #[serde(rename = "maxlogit")]
    #[value(name = "maxlogit")]
    MaxLogit,
    /// Softmax entropy (natural log).
    #[serde(rename = "entropy")]
    #[value(name = "entropy")]
    Entropy,
    /// Energy: -logsumexp(L) (temperature 1).
    #[serde(rename = "energy")]
    #[value(name = "energy")]
    Energy,
    /// OccOoD's anomaly score.
    #[serde(rename = "ass")]
    #[value(name = "ass")]
    Ass,
}

impl ScoreMethod {
    /// All methods.
    pub const ALL: [ScoreMethod; 9] = [
        ScoreMethod::Echo,
        ScoreMethod::EchoGlobal,
        ScoreMethod::EchoLocalProto,
        ScoreMethod::EchoLocalLogit,
        ScoreMethod::Msp,
        ScoreMethod::MaxLogit,
        ScoreMethod::Entropy,
        ScoreMethod::Energy,
        ScoreMethod::Ass,
    ];

    /// The method's name (as written in `pipeline.toml`, on the command line and in file
    /// names such as `ood-<name>/`).
    pub fn name(self) -> &'static str {
        match self {
            ScoreMethod::Echo => "echo",
            ScoreMethod::EchoGlobal => "echo-global",
            ScoreMethod::EchoLocalProto => "echo-local-proto",
            ScoreMethod::EchoLocalLogit => "echo-local-logit",
            ScoreMethod::Msp => "msp",
            ScoreMethod::MaxLogit => "maxlogit",
            ScoreMethod::Entropy => "entropy",
            ScoreMethod::Energy => "energy",
            ScoreMethod::Ass => "ass",
        }
    }

    /// Whether the method is EchoOOD or one of its cues (it needs the features and the
    /// prototypes).
    pub fn needs_features(self) -> bool {
        matches!(
            self,
            ScoreMethod::Echo
                | ScoreMethod::EchoGlobal
                | ScoreMethod::EchoLocalProto
                | ScoreMethod::EchoLocalLogit
        )
    }
}

impl std::fmt::Display for ScoreMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no score method.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownScoreMethod {
    /// The name given.
    pub name: String,
}

impl std::fmt::Display for UnknownScoreMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let valid: Vec<&str> = ScoreMethod::ALL.iter().map(|m| m.name()).collect();
        write!(
            f,
            "unknown score method `{}`; valid names: {}",
            self.name,
            valid.join(", ")
        )
    }
}

impl std::error::Error for UnknownScoreMethod {}

impl std::str::FromStr for ScoreMethod {
    type Err = UnknownScoreMethod;
    fn from_str(s: &str) -> Result<ScoreMethod, UnknownScoreMethod> {
        let key = s.trim().to_ascii_lowercase();
        ScoreMethod::ALL
            .into_iter()
            .find(|m| m.name() == key)
            .ok_or_else(|| UnknownScoreMethod {
                name: s.to_string(),
            })
    }
}

/// Which form of EchoOOD's local logit cue (Eq. 15).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum LogitCue {
    /// As released: 1 - cos(l_i, mean(l_i) * 1) per voxel (= 1 - |mu| / sqrt(mu^2 + sigma^2)).
    #[default]
    Voxel,
    /// The paper's Eq. 15 read literally: 1 - cos(l_i, mu_{y_i}) with mu_k the mean logit
    /// vector over Omega_k = { j | y_j = k, gap_j > tau_conf } (the set Eq. 16 defines, the
    /// local prototypes' confident voxels of the cue normalisation; a class with empty Omega_k
    /// has mu = 0, cosine 0, score 1).
    ClassMean,
}

impl LogitCue {
    /// The name in `pipeline.toml` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LogitCue::Voxel => "voxel",
            LogitCue::ClassMean => "class-mean",
        }
    }
}

/// How EchoOOD normalises its three cues before the max fusion (Eq. 19).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum CueNorm {
    /// As released: the global prototype cue min-max over the whole grid, predicted-empty
    /// voxels included (their cosine counts as 0, score 1); the local prototype cue min-max
    /// separately per predicted class; the local logit cue min-max over the whole grid with
    /// predicted-empty voxels at 0; a flat cue kept as it is. The prototype cues take their
    /// classes and confident voxels from the float32 softmax (argmax; 1 - (p1 - p2) < 0.9),
    /// the logit cue and the empty mask from argmax(logits); cosines as torch's.
    #[default]
    Released,
    /// The paper's text (Sec. 3.5, before Eq. 19): "each component score is min-max normalized
    /// to [0, 1] over the scene", the scores being defined for voxels with y_i > 0: each cue
    /// min-max over the frame's predicted-occupied voxels, one range per cue (no per-class
    /// ranges, no empty voxels in the range); predicted-empty voxels 0 in every cue.
    Scene,
}

impl CueNorm {
    /// The name in `pipeline.toml` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CueNorm::Released => "released",
            CueNorm::Scene => "scene",
        }
    }
}

/// What a score map says about voxels the camera did not see in this frame (a product rule,
/// not the paper's method; [`crate::seen`] defines the seen space).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Unseen {
    /// Every voxel keeps its score (EchoOOD and the baselines as published).
    #[default]
    Keep,
    /// Voxels outside the seen space take the grid minimum, as predicted-empty voxels do in
    /// EchoOOD: the map claims nothing where the frame holds no evidence.
    Floor,
}

impl Unseen {
    /// The name in `pipeline.toml` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Unseen::Keep => "keep",
            Unseen::Floor => "floor",
        }
    }
}
