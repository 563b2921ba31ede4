//! The one scoring function of a frame, [`score_frame`]: the network's predicted classes, the
//! depth-conflict rule (when on), every score of the options (EchoOOD's components computed
//! once for all of its forms), then the unseen-space floor (when on). The pipeline's score
//! stage, `proood score`, `proood ablate` and the training validation all call it, so the
//! sequence lives here only.

use tch::Tensor;

use super::echo_ood::{EchoPart, echo_ood_components_with};
use super::{
    ScoreMethod, ScoreOptions, floor_unseen, occupy_depth_conflicts, predicted_classes, score,
};
use crate::error::{Result, input_error};

/// What [`score_frame`] scores: every tensor unbatched, on one device.
#[derive(Debug, Clone, Copy)]
pub struct ScoreInputs<'a> {
    /// SSC logits [K, X, Y, Z].
    pub logits: &'a Tensor,
    /// Their arg-max, int64 [X, Y, Z] (ties to the lowest class), when the caller has it
    /// ([`crate::ScoringOutputs::classes`]); computed here otherwise.
    pub classes: Option<&'a Tensor>,
    /// Refined features [C, X, Y, Z] (EchoOOD and its cues).
    pub features: Option<&'a Tensor>,
    /// Global prototypes [K-1, C], a zero row for a class without one (EchoOOD and its cues).
    pub prototypes: Option<&'a Tensor>,
    /// Depth points per label voxel, uint8 [X, Y, Z] (the depth-conflict rule).
    pub hits: Option<&'a Tensor>,
    /// The frame's seen space, bool [X, Y, Z] (the unseen-space floor).
    pub seen: Option<&'a Tensor>,
    /// Edge of a label voxel, metres (the depth-conflict rule's height).
    pub voxel_size: f64,
}

/// One frame scored.
#[derive(Debug)]
pub struct ScoredFrame {
    /// The network's predicted classes, int64 [X, Y, Z] (what is written and evaluated).
    pub classes: Tensor,
    /// Every score of [`ScoreOptions::methods`], in that order, float32 [X, Y, Z].
    pub scores: Vec<(ScoreMethod, Tensor)>,
    /// The logits the scores saw, when the depth-conflict rule changed them.
    scored_logits: Option<Tensor>,
    /// The network's softmax, when EchoOOD computed it from the network's own logits.
    probs: Option<Tensor>,
}

impl ScoredFrame {
    /// The primary score (the first method's).
    pub fn primary(&self) -> &Tensor {
        &self.scores[0].1
    }

    /// The float32 softmax of the network's logits over the classes, [K, X, Y, Z]: EchoOOD's
    /// when it computed it from them (no depth-conflict rule changed them), else computed
    /// here; the same values either way.
    pub fn take_probs(&mut self, logits: &Tensor) -> Tensor {
        self.probs
            .take()
            .unwrap_or_else(|| logits.softmax(0, tch::Kind::Float))
    }

    /// The classes the scores saw, int64 [X, Y, Z], when the depth-conflict rule is on (the
    /// network's classes with the rule's voxels occupied); computed on demand.
    pub fn scored_classes(&self) -> Option<Tensor> {
        self.scored_logits.as_ref().map(predicted_classes)
    }
}

/// Scores one frame under `opts` (see the module docs). The inputs each option needs must be
/// given: features and prototypes for EchoOOD, the hits for the depth-conflict rule, the seen
/// space for the floor; a missing one is an error naming it.
pub fn score_frame(inputs: &ScoreInputs<'_>, opts: &ScoreOptions) -> Result<ScoredFrame> {
    tch::no_grad(|| {
        let classes = match inputs.classes {
            Some(c) => {
                let grid = &inputs.logits.size()[1..];
                if c.size() != grid || c.kind() != tch::Kind::Int64 {
                    return Err(input_error(
                        "classes",
                        format!(
                            "the logits' arg-max must be int64 {grid:?}, got {:?} {:?}",
                            c.kind(),
                            c.size()
                        ),
                    ));
                }
                c.shallow_clone()
            }
            None => predicted_classes(inputs.logits),
        };
        let rule = opts.depth_conflict_rule(inputs.voxel_size);
        let scored_logits = if rule.is_on() {
            let hits = inputs.hits.ok_or_else(|| {
                input_error(
                    "label_hits",
                    "the depth-conflict rule needs the depth points per label voxel",
                )
            })?;
            Some(occupy_depth_conflicts(inputs.logits, &classes, hits, &rule)?.0)
        } else {
            None
        };
        let logits = scored_logits.as_ref().unwrap_or(inputs.logits);
        let seen = match (opts.needs_seen(), inputs.seen) {
            (false, _) => None,
            (true, Some(s)) => Some(s),
            (true, None) => {
                return Err(input_error(
                    "seen",
                    "the unseen-space floor needs the frame's seen space",
                ));
            }
        };
        let components = if opts.needs_features() {
            let f = inputs
                .features
                .ok_or_else(|| input_error("features", "EchoOOD needs the refined features"))?;
            let p = inputs
                .prototypes
                .ok_or_else(|| input_error("prototypes", "EchoOOD needs the global prototypes"))?;
            // The network's classes are the arg-max EchoOOD needs unless the rule changed the logits.
            let predicted = if scored_logits.is_none() {
                Some(&classes)
            } else {
                None
            };
            Some(echo_ood_components_with(logits, f, p, opts, predicted)?)
        } else {
            None
        };
        let probs = match &components {
            Some(c) if scored_logits.is_none() => c.probs.as_ref().map(Tensor::shallow_clone),
            _ => None,
        };
        let mut scores = Vec::with_capacity(opts.methods.len());
        for &m in &opts.methods {
            let part = match m {
                ScoreMethod::Echo => Some(EchoPart::Fused),
                ScoreMethod::EchoGlobal => Some(EchoPart::Global),
                ScoreMethod::EchoLocalProto => Some(EchoPart::LocalProto),
                ScoreMethod::EchoLocalLogit => Some(EchoPart::LocalLogit),
                _ => None,
            };
            let mut s = match (part, &components) {
                (Some(part), Some(c)) => c.part(part),
                _ => score(m, logits, None, None, opts)?,
            };
            if let Some(seen) = seen {
                s = floor_unseen(&s, seen)?;
            }
            scores.push((m, s));
        }
        if scores.is_empty() {
            return Err(input_error("methods", "no score to compute"));
        }
        Ok(ScoredFrame {
            classes,
            scores,
            scored_logits,
            probs,
        })
    })
}
