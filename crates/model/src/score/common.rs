//! Helpers shared by the scores. Layouts: logits class-major [K, N] (C-order; reductions over
//! classes then run over the outer dimension, which libtorch's CPU kernels do far faster than
//! over a short inner one), features as a [C, N] view (free for both C-order and
//! channels-last storage; only matrix products touch it). Also the guarded cosine, min-max
//! normalisation and the empty-voxel rule (the arg-max prediction is `super::predicted_classes`).

use tch::{Kind, Tensor};

/// Denominator floor of every cosine (torch's `cosine_similarity` default); see [`CosClamp`].
pub(crate) const COS_EPS: f64 = 1e-8;

/// Where a cosine's denominator is floored at [`COS_EPS`]. Either way a zero vector on one side
/// gives cosine 0; the two differ only where both norms are small.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum CosClamp {
    /// The project's form: a.b / max(|a| |b|, eps).
    Product,
    /// torch's `cosine_similarity` (2.x, and so the released step): each norm floored on its
    /// own, (a / max(|a|, eps)) . (b / max(|b|, eps)), here as a.b / (max(|a|, eps) max(|b|,
    /// eps)). Where no norm is floored the denominator is the same product as in `Product`.
    PerNorm,
}

impl CosClamp {
    /// The floored denominator of a cosine from the norms `a`, `b` [N] and their product
    /// `product` as the caller computes it (so that the unfloored voxels keep its rounding).
    pub(crate) fn denominator(self, product: Tensor, a: &Tensor, b: &Tensor) -> Tensor {
        match self {
            CosClamp::Product => product.clamp_min(COS_EPS),
            CosClamp::PerNorm => {
                let floored = a.lt(COS_EPS).logical_or(&b.lt(COS_EPS));
                (a.clamp_min(COS_EPS) * b.clamp_min(COS_EPS)).where_self(&floored, &product)
            }
        }
    }
}

/// [K, X, Y, Z] -> contiguous float32 [K, N].
pub(crate) fn class_major(x: &Tensor) -> Tensor {
    let k = x.size()[0];
    x.to_kind(Kind::Float).reshape([k, -1]).contiguous()
}

/// [C, X, Y, Z] -> float32 [C, N] (a view when the storage allows).
pub(crate) fn channel_view(x: &Tensor) -> Tensor {
    let c = x.size()[0];
    x.to_kind(Kind::Float).reshape([c, -1])
}

/// Column norms |x_i| of x [D, N] -> [N] (through a matrix product, layout-independent).
pub(crate) fn column_norms(x: &Tensor) -> Tensor {
    let d = x.size()[0];
    let ones = Tensor::ones([1, d], (Kind::Float, x.device()));
    ones.matmul(&x.square()).squeeze_dim(0).sqrt()
}

/// cos(x_i, table[idx_i]) for columns x [D, N] with norms `x_norms` [N], table [R, D],
/// idx int64 [N] -> [N], the denominator floored by `clamp`.
pub(crate) fn cosine_to_rows(
    x: &Tensor,
    x_norms: &Tensor,
    table: &Tensor,
    idx: &Tensor,
    clamp: CosClamp,
) -> Tensor {
    let dots = table
        .matmul(x)
        .gather(0, &idx.unsqueeze(0), false)
        .squeeze_dim(0); // [N]
    let tn = table
        .square()
        .sum_dim_intlist(1, false, Kind::Float)
        .sqrt()
        .index_select(0, idx);
    let den = clamp.denominator(x_norms * &tn, x_norms, &tn);
    dots / den
}

/// (s - min) / (max - min) over all elements; all zeros when max == min.
pub(crate) fn minmax(s: &Tensor) -> Tensor {
    minmax_or(s, |s| s.zeros_like())
}

/// The released step's min-max: (s - min) / (max - min) over all elements when max > min;
/// `s` unchanged otherwise (a flat cue keeps its value).
pub(crate) fn minmax_keep_flat(s: &Tensor) -> Tensor {
    minmax_or(s, Tensor::shallow_clone)
}

fn minmax_or(s: &Tensor, flat: impl FnOnce(&Tensor) -> Tensor) -> Tensor {
    if s.numel() == 0 {
        return s.shallow_clone();
    }
    let lo = s.min();
    let hi = s.max();
    let range = (&hi - &lo).double_value(&[]);
    if range > 0.0 {
        (s - lo) / range
    } else {
        flat(s)
    }
}

/// (s - min) / (max - min) with min and max taken over the voxels of `mask` only; 0 outside
/// `mask`, and everywhere when `mask` is empty or max == min there.
pub(crate) fn minmax_over(s: &Tensor, mask: &Tensor) -> Tensor {
    let inside = s.masked_select(mask);
    if inside.numel() == 0 {
        return s.zeros_like();
    }
    let lo = inside.min().double_value(&[]);
    let range = inside.max().double_value(&[]) - lo;
    if range > 0.0 {
        ((s - lo) / range).where_self(mask, &s.zeros_like())
    } else {
        s.zeros_like()
    }
}

/// Sets the voxels of `empty` to the minimum of `s` over the whole grid, taken before.
pub(crate) fn empty_to_grid_min(s: &Tensor, empty: &Tensor) -> Tensor {
    let m = s.min();
    m.expand_as(s).where_self(empty, s)
}

/// Top-2 softmax gap p1 - p2 per voxel from class-major logits, without materialising the
/// softmax: (exp(l1 - lse) - exp(l2 - lse)), l2 the maximum with the arg-max entry masked
/// (a tie at the top gives 0).
pub(crate) fn softmax_top2_gap(l: &Tensor, l1: &Tensor, pred: &Tensor) -> Tensor {
    let lse = l.logsumexp(0, false);
    let l2 = l
        .scatter_value(0, &pred.unsqueeze(0), f64::NEG_INFINITY)
        .amax(0, false);
    (l1 - &lse).exp() - (l2 - lse).exp()
}
