//! Prototype-Guided Tail Mining (paper Sec. 3.4, Eqs. 6-10).
//!
//! s_ik = cos(x~_i, p_k) with L2-normalised features and prototypes (Eqs. 6-7; prototype norm
//! floored at 1e-12). Candidates: max over usable tail classes of s_ik > eta and
//! Delta_i = top1 - top2 of s_i over all usable classes > delta; I_tail = the K_top candidates
//! with the highest tail similarity (Eq. 8), K_top = ceil(topk_ratio * |proposal|) where the
//! proposal set is V united with the voxels predicted occupied by g (the paper's "proposal
//! voxels"; candidates are restricted to it). For i in I_tail: w_ik = softmax over usable tail
//! classes of s_ik / tau_tail (Eq. 9) and x~_i += psi(sum_k w_ik p_k) (Eq. 10), psi =
//! Linear(C, h) - ReLU - Linear(h, C) on `refine.pgtm.psi.fc1/fc2`. Needs >= 2 usable
//! prototypes (for the margin) and >= 1 usable tail prototype, otherwise nothing is selected.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::prototypes::PrototypeView;

/// Thresholds of Eqs. 8-9.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PgtmParams {
    pub(crate) eta: f64,
    pub(crate) delta: f64,
    pub(crate) topk_ratio: f64,
    pub(crate) tau_tail: f64,
}

/// The PGTM module (psi is its only learnable part).
#[derive(Debug)]
pub(crate) struct Pgtm {
    fc1: nn::Linear,
    fc2: nn::Linear,
    tail_mask: Tensor,
    params: PgtmParams,
}

impl Pgtm {
    /// `tail_classes`: training ids in 1..K-1.
    pub(crate) fn new(
        p: &nn::Path,
        c: i64,
        hidden: i64,
        classes: i64,
        tail_classes: &[i64],
        params: PgtmParams,
    ) -> Pgtm {
        let psi = p / "psi";
        let mut mask = vec![false; (classes - 1) as usize];
        for &t in tail_classes {
            mask[(t - 1) as usize] = true;
        }
        let tail_mask = Tensor::from_slice(&mask).to_device(p.device());
        Pgtm {
            fc1: nn::linear(&psi / "fc1", c, hidden, Default::default()),
            fc2: nn::linear(&psi / "fc2", hidden, c, Default::default()),
            tail_mask,
            params,
        }
    }

    /// Eq. 8: selected flat indices (int64 [n]) from x~ [C, N] and the proposal mask [N].
    pub(crate) fn select(&self, x: &Tensor, proposal: &Tensor, protos: &PrototypeView) -> Tensor {
        let dev = x.device();
        let usable = &protos.usable;
        let tail_usable = usable.logical_and(&self.tail_mask);
        let n_usable = usable
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[]);
        let n_tail = tail_usable
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[]);
        let n_prop = proposal
            .to_kind(Kind::Int64)
            .sum(Kind::Int64)
            .int64_value(&[]);
        let empty = Tensor::zeros([0], (Kind::Int64, dev));
        if n_usable < 2 || n_tail < 1 || n_prop == 0 {
            return empty;
        }
        let s = tch::no_grad(|| self.similarity(x, protos)); // [N, K-1]
        let s_usable = s.masked_fill(&usable.logical_not().unsqueeze(0), f64::NEG_INFINITY);
        let (top2, _) = s_usable.topk(2, 1, true, true);
        let margin = top2.select(1, 0) - top2.select(1, 1);
        let tail_best = s
            .masked_fill(&tail_usable.logical_not().unsqueeze(0), f64::NEG_INFINITY)
            .amax(1, false);
        let cand = proposal
            .logical_and(&tail_best.gt(self.params.eta))
            .logical_and(&margin.gt(self.params.delta));
        let n_cand = cand.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]);
        let k_top = ((self.params.topk_ratio * n_prop as f64).ceil() as i64).min(n_cand);
        if k_top <= 0 {
            return empty;
        }
        let ranked = tail_best.masked_fill(&cand.logical_not(), f64::NEG_INFINITY);
        let (_, idx) = ranked.topk(k_top, 0, true, true);
        idx
    }

    /// s_ik of Eqs. 6-7: [N, K-1].
    fn similarity(&self, x: &Tensor, protos: &PrototypeView) -> Tensor {
        let xt = x.tr();
        let xn = &xt
            / xt.square()
                .sum_dim_intlist(1, true, Kind::Float)
                .sqrt()
                .clamp_min(1e-12);
        let p = &protos.prototypes;
        let pn = p / p
            .square()
            .sum_dim_intlist(1, true, Kind::Float)
            .sqrt()
            .clamp_min(1e-12);
        xn.matmul(&pn.tr())
    }

    /// Eqs. 9-10 on the selected voxels: x~ [C, N] -> x~ with psi(aggregated tail prototypes)
    /// added at `idx`.
    pub(crate) fn inject(&self, x: &Tensor, idx: &Tensor, protos: &PrototypeView) -> Tensor {
        if idx.size()[0] == 0 {
            return x.shallow_clone();
        }
        let tail_usable = protos.usable.logical_and(&self.tail_mask);
        let xt = x.tr(); // [N, C]
        let sel = xt.index_select(0, idx); // [n, C]
        let s = self.similarity(&sel.tr(), protos); // [n, K-1]
        let logits = (s / self.params.tau_tail)
            .masked_fill(&tail_usable.logical_not().unsqueeze(0), f64::NEG_INFINITY);
        let w = logits.softmax(1, Kind::Float); // Eq. 9
        let agg = w.matmul(&protos.prototypes); // [n, C]
        let delta = self.fc2.forward(&self.fc1.forward(&agg).relu()); // psi
        xt.index_add(0, idx, &delta).tr() // Eq. 10
    }
}
