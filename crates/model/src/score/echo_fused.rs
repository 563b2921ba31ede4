//! EchoOOD as released (`CueNorm::Released`, either logit cue) in three passes over the
//! voxels, parallel over chunks of them (rayon), for float32 grids on the CPU: the same cues,
//! normalisations and fusion as the tensor form in `echo_ood` (Eqs. 15-19), without its
//! chain of [K, N] temporaries (each libtorch op streams the whole grid; the cosines to a
//! voxel's own class were a [R, N] matrix product and a gather).
//!
//! 1. Per voxel: the top two of the float32 softmax (libtorch's, so that the class map and
//!    the confident voxels are the released float32 decisions, ties included), the feature
//!    norm, the global prototype cue (Eq. 18) and the voxel form of the logit cue (Eq. 15);
//!    per chunk, the sums of the features (and logits) of the confident voxels per class.
//! 2. The local prototypes (Eq. 16) from those sums; per voxel the local prototype cue
//!    (Eq. 17) and the class-mean logit cue; the ranges of every cue (per class for the local
//!    prototype cue).
//! 3. Min-max, the fusion by maximum (Eq. 19), then the grid minimum at predicted-empty
//!    voxels.
//!
//! Every step is the tensor form's float32 arithmetic but the order of its sums (norms, dot
//! products over the channels or classes; the class means are summed in float64): the cues
//! agree with the float64 reference (`scripts/reference/score_ref.py`) to about 2e-7, and the
//! decisions (class maps, confidence, empty voxels) are the tensor form's exactly.

use rayon::prelude::*;

use super::LogitCue;
use super::common::COS_EPS;

/// Voxels a rayon task handles.
const CHUNK: usize = 1 << 12;

/// The inputs of the fused form, all float32 CPU slices.
pub(crate) struct FusedInputs<'a> {
    /// Logits, class-major [K, N].
    pub logits: &'a [f32],
    /// Their softmax over the classes (libtorch's), class-major [K, N].
    pub probs: &'a [f32],
    /// Features, one row of C channels a voxel [N, C].
    pub rows: &'a [f32],
    /// The logits' arg-max [N].
    pub pred: &'a [i64],
    /// Global prototypes with the zero row of the empty class first, [K, C].
    pub prototypes: &'a [f32],
    /// K.
    pub classes: usize,
    /// C.
    pub channels: usize,
}

/// The three normalised cues, the fused score and the empty mask, float32 / bool [N].
pub(crate) struct FusedCues {
    pub global: Vec<f32>,
    pub local_proto: Vec<f32>,
    pub local_logit: Vec<f32>,
    pub fused: Vec<f32>,
    pub empty: Vec<bool>,
}

/// Per-chunk sums of the confident voxels per prototype class.
struct ClassSums {
    /// Features, [K, C].
    features: Vec<f64>,
    /// Logit vectors, [K, K] (the class-mean logit cue only).
    logits: Vec<f64>,
    /// Voxels, [K].
    counts: Vec<u64>,
    /// A NaN among the probabilities or the feature norms (the tensor form's rules apply).
    nan: bool,
}

impl ClassSums {
    fn new(k: usize, c: usize, with_logits: bool) -> ClassSums {
        ClassSums {
            features: vec![0.0; k * c],
            logits: if with_logits {
                vec![0.0; k * k]
            } else {
                Vec::new()
            },
            counts: vec![0; k],
            nan: false,
        }
    }

    fn add(mut self, o: ClassSums) -> ClassSums {
        for (a, b) in self.features.iter_mut().zip(&o.features) {
            *a += b;
        }
        for (a, b) in self.logits.iter_mut().zip(&o.logits) {
            *a += b;
        }
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
        self.nan |= o.nan;
        self
    }

    /// The means, float32 [K, D] of a [K, D] sum table (zero rows for empty classes), as
    /// `sum / max(count, 1)`.
    fn means(&self, sums: &[f64], d: usize) -> Vec<f32> {
        sums.chunks(d.max(1))
            .zip(&self.counts)
            .flat_map(|(row, &n)| {
                let n = n.max(1) as f64;
                row.iter().map(move |s| (s / n) as f32)
            })
            .collect()
    }
}

/// Running minimum and maximum.
#[derive(Clone, Copy)]
struct Range {
    lo: f32,
    hi: f32,
}

impl Range {
    const EMPTY: Range = Range {
        lo: f32::INFINITY,
        hi: f32::NEG_INFINITY,
    };

    fn add(&mut self, v: f32) {
        self.lo = self.lo.min(v);
        self.hi = self.hi.max(v);
    }

    fn join(self, o: Range) -> Range {
        Range {
            lo: self.lo.min(o.lo),
            hi: self.hi.max(o.hi),
        }
    }
}

/// `a . b / den` with the released (per-norm) floor: each norm at least `COS_EPS` where
/// either is below it, else the product of the norms as computed in float32.
fn cosine(dot: f32, na: f32, nb: f32) -> f32 {
    let eps = COS_EPS as f32;
    let den = if na < eps || nb < eps {
        na.max(eps) * nb.max(eps)
    } else {
        na * nb
    };
    dot / den
}

/// The dot product of two vectors, float32: eight interleaved partial sums (so that it
/// vectorises instead of waiting on one chain of additions), added pairwise.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    for (l, (x, y)) in ra.iter().zip(rb).enumerate() {
        acc[l] += x * y;
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// The norm of a vector, float32.
#[inline(always)]
fn norm(a: &[f32]) -> f32 {
    dot(a, a).sqrt()
}

/// The released min-max of `v` over `range`: unchanged when flat.
fn minmax_keep_flat(v: f32, r: Range) -> f32 {
    let range = r.hi - r.lo;
    if range > 0.0 { (v - r.lo) / range } else { v }
}

/// EchoOOD's released components (see the module docs).
/// `None` when the probabilities or the features hold a NaN.
pub(crate) fn released(inp: &FusedInputs<'_>, tau_conf: f64, cue: LogitCue) -> Option<FusedCues> {
    let (k, c) = (inp.classes, inp.channels);
    let n = inp.pred.len();
    let class_mean = cue == LogitCue::ClassMean;
    // The released confidence test in float32: 1 - (p1 - p2) < 1 - tau_conf.
    let unsure_at = (1.0 - tau_conf) as f32;
    let proto_norms: Vec<f32> = inp.prototypes.chunks(c).map(norm).collect();
    let sqrt_k = (k as f64).sqrt() as f32;

    // Pass 1.
    let mut proto = vec![0u8; n];
    let mut xn = vec![0f32; n];
    let mut global_raw = vec![0f32; n];
    let mut logit_raw = vec![0f32; n];
    let sums = proto
        .par_chunks_mut(CHUNK)
        .zip(xn.par_chunks_mut(CHUNK))
        .zip(global_raw.par_chunks_mut(CHUNK))
        .zip(logit_raw.par_chunks_mut(CHUNK))
        .enumerate()
        .map(|(ci, (((proto, xn), global), logit))| {
            let i0 = ci * CHUNK;
            let len = proto.len();
            let mut sums = ClassSums::new(k, c, class_mean);
            // The top two probabilities: the first arg-max and the largest of the others.
            let mut p1 = inp.probs[i0..i0 + len].to_vec();
            let mut p2 = vec![f32::NEG_INFINITY; len];
            // 32-bit class indices: the same lane width as the probabilities, so that it vectorises.
            let mut arg = vec![0i32; len];
            let mut nan = p1.iter().any(|v| v.is_nan());
            for class in 1..k {
                let row = &inp.probs[class * n + i0..class * n + i0 + len];
                let cl = class as i32;
                // Selects only, so that it vectorises (a NaN is caught beside and the tensor
                // form then runs): a larger value takes the top and pushes the old top down.
                for j in 0..len {
                    let (v, b, s) = (row[j], p1[j], p2[j]);
                    nan |= v.is_nan();
                    let gt = v > b;
                    p2[j] = if gt {
                        b
                    } else if v > s {
                        v
                    } else {
                        s
                    };
                    p1[j] = if gt { v } else { b };
                    arg[j] = if gt { cl } else { arg[j] };
                }
            }
            let mut confident = vec![false; len];
            for j in 0..len {
                let i = i0 + j;
                let y = arg[j] as usize;
                proto[j] = arg[j] as u8;
                let x = &inp.rows[i * c..(i + 1) * c];
                let nx = norm(x);
                nan |= nx.is_nan();
                xn[j] = nx;
                let p = &inp.prototypes[y * c..(y + 1) * c];
                global[j] = 1.0 - cosine(dot(x, p), nx, proto_norms[y]);
                let doubt = 1.0 - (p1[j] - p2[j]);
                if !(doubt >= unsure_at) && y > 0 {
                    confident[j] = true;
                    sums.counts[y] += 1;
                    for (s, v) in sums.features[y * c..(y + 1) * c].iter_mut().zip(x) {
                        *s += f64::from(*v);
                    }
                }
            }
            // Over the logit rows: the class sums of the confident voxels' logits (the
            // class-mean cue), or the voxel cue's sums.
            let (mut lsum, mut lsq) = (vec![0f32; len], vec![0f32; len]);
            for class in 0..k {
                let row = &inp.logits[class * n + i0..class * n + i0 + len];
                if class_mean {
                    for j in (0..len).filter(|&j| confident[j]) {
                        sums.logits[arg[j] as usize * k + class] += f64::from(row[j]);
                    }
                } else {
                    for j in 0..len {
                        let v = row[j];
                        lsum[j] += v;
                        lsq[j] += v * v;
                    }
                }
            }
            if !class_mean {
                for j in 0..len {
                    // cos(l, mu 1) = sum(l) mu / (|l| |mu| sqrt(K)), mu the mean logit.
                    let mu = lsum[j] / k as f32;
                    let d = lsum[j] * mu;
                    let ln = lsq[j].sqrt();
                    let m = mu.abs() * sqrt_k;
                    let eps = COS_EPS as f32;
                    let den = if ln < eps || m < eps {
                        ln.max(eps) * m.max(eps)
                    } else {
                        ln * mu.abs() * sqrt_k
                    };
                    logit[j] = if inp.pred[i0 + j] == 0 {
                        0.0
                    } else {
                        1.0 - d / den
                    };
                }
            }
            sums.nan |= nan;
            sums
        })
        .collect::<Vec<ClassSums>>()
        // In chunk order, so that the float64 sums (and the outputs) are the same for any
        // number of threads.
        .into_iter()
        .fold(ClassSums::new(k, c, class_mean), ClassSums::add);
    if sums.nan {
        return None;
    }
    let local_protos = sums.means(&sums.features, c);
    let local_norms: Vec<f32> = local_protos.chunks(c).map(norm).collect();
    let logit_means = class_mean.then(|| sums.means(&sums.logits, k));
    let logit_mean_norms: Option<Vec<f32>> = logit_means
        .as_ref()
        .map(|m| m.chunks(k).map(norm).collect());

    // Pass 2.
    let mut local_raw = vec![0f32; n];
    let (g_range, l_range, per_class) = local_raw
        .par_chunks_mut(CHUNK)
        .zip(logit_raw.par_chunks_mut(CHUNK))
        .enumerate()
        .map(|(ci, (local, logit))| {
            let i0 = ci * CHUNK;
            let (mut g, mut l) = (Range::EMPTY, Range::EMPTY);
            let mut classes = vec![(Range::EMPTY, 0u64); k];
            let len = local.len();
            if let (Some(means), Some(norms)) = (&logit_means, &logit_mean_norms) {
                // cos(l_i, mu_{pred_i}) over the logit rows.
                let (mut d, mut sq) = (vec![0f32; len], vec![0f32; len]);
                let pred = &inp.pred[i0..i0 + len];
                for class in 0..k {
                    let row = &inp.logits[class * n + i0..class * n + i0 + len];
                    let column: Vec<f32> = (0..k).map(|r| means[r * k + class]).collect();
                    for j in 0..len {
                        let v = row[j];
                        d[j] += v * column[pred[j] as usize];
                        sq[j] += v * v;
                    }
                }
                for j in 0..len {
                    let pr = pred[j] as usize;
                    logit[j] = if pr == 0 {
                        0.0
                    } else {
                        1.0 - cosine(d[j], sq[j].sqrt(), norms[pr])
                    };
                }
            }
            for j in 0..len {
                let i = i0 + j;
                let y = proto[i] as usize;
                let x = &inp.rows[i * c..(i + 1) * c];
                let p = &local_protos[y * c..(y + 1) * c];
                let v = 1.0 - cosine(dot(x, p), xn[i], local_norms[y]);
                local[j] = v;
                classes[y].0.add(v);
                classes[y].1 += 1;
                g.add(global_raw[i]);
                l.add(logit[j]);
            }
            (g, l, classes)
        })
        .reduce(
            || (Range::EMPTY, Range::EMPTY, vec![(Range::EMPTY, 0u64); k]),
            |(g, l, a), (g2, l2, b)| {
                let classes = a
                    .iter()
                    .zip(&b)
                    .map(|(x, y)| (x.0.join(y.0), x.1 + y.1))
                    .collect();
                (g.join(g2), l.join(l2), classes)
            },
        );

    // Pass 3.
    let mut out = FusedCues {
        global: vec![0.0; n],
        local_proto: vec![0.0; n],
        local_logit: vec![0.0; n],
        fused: vec![0.0; n],
        empty: inp.pred.iter().map(|&p| p == 0).collect(),
    };
    let fused_min = out
        .global
        .par_chunks_mut(CHUNK)
        .zip(out.local_proto.par_chunks_mut(CHUNK))
        .zip(out.local_logit.par_chunks_mut(CHUNK))
        .zip(out.fused.par_chunks_mut(CHUNK))
        .enumerate()
        .map(|(ci, (((g, lp), ll), f))| {
            let i0 = ci * CHUNK;
            let mut lo = f32::INFINITY;
            for j in 0..g.len() {
                let i = i0 + j;
                g[j] = minmax_keep_flat(global_raw[i], g_range);
                let y = proto[i] as usize;
                let (r, count) = per_class[y];
                let range = r.hi - r.lo;
                lp[j] = if y > 0 && count > 1 && range > 0.0 {
                    (local_raw[i] - r.lo) / range
                } else {
                    0.0
                };
                ll[j] = minmax_keep_flat(logit_raw[i], l_range);
                f[j] = g[j].max(lp[j]).max(ll[j]);
                lo = lo.min(f[j]);
            }
            lo
        })
        .reduce(|| f32::INFINITY, f32::min);
    out.fused
        .par_iter_mut()
        .zip(out.empty.par_iter())
        .for_each(|(f, &e)| {
            if e {
                *f = fused_min;
            }
        });
    Some(out)
}
