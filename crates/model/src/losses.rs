//! Training losses and their weighted sum (REFERENCE.md section 3):
//! 3 x class-weighted SSC cross-entropy, plus 0.2 x auxiliary occupancy BCE, plus 1 x L_tail
//! (Eq. 11), plus 1 x L_proto (PBCL, Eq. 14, after maturity), plus 1 x sem_scal and 1 x
//! geo_scal (the scene-class affinity losses of the SGN code base, `scal`).
//!
//! SSC class weights as the SSC code bases compute them: w_k = 1 / ln(f_k + 0.001) with f_k
//! the class's voxel COUNT over the training set (not a share: ln of a share < 1 is negative).
//!
//! The weights and the PBCL temperature ([`LossConfig`]; `ModelConfig::loss`, re-exported by
//! [`crate::config`]) are here too, with the checks of their own fields.

use serde::{Deserialize, Serialize};
use tch::{Kind, Reduction, Tensor};

use crate::config::ModelConfig;
use crate::error::{Result, config_error, input_error};
use crate::interfaces::ModelOutputs;
use crate::labels::IGNORE;
use crate::pbcl::pbcl_loss;
use crate::prototypes::PrototypeView;
use crate::scal::{geo_scal_loss, sem_scal_loss};

/// Loss weights (REFERENCE.md section 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// Weight of the class-weighted SSC cross-entropy.
    pub ssc_weight: f64,
    /// Weight of the auxiliary occupancy BCE.
    pub aux_weight: f64,
    /// Weight of L_tail (Eq. 11).
    pub tail_weight: f64,
    /// Weight of L_proto (Eq. 14).
    pub proto_weight: f64,
    /// tau_cl of Eq. 13.
    pub tau_cl: f64,
    /// Weight of the semantic scene-class affinity loss (MonoScene's `sem_scal`, which the SGN
    /// code base ProOOD builds on trains with; weight 1 there). Absent in checkpoints written
    /// before it existed, which were trained without it (0).
    #[serde(default)]
    pub sem_scal_weight: f64,
    /// Weight of the geometric scene-class affinity loss (`geo_scal`; weight 1 in SGN).
    #[serde(default)]
    pub geo_scal_weight: f64,
}

impl LossConfig {
    /// Checks the loss's own fields (errors name them `loss.*`).
    pub(crate) fn validate(&self) -> Result<()> {
        if self.tau_cl.is_nan() || self.tau_cl <= 0.0 {
            return Err(config_error("loss.tau_cl", "must be > 0"));
        }
        for (name, w) in [
            ("loss.ssc_weight", self.ssc_weight),
            ("loss.aux_weight", self.aux_weight),
            ("loss.tail_weight", self.tail_weight),
            ("loss.proto_weight", self.proto_weight),
            ("loss.sem_scal_weight", self.sem_scal_weight),
            ("loss.geo_scal_weight", self.geo_scal_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(config_error(
                    name,
                    format!("must be a finite number >= 0, got {w}"),
                ));
            }
        }
        Ok(())
    }
}

/// SSC cross-entropy class weights.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassWeights(pub Vec<f64>);

impl ClassWeights {
    /// Uniform weights.
    pub fn uniform(classes: i64) -> ClassWeights {
        ClassWeights(vec![1.0; classes as usize])
    }

    /// w_k = 1 / ln(f_k + 0.001) from per-class voxel counts f_k (class 0 = empty included).
    pub fn from_frequencies(counts: &[f64]) -> Result<ClassWeights> {
        let mut w = Vec::with_capacity(counts.len());
        for (k, &f) in counts.iter().enumerate() {
            let l = (f + 0.001).ln();
            if !(f.is_finite() && l > 0.0) {
                return Err(input_error(
                    "class_frequencies",
                    format!(
                        "class {k}: count {f} gives ln(f + 0.001) = {l:.4} <= 0; pass voxel counts (> 1), not shares"
                    ),
                ));
            }
            w.push(1.0 / l);
        }
        Ok(ClassWeights(w))
    }

    fn tensor(&self, device: tch::Device) -> Tensor {
        let v: Vec<f32> = self.0.iter().map(|&x| x as f32).collect();
        Tensor::from_slice(&v).to_device(device)
    }
}

/// Each loss term (scalar tensors, with gradients) and their weighted total.
#[derive(Debug)]
pub struct LossTerms {
    /// SSC cross-entropy (unweighted by the term weight).
    pub ssc: Tensor,
    /// Auxiliary occupancy BCE (0 when the head does not exist).
    pub aux: Tensor,
    /// L_tail (0 when nothing was selected).
    pub tail: Tensor,
    /// L_proto (0 before maturity or with PBCL off).
    pub proto: Tensor,
    /// Semantic scene-class affinity loss (0 when its weight is 0).
    pub sem_scal: Tensor,
    /// Geometric scene-class affinity loss (0 when its weight is 0).
    pub geo_scal: Tensor,
    /// Weighted sum.
    pub total: Tensor,
}

/// Loss values for logging.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LossValues {
    /// SSC cross-entropy.
    pub ssc: f64,
    /// Auxiliary occupancy BCE.
    pub aux: f64,
    /// L_tail.
    pub tail: f64,
    /// L_proto.
    pub proto: f64,
    /// sem_scal.
    pub sem_scal: f64,
    /// geo_scal.
    pub geo_scal: f64,
    /// Weighted total.
    pub total: f64,
}

impl LossTerms {
    /// The values as f64.
    pub fn values(&self) -> LossValues {
        let v = |t: &Tensor| t.detach().to_device(tch::Device::Cpu).double_value(&[]);
        LossValues {
            ssc: v(&self.ssc),
            aux: v(&self.aux),
            tail: v(&self.tail),
            proto: v(&self.proto),
            sem_scal: v(&self.sem_scal),
            geo_scal: v(&self.geo_scal),
            total: v(&self.total),
        }
    }
}

fn zero(device: tch::Device) -> Tensor {
    Tensor::zeros([], (Kind::Float, device))
}

/// All loss terms. `labels` int64 [X, Y, Z] on the label grid, `coarse_labels` int64 [x, y, z]
/// on the feature grid (see `labels::downsample_labels`), `protos` the view used in the pass.
pub fn total_loss(
    cfg: &ModelConfig,
    outputs: &ModelOutputs,
    labels: &Tensor,
    coarse_labels: &Tensor,
    protos: &PrototypeView,
    weights: &ClassWeights,
) -> Result<LossTerms> {
    let dev = outputs.backbone.logits.device();
    let ls = outputs.backbone.logits.size();
    if labels.size() != ls[1..] || labels.kind() != Kind::Int64 {
        return Err(crate::error::shape_error(
            "labels",
            format!("int64 {:?} (the logits' grid)", &ls[1..]),
            labels.size(),
        ));
    }
    if let Some(o) = &outputs.refine.occupancy_logits
        && (coarse_labels.size() != o.size() || coarse_labels.kind() != Kind::Int64)
    {
        return Err(crate::error::shape_error(
            "coarse_labels",
            format!("int64 {:?} (the feature grid)", o.size()),
            coarse_labels.size(),
        ));
    }
    if weights.0.len() as i64 != cfg.num_classes {
        return Err(input_error(
            "class_weights",
            format!(
                "expected {} weights, got {}",
                cfg.num_classes,
                weights.0.len()
            ),
        ));
    }
    // SSC cross-entropy on the label grid, 255 ignored.
    let n_valid = labels
        .ne(IGNORE)
        .to_kind(Kind::Int64)
        .sum(Kind::Int64)
        .int64_value(&[]);
    let ssc = if n_valid > 0 {
        outputs.backbone.logits.unsqueeze(0).cross_entropy_loss(
            &labels.unsqueeze(0),
            Some(weights.tensor(dev)),
            Reduction::Mean,
            IGNORE,
            0.0,
        )
    } else {
        zero(dev)
    };
    // Auxiliary occupancy BCE on the feature grid: occupied = 1..K-1, 255 ignored.
    let aux = match &outputs.refine.occupancy_logits {
        Some(logits) => {
            let known = coarse_labels.ne(IGNORE).to_kind(Kind::Float);
            let target = coarse_labels
                .ge(1)
                .logical_and(&coarse_labels.lt(cfg.num_classes))
                .to_kind(Kind::Float);
            let n = known.sum(Kind::Float);
            let per = logits.binary_cross_entropy_with_logits::<Tensor>(
                &target,
                None,
                None,
                Reduction::None,
            );
            (per * &known).sum(Kind::Float) / n.clamp_min(1.0)
        }
        None => zero(dev),
    };
    // Eq. 11 on the selected voxels (coarse labels), 255 ignored.
    let idx = &outputs.backbone.tail_indices;
    let tail = if idx.size()[0] > 0 {
        let y = coarse_labels.reshape([-1]).index_select(0, idx);
        let n = y
            .ne(IGNORE)
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[]);
        if n > 0 {
            outputs.backbone.tail_logits.cross_entropy_loss::<Tensor>(
                &y,
                None,
                Reduction::Mean,
                IGNORE,
                0.0,
            )
        } else {
            zero(dev)
        }
    } else {
        zero(dev)
    };
    let proto = if cfg.modules.pbcl {
        pbcl_loss(
            &outputs.backbone.features,
            labels,
            protos,
            cfg.loss.tau_cl,
            cfg.num_classes,
        )
        .unwrap_or_else(|| zero(dev))
    } else {
        zero(dev)
    };
    let l = &cfg.loss;
    let logits = &outputs.backbone.logits;
    let scal = |weight: f64, f: fn(&Tensor, &Tensor) -> Option<Tensor>| {
        if weight > 0.0 {
            f(logits, labels).unwrap_or_else(|| zero(dev))
        } else {
            zero(dev)
        }
    };
    let sem_scal = scal(l.sem_scal_weight, sem_scal_loss);
    let geo_scal = scal(l.geo_scal_weight, geo_scal_loss);
    let total = &ssc * l.ssc_weight
        + &aux * l.aux_weight
        + &tail * l.tail_weight
        + &proto * l.proto_weight
        + &sem_scal * l.sem_scal_weight
        + &geo_scal * l.geo_scal_weight;
    Ok(LossTerms {
        ssc,
        aux,
        tail,
        proto,
        sem_scal,
        geo_scal,
        total,
    })
}
