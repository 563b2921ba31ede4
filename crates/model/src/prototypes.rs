//! Global class-wise EMA prototypes (paper Sec. 3.3, Eq. 1) and their maturity gate (Eq. 2
//! and the released code's rule, REFERENCE.md section 3). Checkpoint prefix `prototypes`.
//!
//! Buffers (part of the checkpoint, never trained by gradients):
//! - `prototypes.global` [K-1, C]: p^g_k for classes 1..K-1 (row k-1), zero until initialised;
//! - `prototypes.initialised` [K-1]: 1 once the class has been observed;
//! - `prototypes.quality` [K-1]: EMA of q_k = 1 / (sigma_k^2 + eps), 0 until first measured;
//! - `prototypes.step` [1] int64: number of `update` calls (training steps) so far.
//!
//! Update (Eq. 1), from ground-truth voxels of F_refined with stop-gradient, classes 1..K-1
//! (0 = empty and 255 = ignore excluded): m_k = batch mean; the first observation sets p = m,
//! later ones p <- p + beta (m - p); absent classes are skipped. Updates are applied from step
//! `ema_start_step` on. sigma_k^2 is the batch's intra-class variance (mean over channels of
//! the per-channel population variance); q is measured only when the class has >= n_min voxels
//! in the batch: the first measurement sets q, later ones q <- 0.9 q + 0.1 q_new.
//!
//! Gate: prototypes are used (PGSI, PGTM, PBCL; not EchoOOD's global score, which takes
//! every initialised prototype as the released code does) only when
//! step >= t_warm, at least `min_initialised_ratio` of the classes are initialised and the
//! mean quality over initialised classes >= `min_quality`; then class k is usable when it is
//! initialised and its own quality >= `min_quality` (the paper's per-class gate q_k > theta;
//! its batch count condition |Omega_k| >= n_min is applied when q is measured, because at
//! inference there is no batch).
//!
//! Their configuration ([`PrototypeConfig`]; `ModelConfig::prototypes`, re-exported by
//! [`crate::config`]) is here too, with the checks of its own fields.

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Kind, Tensor};

use crate::config::ModelConfig;
use crate::error::{Result, config_error, input_error, shape_error};
use crate::layers::voxel_rows;

/// Global EMA prototypes (Eq. 1) and the maturity gate (Eq. 2 and the released code's rule).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrototypeConfig {
    /// EMA momentum beta of Eq. 1.
    pub beta: f64,
    /// Training step from which EMA updates are applied (released code: 500).
    pub ema_start_step: i64,
    /// t_warm: step from which prototypes may be used (SGN: 750).
    pub warmup_steps: i64,
    /// Fraction of non-empty classes whose prototype must be initialised (released: 0.7).
    pub min_initialised_ratio: f64,
    /// Minimum mean quality over initialised prototypes, and per class (released: 0.3).
    pub min_quality: f64,
    /// Weight of the old quality in its EMA (0.9 old + 0.1 new).
    pub quality_momentum: f64,
    /// n_min: minimum GT voxels of a class in a batch for its quality to be measured.
    pub min_voxels: i64,
    /// epsilon of q = 1 / (variance + epsilon).
    pub variance_eps: f64,
}

impl PrototypeConfig {
    /// Checks the prototypes' own fields (errors name them `prototypes.*`).
    pub(crate) fn validate(&self) -> Result<()> {
        if !(self.beta > 0.0 && self.beta <= 1.0) {
            return Err(config_error("prototypes.beta", "must be in (0, 1]"));
        }
        if !(self.quality_momentum >= 0.0 && self.quality_momentum < 1.0) {
            return Err(config_error(
                "prototypes.quality_momentum",
                "must be in [0, 1)",
            ));
        }
        if self.variance_eps.is_nan() || self.variance_eps <= 0.0 {
            return Err(config_error("prototypes.variance_eps", "must be > 0"));
        }
        let q = self.min_quality;
        if !(q.is_finite() && q >= 0.0) {
            return Err(config_error(
                "prototypes.min_quality",
                format!("must be a finite number >= 0, got {q}"),
            ));
        }
        Ok(())
    }
}

/// The prototype buffers and their update rule.
#[derive(Debug)]
pub struct Prototypes {
    global: Tensor,
    initialised: Tensor,
    quality: Tensor,
    step: Tensor,
    cfg: PrototypeConfig,
    classes: i64,
    channels: i64,
}

/// What the refinement and the losses see of the prototypes in one pass.
#[derive(Debug)]
pub struct PrototypeView {
    /// p^g [K-1, C] (detached).
    pub prototypes: Tensor,
    /// Usable classes: bool [K-1] (all false when not mature).
    pub usable: Tensor,
    /// The global gate.
    pub mature: bool,
}

impl PrototypeView {
    /// A view with no usable prototype (for running the parts without prototypes).
    pub fn unusable(classes: i64, channels: i64, device: tch::Device) -> PrototypeView {
        PrototypeView {
            prototypes: Tensor::zeros([classes - 1, channels], (Kind::Float, device)),
            usable: Tensor::zeros([classes - 1], (Kind::Bool, device)),
            mature: false,
        }
    }

    /// Number of usable prototypes.
    pub fn usable_count(&self) -> i64 {
        self.usable
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[])
    }
}

/// Counts of one update, for logging and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateReport {
    /// Whether the EMA was applied (step >= ema_start_step).
    pub applied: bool,
    /// Voxels per class 1..K-1 in the batch.
    pub counts: Vec<i64>,
}

impl Prototypes {
    /// Creates zeroed buffers on `p` (use `&vs.root() / "prototypes"`).
    pub fn new(p: &nn::Path, cfg: &ModelConfig) -> Result<Prototypes> {
        cfg.validate()?;
        let k1 = cfg.num_classes - 1;
        let c = cfg.feat_channels;
        let dev = p.device();
        Ok(Prototypes {
            global: p.zeros_no_train("global", &[k1, c]),
            initialised: p.zeros_no_train("initialised", &[k1]),
            quality: p.zeros_no_train("quality", &[k1]),
            step: p.add("step", Tensor::zeros([1], (Kind::Int64, dev)), false),
            cfg: cfg.prototypes.clone(),
            classes: cfg.num_classes,
            channels: c,
        })
    }

    /// Number of `update` calls so far.
    pub fn step(&self) -> i64 {
        self.step.f_int64_value(&[0]).unwrap_or(0)
    }

    /// p^g [K-1, C] (a detached copy).
    pub fn global(&self) -> Tensor {
        self.global.detach().copy()
    }

    /// Initialised flags [K-1] (float 0/1).
    pub fn initialised(&self) -> Tensor {
        self.initialised.detach().copy()
    }

    /// Quality EMA [K-1].
    pub fn quality(&self) -> Tensor {
        self.quality.detach().copy()
    }

    /// Fraction of classes initialised and mean quality over initialised classes.
    pub fn statistics(&self) -> (f64, f64) {
        let init = self.initialised.gt(0.5);
        let n_init = init.to_kind(Kind::Float).sum(Kind::Float).double_value(&[]);
        let ratio = n_init / (self.classes - 1) as f64;
        let mean_q = if n_init > 0.0 {
            (&self.quality * init.to_kind(Kind::Float))
                .sum(Kind::Float)
                .double_value(&[])
                / n_init
        } else {
            0.0
        };
        (ratio, mean_q)
    }

    /// The global gate (Eq. 2 with the released code's ratio/quality rule).
    pub fn is_mature(&self) -> bool {
        if self.step() < self.cfg.warmup_steps {
            return false;
        }
        let (ratio, mean_q) = self.statistics();
        ratio >= self.cfg.min_initialised_ratio && mean_q >= self.cfg.min_quality
    }

    /// The view used by the refinement and the losses in one pass.
    pub fn view(&self) -> PrototypeView {
        let mature = self.is_mature();
        let usable = if mature {
            self.initialised
                .gt(0.5)
                .logical_and(&self.quality.ge(self.cfg.min_quality))
        } else {
            Tensor::zeros([self.classes - 1], (Kind::Bool, self.global.device()))
        };
        PrototypeView {
            prototypes: self.global.detach().copy(),
            usable,
            mature,
        }
    }

    /// Prototypes for EchoOOD's global score, as released (REFERENCE.md section 4): every
    /// initialised row, zero rows for the classes never observed (zero = no prototype, score 1
    /// before normalisation). The maturity gate is not applied here: the released scoring
    /// has none, and with a quality threshold the features' scale does not suit, a gated-out
    /// class scores 1 in every voxel (models/README.md, "The quality gate").
    pub fn for_scoring(&self) -> Tensor {
        self.global.detach() * self.initialised.gt(0.5).to_kind(Kind::Float).unsqueeze(1)
    }

    /// Eq. 1: one EMA step from ground-truth voxels. `features` [C, X, Y, Z] (any grad state;
    /// detached here), `labels` int [X, Y, Z] with 0 = empty, 255 = ignore.
    pub fn update(&mut self, features: &Tensor, labels: &Tensor) -> Result<UpdateReport> {
        let fs = features.size();
        if fs.len() != 4 || fs[0] != self.channels {
            return Err(shape_error(
                "features",
                format!("[{}, X, Y, Z]", self.channels),
                fs,
            ));
        }
        if labels.size() != fs[1..] {
            return Err(shape_error(
                "labels",
                format!("{:?} (the features' grid)", &fs[1..]),
                labels.size(),
            ));
        }
        if !matches!(
            labels.kind(),
            Kind::Int64 | Kind::Int | Kind::Uint8 | Kind::Int16 | Kind::Int8
        ) {
            return Err(input_error(
                "labels",
                format!("integer labels expected, got {:?}", labels.kind()),
            ));
        }
        let step = self.step();
        let k1 = self.classes - 1;
        let out = tch::no_grad(|| {
            let dev = self.global.device();
            let x = voxel_rows(&features.detach().to_device(dev).to_kind(Kind::Float));
            let y = labels.to_device(dev).to_kind(Kind::Int64).reshape([-1]);
            let valid = y.ge(1).logical_and(&y.lt(self.classes));
            let idx = valid.nonzero().squeeze_dim(1);
            let xs = x.index_select(0, &idx);
            let ys = y.index_select(0, &idx) - 1;
            let ones = Tensor::ones([ys.size()[0]], (Kind::Float, dev));
            let counts = Tensor::zeros([k1], (Kind::Float, dev)).index_add(0, &ys, &ones);
            let count_vec: Vec<i64> = Vec::<f32>::try_from(&counts)
                .unwrap_or_default()
                .iter()
                .map(|&c| c as i64)
                .collect();
            if step < self.cfg.ema_start_step {
                return UpdateReport {
                    applied: false,
                    counts: count_vec,
                };
            }
            let sums =
                Tensor::zeros([k1, self.channels], (Kind::Float, dev)).index_add(0, &ys, &xs);
            let mean = sums / counts.clamp_min(1.0).unsqueeze(1);
            let present = counts.gt(0.0);
            let init = self.initialised.gt(0.5);
            let first = present.logical_and(&init.logical_not()).unsqueeze(1);
            let later = present.logical_and(&init).unsqueeze(1);
            let ema = &self.global + (&mean - &self.global) * self.cfg.beta;
            let new_global = mean.where_self(&first, &ema.where_self(&later, &self.global));
            // Intra-class variance against the batch mean, mean over channels.
            let diff = &xs - mean.index_select(0, &ys);
            let sq = diff.square().mean_dim(1, false, Kind::Float);
            let var = Tensor::zeros([k1], (Kind::Float, dev)).index_add(0, &ys, &sq)
                / counts.clamp_min(1.0);
            let q_new = (var + self.cfg.variance_eps).reciprocal();
            let measured = counts.ge(self.cfg.min_voxels as f64);
            let m = self.cfg.quality_momentum;
            let q_ema = &self.quality * m + &q_new * (1.0 - m);
            let q_upd = q_ema.where_self(&self.quality.gt(0.0), &q_new);
            let new_quality = q_upd.where_self(&measured, &self.quality);
            let new_init = init.logical_or(&present).to_kind(Kind::Float);
            self.global.copy_(&new_global);
            self.quality.copy_(&new_quality);
            self.initialised.copy_(&new_init);
            UpdateReport {
                applied: true,
                counts: count_vec,
            }
        });
        tch::no_grad(|| {
            let _ = self.step.fill_(step + 1);
        });
        Ok(out)
    }
}
