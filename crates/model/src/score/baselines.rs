//! Baseline OOD scores (paper Tab. of anomaly score methods; REFERENCE.md section 4), higher =
//! more anomalous:
//! - `msp` ("Postpro"): 1 - max softmax probability (rank-equivalent to -max softmax, in [0, 1));
//! - `max_logit`: -max_k l_k;
//! - `entropy`: -sum_k p_k ln p_k of the softmax;
//! - `energy`: -logsumexp_k l_k (the energy score at temperature 1);
//! - `ass` (OccOoD): predicted instance classes (1..8) get EchoOOD's local logit cue (voxel
//!   form, empty voxels 0, global min-max); the other non-empty classes get the softmax
//!   entropy min-max normalised over the grid, times 0.5; predicted-empty voxels get the
//!   minimum of the assigned (non-empty) voxels' scores (0 when every voxel is empty).
//!
//! With `ScoreOptions::baseline_empty_to_min` the first four set predicted-empty voxels to the
//! grid minimum taken before that assignment (as EchoOOD does); by default they are plain.

use tch::{Kind, Tensor};

use super::common::{CosClamp, empty_to_grid_min, minmax};
use super::echo_ood::local_logit_raw;
use super::{LogitCue, ScoreOptions, flat_logits, predicted_classes};
use crate::error::Result;

fn finish(s: Tensor, l: &Tensor, grid: [i64; 3], opts: &ScoreOptions) -> Tensor {
    let s = if opts.baseline_empty_to_min {
        empty_to_grid_min(&s, &predicted_classes(l).eq(0))
    } else {
        s
    };
    s.view(grid)
}

/// 1 - max softmax probability.
pub fn msp(logits: &Tensor, opts: &ScoreOptions) -> Result<Tensor> {
    let (l, grid) = flat_logits(logits)?;
    let s = 1.0 - l.softmax(0, Kind::Float).amax(0, false);
    Ok(finish(s, &l, grid, opts))
}

/// -max logit.
pub fn max_logit(logits: &Tensor, opts: &ScoreOptions) -> Result<Tensor> {
    let (l, grid) = flat_logits(logits)?;
    let s = -l.amax(0, false);
    Ok(finish(s, &l, grid, opts))
}

fn entropy_flat(l: &Tensor) -> Tensor {
    let logp = l.log_softmax(0, Kind::Float);
    -(logp.exp() * &logp).sum_dim_intlist(0, false, Kind::Float)
}

/// Softmax entropy.
pub fn entropy(logits: &Tensor, opts: &ScoreOptions) -> Result<Tensor> {
    let (l, grid) = flat_logits(logits)?;
    let s = entropy_flat(&l);
    Ok(finish(s, &l, grid, opts))
}

/// Energy score -logsumexp.
pub fn energy(logits: &Tensor, opts: &ScoreOptions) -> Result<Tensor> {
    let (l, grid) = flat_logits(logits)?;
    let s = -l.logsumexp(0, false);
    Ok(finish(s, &l, grid, opts))
}

/// OccOoD's anomaly score.
pub fn ass(logits: &Tensor, opts: &ScoreOptions) -> Result<Tensor> {
    let (l, grid) = flat_logits(logits)?;
    let k = l.size()[0];
    let pred = predicted_classes(&l);
    let empty = pred.eq(0);
    let inst_cue = minmax(&local_logit_raw(
        &l,
        &pred,
        &empty,
        LogitCue::Voxel,
        None,
        CosClamp::Product,
    ));
    let region_cue = minmax(&entropy_flat(&l)) * 0.5;
    let mut is_inst = vec![false; k as usize];
    for &c in &opts.ass_instance_classes {
        if c >= 1 && c < k {
            is_inst[c as usize] = true;
        }
    }
    let inst_of_class = Tensor::from_slice(&is_inst).to_device(l.device());
    let inst = inst_of_class.index_select(0, &pred);
    let fused = inst_cue.where_self(&inst, &region_cue);
    let non_empty = empty.logical_not();
    let n_non_empty = non_empty
        .to_kind(Kind::Int64)
        .sum(Kind::Int64)
        .int64_value(&[]);
    let floor = if n_non_empty > 0 {
        fused.masked_select(&non_empty).min().double_value(&[])
    } else {
        0.0
    };
    Ok(fused.masked_fill(&empty, floor).view(grid))
}
