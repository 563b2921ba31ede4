//! The `refine` part (checkpoint prefix `refine`): F_coarse, V and the prototypes -> F'
//! (PGSI- and PGTM-refined coarse features), the auxiliary occupancy logits and I_tail.
//! Paper Sec. 3.4. Runnable alone: build it on `&vs.root() / "refine"` and load the `refine`
//! and `prototypes` tensors.
//!
//! The auxiliary occupancy head g (`refine.aux_head`: 3x3x3 conv, BN, ReLU, 1x1x1 conv to one
//! logit) exists when PGSI or PGTM is on; its BCE loss has weight 0.2. When a module is off, or
//! the prototypes are not mature, its step is the identity.

pub(crate) mod config;
mod pgsi;
mod pgtm;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::config::{ModelConfig, ModuleSwitches};
use crate::error::{Result, shape_error};
use crate::interfaces::{LiftOutput, RefineOutput};
use crate::layers::{ConvBn, conv3d_bias};
use crate::prototypes::PrototypeView;

use pgsi::Pgsi;
use pgtm::{Pgtm, PgtmParams};

/// Auxiliary occupancy head g.
#[derive(Debug)]
struct AuxHead {
    hidden: ConvBn<nn::Conv3D>,
    out: nn::Conv3D,
}

impl AuxHead {
    fn new(p: &nn::Path, c: i64, hidden: i64) -> AuxHead {
        AuxHead {
            hidden: ConvBn::new3d(p / "conv1", p / "bn1", c, hidden, 3, 1),
            out: conv3d_bias(p / "conv2", hidden, 1, 1),
        }
    }

    /// x [1, C, x, y, z] -> logits [x, y, z].
    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        self.out
            .forward(&self.hidden.forward(x, train, true))
            .squeeze_dim(0)
            .squeeze_dim(0)
            .contiguous()
    }
}

/// The refine part.
#[derive(Debug)]
pub struct Refine {
    aux: Option<AuxHead>,
    pgsi: Option<Pgsi>,
    pgtm: Option<Pgtm>,
    occ_threshold: f64,
    grid: [i64; 3],
    channels: i64,
    classes: i64,
    modules: ModuleSwitches,
    device: Device,
}

impl Refine {
    /// Builds the part on `p` (use `&vs.root() / "refine"`).
    pub fn new(p: &nn::Path, cfg: &ModelConfig) -> Result<Refine> {
        cfg.validate()?;
        let r = &cfg.refine;
        let c = cfg.feat_channels;
        let aux = cfg
            .has_aux_head()
            .then(|| AuxHead::new(&(p / "aux_head"), c, r.aux_hidden));
        let pgsi = cfg
            .modules
            .pgsi
            .then(|| Pgsi::new(&(p / "pgsi"), r.alpha_init, r.tau_att));
        let params = PgtmParams {
            eta: r.eta,
            delta: r.delta,
            topk_ratio: r.topk_ratio,
            tau_tail: r.tau_tail,
        };
        let pgtm = cfg.modules.pgtm.then(|| {
            Pgtm::new(
                &(p / "pgtm"),
                c,
                r.psi_hidden,
                cfg.num_classes,
                &cfg.tail_classes,
                params,
            )
        });
        Ok(Refine {
            aux,
            pgsi,
            pgtm,
            occ_threshold: r.occ_threshold,
            grid: cfg.feature_grid,
            channels: c,
            classes: cfg.num_classes,
            modules: cfg.modules,
            device: p.device(),
        })
    }

    fn check(&self, lift: &LiftOutput, protos: &PrototypeView) -> Result<()> {
        let [x, y, z] = self.grid;
        let c = self.channels;
        if lift.coarse.size() != [c, x, y, z] {
            return Err(shape_error(
                "coarse",
                format!("[{c}, {x}, {y}, {z}]"),
                lift.coarse.size(),
            ));
        }
        if lift.visible.size() != [x, y, z] {
            return Err(shape_error(
                "visible",
                format!("[{x}, {y}, {z}]"),
                lift.visible.size(),
            ));
        }
        let k1 = self.classes - 1;
        if protos.prototypes.size() != [k1, c] {
            return Err(shape_error(
                "prototypes",
                format!("[{k1}, {c}]"),
                protos.prototypes.size(),
            ));
        }
        if protos.usable.size() != [k1] {
            return Err(shape_error(
                "prototypes.usable",
                format!("[{k1}]"),
                protos.usable.size(),
            ));
        }
        Ok(())
    }

    /// Forward pass; `train` selects batch-norm batch statistics.
    pub fn forward_t(
        &self,
        lift: &LiftOutput,
        protos: &PrototypeView,
        train: bool,
    ) -> Result<RefineOutput> {
        self.check(lift, protos)?;
        let dev = self.device;
        let coarse = lift.coarse.to_device(dev).to_kind(Kind::Float);
        let visible = lift.visible.to_device(dev).to_kind(Kind::Bool);
        let protos = PrototypeView {
            prototypes: protos
                .prototypes
                .to_device(dev)
                .to_kind(Kind::Float)
                .detach(),
            usable: protos.usable.to_device(dev).to_kind(Kind::Bool),
            mature: protos.mature,
        };
        let n = self.grid.iter().product::<i64>();
        let occupancy_logits = self
            .aux
            .as_ref()
            .map(|g| g.forward(&coarse.unsqueeze(0), train));
        let occupied = match &occupancy_logits {
            Some(l) => l.detach().sigmoid().gt(self.occ_threshold),
            None => Tensor::zeros(self.grid, (Kind::Bool, dev)),
        };
        // Eq. 3.
        let unobserved = occupied.logical_and(&visible.logical_not());
        let use_protos = protos.mature && protos.usable_count() > 0;
        let mut x = coarse.reshape([self.channels, n]);
        if let (Some(pgsi), true) = (&self.pgsi, use_protos) {
            x = pgsi.forward(&x, &unobserved.reshape([n]), &protos);
        }
        let mut tail_indices = Tensor::zeros([0], (Kind::Int64, dev));
        if let (Some(pgtm), true) = (&self.pgtm, use_protos) {
            let proposal = visible.logical_or(&occupied).reshape([n]);
            tail_indices = pgtm.select(&x, &proposal, &protos);
            x = pgtm.inject(&x, &tail_indices, &protos);
        }
        let [gx, gy, gz] = self.grid;
        Ok(RefineOutput {
            features: x.reshape([self.channels, gx, gy, gz]),
            occupancy_logits,
            unobserved,
            tail_indices,
            prototypes_used: use_protos && (self.modules.pgsi || self.modules.pgtm),
        })
    }

    /// Inference forward pass (no gradients, running batch-norm statistics).
    pub fn forward(&self, lift: &LiftOutput, protos: &PrototypeView) -> Result<RefineOutput> {
        tch::no_grad(|| self.forward_t(lift, protos, false))
    }
}
