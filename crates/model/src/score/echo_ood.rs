//! EchoOOD (paper Sec. 3.5, Eqs. 15-19), as released (REFERENCE.md section 4):
//!
//! - global prototype score (Eq. 18): 1 - cos(x_i, p^g_{y_i}); predicted-empty voxels and zero
//!   (uninitialised) prototypes count as cosine 0 (score 1); one min-max over the
//!   whole grid, empty voxels included;
//! - local prototype score (Eqs. 16-17): softmax top-2 gap m_i; voxels with m_i > tau_conf
//!   build p^l_k = mean feature of confident voxels predicted k (zero if none); score
//!   1 - cos(x_i, p^l_{y_i}), min-max per predicted class over that class's voxels (a class
//!   with one voxel or max == min gets 0); empty voxels 0;
//! - local logit score (Eq. 15): `LogitCue::Voxel` (released) 1 - cos(l_i, mean(l_i) 1) or
//!   `LogitCue::ClassMean` (the paper's class-wise mean, see `LogitCue`); empty voxels 0; one
//!   global min-max;
//! - fusion (Eq. 19): elementwise max; then every empty voxel gets the grid minimum of the
//!   fused score taken before that assignment. No final renormalisation.
//!
//! `CueNorm::Scene` replaces the three normalisations above by the paper's text: each cue
//! min-max over the frame's predicted-occupied voxels (empty voxels 0 in every cue).

use tch::{Kind, Tensor};

use super::common::{
    channel_view, column_norms, cosine_to_rows, empty_to_grid_min, minmax, minmax_over,
    softmax_top2_gap,
};
use super::{CueNorm, LogitCue, ScoreOptions, flat_logits};
use crate::error::{Result, shape_error};

/// The three cues and the fused score, each [X, Y, Z].
#[derive(Debug)]
pub struct EchoComponents {
    /// Normalised global prototype score.
    pub global: Tensor,
    /// Normalised local prototype score.
    pub local_proto: Tensor,
    /// Normalised local logit score.
    pub local_logit: Tensor,
    /// The fused score (what `echo_ood` returns).
    pub fused: Tensor,
    /// Predicted-empty voxels (bool).
    pub empty: Tensor,
}

/// One part of EchoOOD as a score of its own, for ablations of its cues.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EchoPart {
    /// The fused score (Eq. 19).
    Fused,
    /// The global prototype cue alone (Eq. 18).
    Global,
    /// The local prototype cue alone (Eq. 17).
    LocalProto,
    /// The local logit cue alone (Eq. 15).
    LocalLogit,
}

impl EchoComponents {
    /// `part` as a score: a cue alone gets the fusion's empty-voxel rule (every predicted-empty
    /// voxel at the grid minimum of that cue, taken before), so that it ranks the voxels as a
    /// fused score with only that cue would.
    pub fn part(&self, part: EchoPart) -> Tensor {
        let cue = match part {
            EchoPart::Fused => return self.fused.shallow_clone(),
            EchoPart::Global => &self.global,
            EchoPart::LocalProto => &self.local_proto,
            EchoPart::LocalLogit => &self.local_logit,
        };
        empty_to_grid_min(cue, &self.empty)
    }
}

/// EchoOOD's fused score [X, Y, Z].
pub fn echo_ood(
    logits: &Tensor,
    features: &Tensor,
    prototypes: &Tensor,
    opts: &ScoreOptions,
) -> Result<Tensor> {
    Ok(echo_ood_components(logits, features, prototypes, opts)?.fused)
}

/// Class-major one-hot [K, N] float of `pred`, weighted by `weight` [N].
fn weighted_one_hot(pred: &Tensor, weight: &Tensor, k: i64) -> Tensor {
    let n = pred.size()[0];
    Tensor::zeros([k, n], (Kind::Float, pred.device())).scatter(
        0,
        &pred.unsqueeze(0),
        &weight.unsqueeze(0),
    )
}

/// Column means per class: x [D, N], one_hot [K, N] -> means [K, D] (zero rows for empty sets).
fn class_means(x: &Tensor, one_hot: &Tensor) -> Tensor {
    let counts = one_hot.sum_dim_intlist(1, false, Kind::Float); // [K]
    one_hot.matmul(&x.tr()) / counts.clamp_min(1.0).unsqueeze(1)
}

/// Local logit score before the global min-max (empty voxels 0); `l` class-major [K, N].
pub(crate) fn local_logit_raw(
    l: &Tensor,
    pred: &Tensor,
    empty: &Tensor,
    cue: LogitCue,
    conf_hot: Option<&Tensor>,
) -> Tensor {
    let k = l.size()[0];
    let cos = match (cue, conf_hot) {
        (LogitCue::ClassMean, Some(hot)) => {
            cosine_to_rows(l, &column_norms(l), &class_means(l, hot), pred)
        }
        _ => {
            let mu = l.mean_dim(0, false, Kind::Float); // [N]
            let dot = l.sum_dim_intlist(0, false, Kind::Float) * &mu;
            let ln = l.square().sum_dim_intlist(0, false, Kind::Float).sqrt();
            dot / (ln * mu.abs() * (k as f64).sqrt()).clamp_min(super::common::COS_EPS)
        }
    };
    let score: Tensor = 1.0 - cos;
    score.masked_fill(empty, 0.0)
}

/// The released local prototype normalisation: min-max separately per predicted class over
/// that class's voxels; 0 for a class with one voxel or max == min, and for empty voxels.
fn per_class_minmax(lp_raw: &Tensor, pred: &Tensor, occupied: &Tensor, k: i64) -> Tensor {
    let dev = lp_raw.device();
    let inf = f64::INFINITY;
    let mn = Tensor::full([k], inf, (Kind::Float, dev)).index_reduce(0, pred, lp_raw, "amin", true);
    let mx =
        Tensor::full([k], -inf, (Kind::Float, dev)).index_reduce(0, pred, lp_raw, "amax", true);
    let cnt = Tensor::zeros([k], (Kind::Float, dev)).index_add(0, pred, &Tensor::ones_like(lp_raw));
    let (mn_i, mx_i, cnt_i) = (
        mn.index_select(0, pred),
        mx.index_select(0, pred),
        cnt.index_select(0, pred),
    );
    let range = &mx_i - &mn_i;
    let ok = cnt_i
        .gt(1.0)
        .logical_and(&range.gt(0.0))
        .logical_and(occupied);
    ((lp_raw - &mn_i) / range.clamp_min(f64::MIN_POSITIVE)).where_self(&ok, &lp_raw.zeros_like())
}

/// All components of EchoOOD.
pub fn echo_ood_components(
    logits: &Tensor,
    features: &Tensor,
    prototypes: &Tensor,
    opts: &ScoreOptions,
) -> Result<EchoComponents> {
    let (l, grid) = flat_logits(logits)?;
    let k = l.size()[0];
    let fs = features.size();
    if fs.len() != 4 || fs[1..] != grid {
        return Err(shape_error(
            "features",
            format!(
                "[C, {}, {}, {}] (the logits' grid)",
                grid[0], grid[1], grid[2]
            ),
            fs,
        ));
    }
    let c = fs[0];
    let ps = prototypes.size();
    if ps != [k - 1, c] {
        return Err(shape_error(
            "prototypes",
            format!("[{}, {c}] (K-1 classes x C channels)", k - 1),
            ps,
        ));
    }
    let dev = l.device();
    let x = channel_view(&features.to_device(dev)); // [C, N]
    let p = prototypes.to_device(dev).to_kind(Kind::Float);
    let (l1, pred) = l.max_dim(0, false);
    let empty = pred.eq(0);
    let xn = column_norms(&x);

    // Global prototype score (Eq. 18); row 0 = zero prototype for the empty class.
    let p_ext = Tensor::cat(&[Tensor::zeros([1, c], (Kind::Float, dev)), p], 0);
    let global_raw = 1.0 - cosine_to_rows(&x, &xn, &p_ext, &pred);

    // Local prototypes from confident voxels (Eq. 16).
    let gap = softmax_top2_gap(&l, &l1, &pred);
    let occupied = empty.logical_not();
    let confident = gap.gt(opts.tau_conf).logical_and(&occupied);
    let conf_hot = weighted_one_hot(&pred, &confident.to_kind(Kind::Float), k);
    let p_local = class_means(&x, &conf_hot); // [K, C]
    let lp_raw = 1.0 - cosine_to_rows(&x, &xn, &p_local, &pred); // Eq. 17

    // Local logit score (Eq. 15), empty voxels 0.
    let ll_raw = local_logit_raw(&l, &pred, &empty, opts.logit_cue, Some(&conf_hot));

    let (global, local_proto, local_logit) = match opts.cue_norm {
        CueNorm::Released => (
            minmax(&global_raw),
            per_class_minmax(&lp_raw, &pred, &occupied, k),
            minmax(&ll_raw),
        ),
        CueNorm::Scene => (
            minmax_over(&global_raw, &occupied),
            minmax_over(&lp_raw, &occupied),
            minmax_over(&ll_raw, &occupied),
        ),
    };

    // Fusion (Eq. 19).
    let fused = empty_to_grid_min(&global.maximum(&local_proto).maximum(&local_logit), &empty);
    let v = |t: Tensor| t.view(grid);
    Ok(EchoComponents {
        global: v(global),
        local_proto: v(local_proto),
        local_logit: v(local_logit),
        fused: v(fused),
        empty: v(empty),
    })
}
