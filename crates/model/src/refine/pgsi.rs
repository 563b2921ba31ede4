//! Prototype-Guided Semantic Imputation (paper Sec. 3.4, Eqs. 3-5).
//!
//! U = { i | sigmoid(g(x_i)) > theta, i not in V } (Eq. 3). For i in U:
//! a_ik = softmax_k(-||x_i - p_k||^2 / tau_att) over the usable (mature) prototypes (Eq. 4),
//! x~_i = x_i + alpha * sum_k a_ik p_k (Eq. 5), alpha learnable (`refine.pgsi.alpha`,
//! initialised to 0.2). Prototypes are buffers (no gradient); gradients reach x through the
//! attention and alpha. Computed densely over all voxels and masked by U.

use tch::nn;
use tch::{Kind, Tensor};

use crate::prototypes::PrototypeView;

/// The PGSI module: only the residual weight alpha is learnable.
#[derive(Debug)]
pub(crate) struct Pgsi {
    alpha: Tensor,
    tau_att: f64,
}

impl Pgsi {
    pub(crate) fn new(p: &nn::Path, alpha_init: f64, tau_att: f64) -> Pgsi {
        Pgsi {
            alpha: p.var("alpha", &[1], nn::Init::Const(alpha_init)),
            tau_att,
        }
    }

    /// x [C, N] (channel-first flat), unobserved bool [N] -> x~ [C, N].
    pub(crate) fn forward(
        &self,
        x: &Tensor,
        unobserved: &Tensor,
        protos: &PrototypeView,
    ) -> Tensor {
        let p = &protos.prototypes; // [K-1, C]
        let xt = x.tr(); // [N, C]
        // Eq. 4: squared distances ||x||^2 - 2 x.p + ||p||^2, non-usable prototypes masked out.
        let d2 = xt.square().sum_dim_intlist(1, true, Kind::Float) - xt.matmul(&p.tr()) * 2.0
            + p.square()
                .sum_dim_intlist(1, false, Kind::Float)
                .unsqueeze(0);
        let logits = (d2 * (-1.0 / self.tau_att))
            .masked_fill(&protos.usable.logical_not().unsqueeze(0), f64::NEG_INFINITY);
        let a = logits.softmax(1, Kind::Float); // [N, K-1]
        let imputed = a.matmul(p); // [N, C]
        let mask = unobserved.to_kind(Kind::Float).unsqueeze(1);
        // Eq. 5.
        x + (imputed * mask * &self.alpha).tr()
    }
}
