//! The score options as one typed value ([`ScoreOptions`]): which scores, EchoOOD's form, and
//! the product's two rules (the unseen-space floor, the depth-conflict rule). Every enum
//! ([`super::names`]) is parsed once, by serde from `pipeline.toml` and by clap from the
//! command line, under the same names; nothing downstream parses a string again.

use serde::{Deserialize, Serialize};

use super::depth_conflict::{DepthConflict, SEMANTIC_KITTI_GROUND};
pub use super::names::{CueNorm, LogitCue, ScoreMethod, Unseen};

/// The depth-conflict rule's default height above the ground, metres (four 0.2 m voxels).
pub const DEFAULT_DEPTH_CONFLICT_HEIGHT: f64 = 0.8;

/// The depth points of the demo's depth-conflict rule.
pub const DEMO_DEPTH_CONFLICT: u8 = 5;

/// Every option of the scores, carried typed from `pipeline.toml` and the command line to the
/// score stage ([`super::score_frame`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoreOptions {
    /// The scores, the primary one first (written to `ood/` and evaluated; the others to
    /// `ood-<method>/`).
    pub methods: Vec<ScoreMethod>,
    /// Form of EchoOOD's local logit cue.
    pub logit_cue: LogitCue,
    /// EchoOOD's normalisation of its cues.
    pub cue_norm: CueNorm,
    /// tau_conf of Eq. 16 (softmax top-2 gap above which a voxel builds local prototypes;
    /// `CueNorm::Released` tests it as released, 1 - (p1 - p2) < 1 - tau_conf in float32).
    pub tau_conf: f64,
    /// ASS: classes scored with the logit cue (SemanticKITTI instance classes 1..8); other
    /// non-empty classes use the entropy cue.
    pub ass_instance_classes: Vec<i64>,
    /// Baselines (msp, maxlogit, entropy, energy): set predicted-empty voxels to the grid
    /// minimum taken before that assignment, as EchoOOD does. Off: plain per-voxel scores.
    pub baseline_empty_to_min: bool,
    /// What the maps say about voxels the camera did not see (needs the frame's seen space).
    pub unseen: Unseen,
    /// Metres behind the depth surface still counted as seen ([`crate::seen::seen_space`]).
    pub unseen_margin: f64,
    /// The depth-conflict rule ([`DepthConflict`]): the depth points a predicted-empty voxel
    /// just above the ground must hold to be scored as occupied; 0 = off (as published).
    pub depth_conflict: u8,
    /// The rule's highest voxel above the column's ground, in metres.
    pub depth_conflict_height: f64,
    /// The classes the rule counts as ground.
    pub ground_classes: Vec<i64>,
}

impl Default for ScoreOptions {
    fn default() -> Self {
        ScoreOptions {
            methods: vec![ScoreMethod::Echo],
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

/// A score option that cannot be used, with the field, the value and the fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {problem}; {fix}")]
pub struct ScoreOptionError {
    /// The option (`methods`, `unseen_margin`, `depth_conflict_height`).
    pub field: &'static str,
    /// Its value as given.
    pub value: String,
    /// What is wrong.
    pub problem: String,
    /// How to fix it.
    pub fix: String,
}

impl ScoreOptions {
    /// The demo's options: EchoOOD with the paper's logit cue, the unseen space floored and the
    /// depth conflicts of [`DEMO_DEPTH_CONFLICT`] points scored as occupied.
    pub fn demo() -> ScoreOptions {
        ScoreOptions {
            logit_cue: LogitCue::ClassMean,
            unseen: Unseen::Floor,
            depth_conflict: DEMO_DEPTH_CONFLICT,
            ..ScoreOptions::default()
        }
    }

    /// The primary score.
    pub fn primary(&self) -> ScoreMethod {
        self.methods.first().copied().unwrap_or(ScoreMethod::Echo)
    }

    /// Whether any score needs the features and the prototypes.
    pub fn needs_features(&self) -> bool {
        self.methods.iter().any(|m| m.needs_features())
    }

    /// Whether the scores need the frame's seen space.
    pub fn needs_seen(&self) -> bool {
        self.unseen == Unseen::Floor
    }

    /// Whether the scores need the depth points per label voxel (the depth-conflict rule).
    pub fn needs_hits(&self) -> bool {
        self.depth_conflict > 0
    }

    /// The depth-conflict rule of these options on a grid of `voxel_size` metres.
    pub fn depth_conflict_rule(&self, voxel_size: f64) -> DepthConflict {
        DepthConflict {
            min_points: self.depth_conflict,
            max_voxels: (self.depth_conflict_height / voxel_size + 1e-6).floor() as i64,
            ground_classes: self.ground_classes.clone(),
        }
    }

    /// Checks the options on a grid of `voxel_size` metres.
    pub fn validate(&self, voxel_size: f64) -> std::result::Result<(), ScoreOptionError> {
        let names = || {
            self.methods
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if self.methods.is_empty() {
            return Err(ScoreOptionError {
                field: "methods",
                value: "[]".into(),
                problem: "no score".into(),
                fix: "give at least one, e.g. [\"echo\"]".into(),
            });
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(d) = self.methods.iter().find(|m| !seen.insert(**m)) {
            return Err(ScoreOptionError {
                field: "methods",
                value: format!("[{}]", names()),
                problem: format!("{d} is listed twice"),
                fix: "list every score once".into(),
            });
        }
        if !(self.unseen_margin.is_finite() && self.unseen_margin >= 0.0) {
            return Err(ScoreOptionError {
                field: "unseen_margin",
                value: self.unseen_margin.to_string(),
                problem: "not a depth".into(),
                fix: "give metres >= 0, e.g. 1.2".into(),
            });
        }
        if !DepthConflict::height_is_valid(self.depth_conflict_height, voxel_size) {
            return Err(ScoreOptionError {
                field: "depth_conflict_height",
                value: self.depth_conflict_height.to_string(),
                problem: format!("below one voxel ({voxel_size} m)"),
                fix: "give a height of at least one voxel, e.g. 0.8".into(),
            });
        }
        if !(self.tau_conf.is_finite() && (0.0..1.0).contains(&self.tau_conf)) {
            return Err(ScoreOptionError {
                field: "tau_conf",
                value: self.tau_conf.to_string(),
                problem: "outside [0, 1)".into(),
                fix: "give a softmax gap, e.g. 0.1".into(),
            });
        }
        Ok(())
    }

    /// What the run records of these options (MCAP metadata, reports): name -> value.
    pub fn describe(&self) -> Vec<(&'static str, String)> {
        vec![
            (
                "score_methods",
                self.methods
                    .iter()
                    .map(|m| m.name())
                    .collect::<Vec<_>>()
                    .join(","),
            ),
            ("logit_cue", self.logit_cue.name().to_owned()),
            ("cue_norm", self.cue_norm.name().to_owned()),
            ("unseen", self.unseen.name().to_owned()),
            ("unseen_margin_m", self.unseen_margin.to_string()),
            ("depth_conflict", self.depth_conflict.to_string()),
            (
                "depth_conflict_height_m",
                self.depth_conflict_height.to_string(),
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_round_trips_through_serde_clap_and_from_str() {
        use clap::ValueEnum;
        for m in ScoreMethod::ALL {
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(json, format!("\"{}\"", m.name()));
            assert_eq!(serde_json::from_str::<ScoreMethod>(&json).unwrap(), m);
            assert_eq!(ScoreMethod::from_str(m.name(), false).unwrap(), m);
            assert_eq!(m.name().parse::<ScoreMethod>().unwrap(), m);
        }
        for (c, n) in [
            (LogitCue::Voxel, "voxel"),
            (LogitCue::ClassMean, "class-mean"),
        ] {
            assert_eq!(serde_json::to_string(&c).unwrap(), format!("\"{n}\""));
            assert_eq!(LogitCue::from_str(n, false).unwrap(), c);
            assert_eq!(c.name(), n);
        }
        for (c, n) in [(CueNorm::Released, "released"), (CueNorm::Scene, "scene")] {
            assert_eq!(serde_json::to_string(&c).unwrap(), format!("\"{n}\""));
            assert_eq!(c.name(), n);
        }
        for (c, n) in [(Unseen::Keep, "keep"), (Unseen::Floor, "floor")] {
            assert_eq!(serde_json::to_string(&c).unwrap(), format!("\"{n}\""));
            assert_eq!(c.name(), n);
        }
        for bad in ["", "Voxel", "class_mean", "paper"] {
            assert!(
                serde_json::from_str::<LogitCue>(&format!("\"{bad}\"")).is_err(),
                "{bad:?}"
            );
        }
        assert!("echoo".parse::<ScoreMethod>().is_err());
    }

    #[test]
    fn bad_options_name_the_field_and_the_fix() {
        let ok = ScoreOptions::default();
        ok.validate(0.2).unwrap();
        ScoreOptions::demo().validate(0.2).unwrap();
        let e = ScoreOptions {
            methods: vec![],
            ..ok.clone()
        }
        .validate(0.2)
        .unwrap_err();
        assert_eq!(e.field, "methods");
        let e = ScoreOptions {
            methods: vec![ScoreMethod::Msp, ScoreMethod::Msp],
            ..ok.clone()
        }
        .validate(0.2)
        .unwrap_err();
        assert!(e.to_string().contains("msp is listed twice"), "{e}");
        let e = ScoreOptions {
            unseen_margin: -1.0,
            ..ok.clone()
        }
        .validate(0.2)
        .unwrap_err();
        assert_eq!(e.field, "unseen_margin");
        let e = ScoreOptions {
            depth_conflict_height: 0.1,
            ..ok.clone()
        }
        .validate(0.2)
        .unwrap_err();
        assert!(e.to_string().contains("one voxel (0.2 m)"), "{e}");
    }
}
