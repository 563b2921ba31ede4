//! EchoOOD (paper Sec. 3.5, Eqs. 15-19). `CueNorm::Released` (the default) is the released
//! step (docs/released-sgn.md section 5, REFERENCE.md section 4), its float32 decisions
//! included:
//!
//! - two class maps: y^s = argmax of the float32 softmax (first index on ties, which the
//!   softmax's rounding makes where the top two logits are within about 3e-8) for the two
//!   prototype cues, y = argmax of the logits for the logit cue and the empty mask;
//! - global prototype score (Eq. 18): 1 - cos(x_i, p^g_{y^s_i}); y^s_i = 0 and zero
//!   (uninitialised) prototypes count as cosine 0 (score 1); one min-max over the whole grid,
//!   empty voxels included;
//! - local prototype score (Eqs. 16-17): a voxel is confident when 1 - (p1 - p2) < 1 -
//!   tau_conf (released: 0.9) on the float32 softmax's top two; p^l_k = mean feature of the
//!   confident voxels with y^s = k, k >= 1 (zero if none); score 1 - cos(x_i, p^l_{y^s_i}),
//!   min-max per y^s class over that class's voxels (a class with one voxel or max == min
//!   gets 0); 0 where y^s = 0;
//! - local logit score (Eq. 15): `LogitCue::Voxel` (released) 1 - cos(l_i, mean(l_i) 1) or
//!   `LogitCue::ClassMean` (the paper's class-wise mean over the confident sets above, taken at
//!   y_i; see `LogitCue`); 0 where y = 0; one global min-max;
//! - every min-max over the grid leaves a flat cue (max == min) as it is;
//! - cosines as torch's `cosine_similarity` (eps 1e-8): each norm floored on its own;
//! - fusion (Eq. 19): elementwise max; then every voxel with y = 0 gets the grid minimum of
//!   the fused score taken before that assignment. No final renormalisation.
//!
//! `CueNorm::Scene` is the project's reading of the paper's text: one class map (y) for every
//! cue, confident where the softmax top-2 gap exp(l1 - lse) - exp(l2 - lse) > tau_conf, the
//! cosines' floor on the product of the norms, and each cue min-max over the frame's
//! predicted-occupied voxels (empty voxels 0 in every cue; a flat cue 0).
//!
//! On the CPU the released form runs as three fused passes over the voxels (`echo_fused`:
//! the same decisions, the cues within about 2e-7 of the float64 reference); elsewhere, and
//! for `CueNorm::Scene`, as the tensor form below.
//!
//! Memory of the tensor form: besides the inputs, one [K, N] float tensor at a time (the
//! released softmax, then the one-hot of the confident voxels in its buffer; the matrix
//! products of the cosines) and the [C, N] squares of the feature norms. The fused passes
//! keep the softmax and a few float32 values a voxel.

use tch::{Kind, Tensor};

use super::common::{
    CosClamp, channel_view, column_norms, cosine_to_rows, empty_to_grid_min, minmax_keep_flat,
    minmax_over, softmax_top2_gap,
};
use super::{CueNorm, LogitCue, ScoreOptions, flat_logits, predicted_classes};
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
    /// The float32 softmax of the logits over the classes, class-major [K, X, Y, Z], when the
    /// form that ran kept it (the fused passes do; the tensor form reuses its buffer): the
    /// same values as `logits.softmax(0)`, for a caller that needs them too (ECE).
    pub probs: Option<Tensor>,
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

/// The class maps of one frame's EchoOOD and the voxels that build its local prototypes.
struct ClassMaps {
    /// Class map of the two prototype cues (their prototypes, the local cue's per-class
    /// ranges), int64 [N].
    proto: Tensor,
    /// Class-major one-hot [K, N] float of `proto` over the confident voxels of classes
    /// 1..K-1 (Omega_k of Eq. 16; the ClassMean logit cue's sets too).
    confident_hot: Tensor,
}

/// `CueNorm::Released`: the released step's class map and confident voxels, from the float32
/// softmax as torch computes it: `proto` = argmax(softmax(l)) (first index on ties, which
/// softmax rounding makes where the top logits are within about 3e-8), confident where
/// 1 - (p1 - p2) < 1 - tau_conf (released: 0.9) on the top two probabilities, in float32.
/// The softmax's buffer becomes the one-hot, so one [K, N] tensor is alive at a time.
fn released_maps(l: &Tensor, tau_conf: f64) -> ClassMaps {
    let mut buf = l.softmax(0, Kind::Float); // [K, N]
    let (p1, proto) = buf.max_dim(0, false);
    let idx = proto.unsqueeze(0);
    let _ = buf.scatter_value_(0, &idx, f64::NEG_INFINITY);
    let p2 = buf.amax(0, false); // the second of the top two (= p1 on a tie)
    let doubt: Tensor = 1.0 - (&p1 - p2); // the released 1 - (p1 - p2), float32
    let unsure = doubt.ge(1.0 - tau_conf);
    let confident = unsure.logical_not().logical_and(&proto.gt(0));
    let _ = buf.zero_();
    let _ = buf.scatter_(0, &idx, &confident.to_kind(Kind::Float).unsqueeze(0));
    ClassMaps {
        proto,
        confident_hot: buf,
    }
}

/// `CueNorm::Scene`: the project's class map and confident voxels: `proto` = the arg-max of
/// the logits `pred`, confident where the softmax top-2 gap exp(l1 - lse) - exp(l2 - lse) >
/// tau_conf and the voxel is occupied.
fn project_maps(l: &Tensor, pred: &Tensor, tau_conf: f64) -> ClassMaps {
    let k = l.size()[0];
    let l1 = l.gather(0, &pred.unsqueeze(0), false).squeeze_dim(0);
    let gap = softmax_top2_gap(l, &l1, pred);
    let confident = gap.gt(tau_conf).logical_and(&pred.ne(0));
    ClassMaps {
        proto: pred.shallow_clone(),
        confident_hot: weighted_one_hot(pred, &confident.to_kind(Kind::Float), k),
    }
}

/// Local logit score before the global min-max (empty voxels 0); `l` class-major [K, N],
/// `pred` its class map, `class_means` [K, K] the mean logit vectors of `LogitCue::ClassMean`
/// (the voxel form without them).
pub(crate) fn local_logit_raw(
    l: &Tensor,
    pred: &Tensor,
    empty: &Tensor,
    cue: LogitCue,
    class_means: Option<&Tensor>,
    clamp: CosClamp,
) -> Tensor {
    let k = l.size()[0];
    let cos = match (cue, class_means) {
        (LogitCue::ClassMean, Some(mu)) => cosine_to_rows(l, &column_norms(l), mu, pred, clamp),
        _ => {
            // cos(l, mu 1) = sum(l) mu / (|l| |mu| sqrt(K)).
            let mu = l.mean_dim(0, false, Kind::Float); // [N]
            let dot = l.sum_dim_intlist(0, false, Kind::Float) * &mu;
            let ln = l.square().sum_dim_intlist(0, false, Kind::Float).sqrt();
            let mu_abs = mu.abs();
            let sqrt_k = (k as f64).sqrt();
            let den = clamp.denominator(&ln * &mu_abs * sqrt_k, &ln, &(mu_abs * sqrt_k));
            dot / den
        }
    };
    let score: Tensor = 1.0 - cos;
    score.masked_fill(empty, 0.0)
}

/// The released local prototype normalisation: min-max separately per class of `groups`
/// over that class's voxels; 0 for a class with one voxel or max == min, and outside
/// `in_group`.
fn per_class_minmax(lp_raw: &Tensor, groups: &Tensor, in_group: &Tensor, k: i64) -> Tensor {
    let dev = lp_raw.device();
    let inf = f64::INFINITY;
    let mn =
        Tensor::full([k], inf, (Kind::Float, dev)).index_reduce(0, groups, lp_raw, "amin", true);
    let mx =
        Tensor::full([k], -inf, (Kind::Float, dev)).index_reduce(0, groups, lp_raw, "amax", true);
    let cnt =
        Tensor::zeros([k], (Kind::Float, dev)).index_add(0, groups, &Tensor::ones_like(lp_raw));
    let (mn_i, mx_i, cnt_i) = (
        mn.index_select(0, groups),
        mx.index_select(0, groups),
        cnt.index_select(0, groups),
    );
    let range = &mx_i - &mn_i;
    let ok = cnt_i
        .gt(1.0)
        .logical_and(&range.gt(0.0))
        .logical_and(in_group);
    ((lp_raw - &mn_i) / range.clamp_min(f64::MIN_POSITIVE)).where_self(&ok, &lp_raw.zeros_like())
}

/// The released form through the fused passes (`echo_fused`): `l` class-major [K, N], `x`
/// [C, N], `p` [K-1, C], `pred` [N], all float32 / int64 on the CPU. `None` where they do not
/// apply (more than 256 classes, a NaN), and the tensor form runs.
fn fused_released(
    l: &Tensor,
    x: &Tensor,
    p: &Tensor,
    pred: &Tensor,
    grid: [i64; 3],
    opts: &ScoreOptions,
) -> Option<EchoComponents> {
    use super::echo_fused::{FusedInputs, released};
    use crate::cpu_values::cpu_values;
    let (k, c) = (l.size()[0], x.size()[0]);
    if k > 256 {
        return None;
    }
    let probs = l.softmax(0, Kind::Float);
    // One row of C channels a voxel: free for channels-last features, a copy for C order.
    let rows = x.tr().contiguous();
    let table = Tensor::cat(
        &[
            Tensor::zeros([1, c], (Kind::Float, p.device())),
            p.shallow_clone(),
        ],
        0,
    );
    let pred = pred.to_kind(Kind::Int64).contiguous();
    // SAFETY: these tensors live until the end of this function and nothing writes to them
    // (no_grad, no in-place op) while `released` reads them.
    let cues = released(
        &FusedInputs {
            logits: unsafe { cpu_values(l) }?,
            probs: unsafe { cpu_values(&probs) }?,
            rows: unsafe { cpu_values(&rows) }?,
            pred: unsafe { cpu_values(&pred) }?,
            prototypes: unsafe { cpu_values(&table) }?,
            classes: k as usize,
            channels: c as usize,
        },
        opts.tau_conf,
        opts.logit_cue,
    )?;
    let v = |values: &[f32]| Tensor::from_slice(values).view(grid);
    Some(EchoComponents {
        global: v(&cues.global),
        local_proto: v(&cues.local_proto),
        local_logit: v(&cues.local_logit),
        fused: v(&cues.fused),
        empty: Tensor::from_slice(&cues.empty).view(grid),
        probs: Some(probs.view([k, grid[0], grid[1], grid[2]])),
    })
}

/// All components of EchoOOD.
pub fn echo_ood_components(
    logits: &Tensor,
    features: &Tensor,
    prototypes: &Tensor,
    opts: &ScoreOptions,
) -> Result<EchoComponents> {
    echo_ood_components_with(logits, features, prototypes, opts, None)
}

/// [`echo_ood_components`] given the arg-max of the logits, int64 [X, Y, Z]
/// (`super::predicted_classes` of float32 logits), when the caller has it already.
pub(crate) fn echo_ood_components_with(
    logits: &Tensor,
    features: &Tensor,
    prototypes: &Tensor,
    opts: &ScoreOptions,
    predicted: Option<&Tensor>,
) -> Result<EchoComponents> {
    components(logits, features, prototypes, opts, predicted, true)
}

/// [`echo_ood_components_with`]; `fused`: the released form on the CPU through the fused
/// passes (else the tensor form everywhere, which the tests compare them with).
fn components(
    logits: &Tensor,
    features: &Tensor,
    prototypes: &Tensor,
    opts: &ScoreOptions,
    predicted: Option<&Tensor>,
    fused: bool,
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
    // The logit cue's class map and the empty mask: the arg-max of the logits.
    let pred = match predicted {
        Some(c) if logits.kind() == Kind::Float && c.size() == grid => {
            c.to_device(dev).reshape([-1])
        }
        _ => predicted_classes(&l),
    };
    let released = opts.cue_norm == CueNorm::Released;
    if fused && released && dev == tch::Device::Cpu {
        if let Some(c) = fused_released(&l, &x, &p, &pred, grid, opts) {
            return Ok(c);
        }
    }
    let empty = pred.eq(0);
    let xn = column_norms(&x);
    let clamp = if released {
        CosClamp::PerNorm
    } else {
        CosClamp::Product
    };

    // The prototype cues' class map and the local prototypes from confident voxels (Eq. 16),
    // with the ClassMean logit cue's class means over the same sets.
    let maps = if released {
        released_maps(&l, opts.tau_conf)
    } else {
        project_maps(&l, &pred, opts.tau_conf)
    };
    let p_local = class_means(&x, &maps.confident_hot); // [K, C]
    let mu_cls =
        (opts.logit_cue == LogitCue::ClassMean).then(|| class_means(&l, &maps.confident_hot));
    let ClassMaps {
        proto: pred_p,
        confident_hot,
    } = maps;
    drop(confident_hot);

    // Global prototype score (Eq. 18); row 0 = zero prototype for the empty class.
    let p_ext = Tensor::cat(&[Tensor::zeros([1, c], (Kind::Float, dev)), p], 0);
    let global_raw = 1.0 - cosine_to_rows(&x, &xn, &p_ext, &pred_p, clamp);
    let lp_raw = 1.0 - cosine_to_rows(&x, &xn, &p_local, &pred_p, clamp); // Eq. 17

    // Local logit score (Eq. 15), empty voxels 0.
    let ll_raw = local_logit_raw(&l, &pred, &empty, opts.logit_cue, mu_cls.as_ref(), clamp);

    let (global, local_proto, local_logit) = match opts.cue_norm {
        CueNorm::Released => (
            minmax_keep_flat(&global_raw),
            per_class_minmax(&lp_raw, &pred_p, &pred_p.gt(0), k),
            minmax_keep_flat(&ll_raw),
        ),
        CueNorm::Scene => {
            let occupied = empty.logical_not();
            (
                minmax_over(&global_raw, &occupied),
                minmax_over(&lp_raw, &occupied),
                minmax_over(&ll_raw, &occupied),
            )
        }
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
        probs: None,
    })
}

#[cfg(test)]
mod fused_form {
    use super::*;
    use tch::Device;

    /// The fused passes against the tensor form: every cue within 1e-6, the empty mask and
    /// so the fusion's decisions equal, for both logit cues and both feature layouts, on a
    /// grid of several chunks with confident and unsure voxels, ties, a zero prototype and a
    /// class no voxel predicts.
    /// Normal-ish values from a seeded generator of the test's own (libtorch's global one is
    /// shared with the tests running beside this one).
    fn noise(seed: u64, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let values: Vec<f32> = (0..n)
            .map(|_| {
                // Sum of four uniforms, centred: near-normal, unit variance.
                let mut s = 0.0f32;
                for _ in 0..4 {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    s += (state >> 40) as f32 / (1u64 << 24) as f32;
                }
                (s - 2.0) * 3f32.sqrt()
            })
            .collect();
        Tensor::from_slice(&values).view(shape)
    }

    /// The fused passes give the same bytes on one thread as on the default pool.
    fn same_on_any_thread_count(l: &Tensor, x: &Tensor, p: &Tensor, opts: &ScoreOptions) {
        use crate::cpu_values::cpu_values;
        use crate::score::echo_fused::{FusedInputs, released};
        let (k, c) = (l.size()[0], x.size()[0]);
        let l = l.reshape([k, -1]).contiguous();
        let probs = l.softmax(0, Kind::Float);
        let rows = x.reshape([c, -1]).tr().contiguous();
        let table = Tensor::cat(
            &[
                Tensor::zeros([1, c], (Kind::Float, Device::Cpu)),
                p.shallow_clone(),
            ],
            0,
        );
        let pred: Vec<i64> = Vec::try_from(&l.argmax(0, false)).unwrap();
        // SAFETY: the tensors outlive `inputs` and nothing writes to them.
        let inputs = FusedInputs {
            logits: unsafe { cpu_values(&l) }.unwrap(),
            probs: unsafe { cpu_values(&probs) }.unwrap(),
            rows: unsafe { cpu_values(&rows) }.unwrap(),
            pred: &pred,
            prototypes: unsafe { cpu_values(&table) }.unwrap(),
            classes: k as usize,
            channels: c as usize,
        };
        let run = || released(&inputs, opts.tau_conf, opts.logit_cue).unwrap();
        let (many, one) = crate::thread_check::on_pool_and_one_thread(run);
        let bits = crate::thread_check::bits;
        for (a, b) in [
            (&one.fused, &many.fused),
            (&one.global, &many.global),
            (&one.local_proto, &many.local_proto),
            (&one.local_logit, &many.local_logit),
        ] {
            assert_eq!(bits(a), bits(b), "the thread count changed the outputs");
        }
    }

    #[test]
    fn fused_passes_equal_the_tensor_form() {
        for seed in 0..6 {
            compare(seed);
        }
    }

    fn compare(seed: u64) {
        let (k, c, grid) = (20i64, 16i64, [32i64, 24, 30]);
        let n = grid.iter().product::<i64>();
        let o = (Kind::Float, Device::Cpu);
        let bias = Tensor::zeros([k, 1, 1, 1], o).index_fill(0, &Tensor::from_slice(&[0i64]), 1.5);
        let logits = (noise(seed, &[k, grid[0], grid[1], grid[2]]) * 2.0 + bias).round() / 2.0;
        let _ = logits.get(7).fill_(-10.0);
        let prototypes = noise(seed + 100, &[k - 1, c]);
        let _ = prototypes.get(4).zero_();
        let c_order = noise(seed + 200, &[c, grid[0], grid[1], grid[2]]);
        let channels_last = crate::layers::channels_last(&c_order.unsqueeze(0)).squeeze_dim(0);
        assert_eq!(channels_last.stride()[0], 1, "channels-last storage");
        for cue in [LogitCue::Voxel, LogitCue::ClassMean] {
            let opts = ScoreOptions {
                logit_cue: cue,
                ..ScoreOptions::default()
            };
            for features in [&c_order, &channels_last] {
                let t = components(&logits, features, &prototypes, &opts, None, false).unwrap();
                let f = components(&logits, features, &prototypes, &opts, None, true).unwrap();
                assert!(f.empty.equal(&t.empty));
                same_on_any_thread_count(&logits, features, &prototypes, &opts);
                for (name, a, b) in [
                    ("global", &f.global, &t.global),
                    ("local_proto", &f.local_proto, &t.local_proto),
                    ("local_logit", &f.local_logit, &t.local_logit),
                    ("fused", &f.fused, &t.fused),
                ] {
                    let d = (a - b).abs().max().double_value(&[]);
                    assert!(d <= 1e-5, "seed {seed}, {cue:?}: {name} differs by {d:e}");
                    let spread = b.max().double_value(&[]) - b.min().double_value(&[]);
                    assert!(spread > 0.1, "seed {seed}, {cue:?}: {name} is flat");
                }
            }
        }
        assert!(n > 4 * (1 << 12), "several chunks");
    }
}
