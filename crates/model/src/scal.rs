//! Scene-class affinity losses (MonoScene, Cao and de Charette 2022), which the SGN code base
//! that ProOOD builds on trains with next to the cross-entropy:
//!
//! - `sem_scal`: for every class k present in the ground truth, with p_ik the softmax
//!   probability of class k at voxel i and y_ik the one-hot target over the valid voxels,
//!   precision P_k = sum_i p_ik y_ik / sum_i p_ik, recall R_k = sum_i p_ik y_ik / sum_i y_ik and
//!   specificity S_k = sum_i (1 - p_ik)(1 - y_ik) / sum_i (1 - y_ik);
//!   L = mean_k [-log P_k - log R_k - log S_k] (a term is left out when its denominator is 0).
//! - `geo_scal`: the same three terms for the binary occupied / empty split, with
//!   q_i = 1 - p_i0 the probability that voxel i is occupied.
//!
//! Unlike the frequency-weighted cross-entropy, whose weights 1 / ln(count) barely differ
//! between empty space and a car, recall enters these losses per class: a class the network
//! predicts nowhere costs -log(R_k) however few voxels it has.

use tch::{Kind, Tensor};

use crate::labels::IGNORE;

/// Probabilities are clamped to this before the logarithm (as a BCE against 1 would).
const MIN_RATIO: f64 = 1e-7;

/// The voxels with a label: probabilities [N, K] and labels [N] (int64).
fn valid_voxels(logits: &Tensor, labels: &Tensor) -> Option<(Tensor, Tensor)> {
    let k = logits.size()[0];
    let p = logits.softmax(0, Kind::Float).reshape([k, -1]).tr();
    let y = labels.reshape([-1]);
    let keep = y.ne(IGNORE).nonzero().squeeze_dim(1);
    if keep.size()[0] == 0 {
        return None;
    }
    Some((p.index_select(0, &keep), y.index_select(0, &keep)))
}

fn neg_log(ratio: &Tensor) -> Tensor {
    -ratio.clamp_min(MIN_RATIO).log()
}

/// `sem_scal` of logits [K, X, Y, Z] against labels [X, Y, Z] (int64, 255 ignored); `None`
/// when no voxel has a label.
pub fn sem_scal_loss(logits: &Tensor, labels: &Tensor) -> Option<Tensor> {
    let (p, y) = valid_voxels(logits, labels)?;
    let k = p.size()[1];
    let n = p.size()[0] as f64;
    let onehot = y.one_hot(k).to_kind(Kind::Float); // [N, K]
    let inter = (&p * &onehot).sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
    let pred = p.sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
    let truth = onehot.sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
    // sum (1 - p)(1 - y) = N - sum p - sum y + sum p y
    let true_neg = -&pred - &truth + &inter + n;
    let present = truth.gt(0.0).to_kind(Kind::Float);
    let has_pred = pred.gt(0.0).to_kind(Kind::Float) * &present;
    let has_neg = truth.lt(n).to_kind(Kind::Float) * &present;
    let precision = neg_log(&(&inter / pred.clamp_min(MIN_RATIO))) * has_pred;
    let recall = neg_log(&(&inter / truth.clamp_min(1.0))) * &present;
    let specificity = neg_log(&(&true_neg / (-&truth + n).clamp_min(1.0))) * has_neg;
    let classes = present.sum(Kind::Float);
    Some((precision + recall + specificity).sum(Kind::Float) / classes.clamp_min(1.0))
}

/// `geo_scal` of logits [K, X, Y, Z] (class 0 = empty) against labels [X, Y, Z]; `None` when
/// no voxel has a label.
pub fn geo_scal_loss(logits: &Tensor, labels: &Tensor) -> Option<Tensor> {
    let (p, y) = valid_voxels(logits, labels)?;
    let n = p.size()[0] as f64;
    let occupied = 1.0 - p.select(1, 0); // q_i
    let target = y.ne(0).to_kind(Kind::Float);
    let inter = (&occupied * &target).sum(Kind::Float);
    let pred = occupied.sum(Kind::Float);
    let truth = target.sum(Kind::Float);
    let empty_target: Tensor = 1.0 - &target;
    let true_neg = (p.select(1, 0) * empty_target).sum(Kind::Float);
    let mut loss = neg_log(&(&inter / pred.clamp_min(MIN_RATIO)));
    if truth.double_value(&[]) > 0.0 {
        loss += neg_log(&(&inter / &truth));
    }
    if truth.double_value(&[]) < n {
        loss += neg_log(&(true_neg / (-truth + n)));
    }
    Some(loss)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Logits [K=3, 4, 1, 1] whose softmax is exactly `probs` (log-probabilities as logits).
    fn logits_of(probs: &[[f64; 3]; 4]) -> Tensor {
        let mut v = Vec::new();
        for k in 0..3 {
            for p in probs {
                v.push(p[k].ln() as f32);
            }
        }
        Tensor::from_slice(&v).view([3, 4, 1, 1])
    }

    fn labels_of(y: [i64; 4]) -> Tensor {
        Tensor::from_slice(&y).view([4, 1, 1])
    }

    const PROBS: [[f64; 3]; 4] = [
        [0.7, 0.2, 0.1],
        [0.1, 0.6, 0.3],
        [0.2, 0.2, 0.6],
        [0.5, 0.25, 0.25],
    ];

    #[test]
    fn sem_scal_matches_a_hand_computation() {
        // Labels 0, 1, 1, 255: voxel 3 is ignored; class 2 is absent and contributes nothing.
        let l = sem_scal_loss(&logits_of(&PROBS), &labels_of([0, 1, 1, 255])).unwrap();
        // class 0: inter 0.7, pred 0.7+0.1+0.2 = 1.0, truth 1; TN = (0.9 + 0.8) / 2
        let c0 = -(0.7f64 / 1.0).ln() - (0.7f64 / 1.0).ln() - (1.7f64 / 2.0).ln();
        // class 1: inter 0.8, pred 1.0, truth 2; TN = 0.8 / 1
        let c1 = -(0.8f64 / 1.0).ln() - (0.8f64 / 2.0).ln() - (0.8f64 / 1.0).ln();
        let want = (c0 + c1) / 2.0;
        assert!(
            (l.double_value(&[]) - want).abs() < 1e-5,
            "{} vs {want}",
            l.double_value(&[])
        );
    }

    #[test]
    fn geo_scal_matches_a_hand_computation() {
        let l = geo_scal_loss(&logits_of(&PROBS), &labels_of([0, 1, 2, 0])).unwrap();
        // occupied probabilities q = 0.3, 0.9, 0.8, 0.5; occupied targets 0, 1, 1, 0
        let (inter, pred, truth): (f64, f64, f64) = (0.9 + 0.8, 0.3 + 0.9 + 0.8 + 0.5, 2.0);
        let true_neg = 0.7 + 0.5; // empty probabilities of the two empty voxels
        let want: f64 = -(inter / pred).ln() - (inter / truth).ln() - (true_neg / 2.0f64).ln();
        assert!(
            (l.double_value(&[]) - want).abs() < 1e-5,
            "{} vs {want}",
            l.double_value(&[])
        );
    }

    #[test]
    fn all_ignored_gives_none_and_gradients_flow() {
        let logits = logits_of(&PROBS).set_requires_grad(true);
        assert!(sem_scal_loss(&logits, &labels_of([255; 4])).is_none());
        assert!(geo_scal_loss(&logits, &labels_of([255; 4])).is_none());
        let l = sem_scal_loss(&logits, &labels_of([0, 1, 2, 1])).unwrap()
            + geo_scal_loss(&logits, &labels_of([0, 1, 2, 1])).unwrap();
        l.backward();
        let g = logits.grad();
        assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0);
        assert_eq!(g.isfinite().all().int64_value(&[]), 1);
    }
}
