//! Prototype-Based Contrastive Learning (paper Sec. 3.4, Eqs. 12-14):
//! s_ik = cos(x_i, sg(p_k)), pi_ik = softmax_k(s_ik / tau_cl), L_proto = mean over the
//! non-empty ground-truth voxels S of -log pi_{i, y_i}. Active only after prototype maturity.
//!
//! Departure (documented): the softmax runs over the usable prototypes only, and S is limited to
//! voxels whose ground-truth class has a usable prototype (an uninitialised zero prototype has
//! no direction to contrast against).

use tch::{Kind, Tensor};

use crate::layers::voxel_rows;
use crate::prototypes::PrototypeView;

/// L_proto for features [C, X, Y, Z] and int64 labels [X, Y, Z]; `None` when no voxel
/// qualifies or the prototypes are not mature.
pub fn pbcl_loss(
    features: &Tensor,
    labels: &Tensor,
    protos: &PrototypeView,
    tau_cl: f64,
    classes: i64,
) -> Option<Tensor> {
    if !protos.mature || protos.usable_count() < 2 {
        return None;
    }
    let dev = features.device();
    let y = labels.reshape([-1]);
    let valid = y.ge(1).logical_and(&y.lt(classes));
    let idx = valid.nonzero().squeeze_dim(1);
    if idx.size()[0] == 0 {
        return None;
    }
    let ys = y.index_select(0, &idx) - 1;
    let usable_of_y = protos.usable.index_select(0, &ys);
    let keep = usable_of_y.nonzero().squeeze_dim(1);
    if keep.size()[0] == 0 {
        return None;
    }
    let idx = idx.index_select(0, &keep);
    let ys = ys.index_select(0, &keep);
    let x = voxel_rows(features).index_select(0, &idx); // [M, C]
    let xn = &x
        / x.square()
            .sum_dim_intlist(1, true, Kind::Float)
            .sqrt()
            .clamp_min(1e-12);
    let p = protos.prototypes.detach().to_device(dev); // sg(p)
    let pn = &p
        / p.square()
            .sum_dim_intlist(1, true, Kind::Float)
            .sqrt()
            .clamp_min(1e-12);
    let s = xn.matmul(&pn.tr()) / tau_cl; // Eqs. 12-13
    let s = s.masked_fill(&protos.usable.logical_not().unsqueeze(0), f64::NEG_INFINITY);
    let logp = s.log_softmax(1, Kind::Float);
    Some(-logp.gather(1, &ys.unsqueeze(1), false).mean(Kind::Float)) // Eq. 14
}
