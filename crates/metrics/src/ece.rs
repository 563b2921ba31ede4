//! Expected calibration error (REFERENCE.md section 5, "ECE"): 15 equal-width confidence
//! bins on (lo, hi], ECE = sum_b |B_b| * |acc_b - conf_b| / N, in two protocols computed in
//! the same pass over the same voxels.
//!
//! **Ours** (`ece` in reports):
//! - `sem`: confidence = max softmax, correct = (argmax == GT); first maximum wins on ties.
//! - `tail`: as `sem`, only voxels whose GT is a tail class.
//! - `geo`: P(occupied) = sum of softmax[1..] (summed in f64 in class order, clamped to
//!   [0, 1] against rounding); predicted occupied iff P > 0.5; confidence = max(P, 1 - P);
//!   correct iff predicted occupancy == GT occupancy (GT != 0).
//! - GT 255 and GT OOD voxels (the OOD range, 20..=254) are left out (N counts only the rest).
//! - A confidence <= 0 or > 1 falls in no bin but still counts in N (the `(conf > lo) &
//!   (conf <= hi)` masks of the released helper's first version). Probabilities themselves
//!   must be in [0, 1] (NaN or anything else is an error naming frame, class and voxel); a
//!   `geo` sum may exceed 1 by rounding.
//!
//! **Released** (`ece_released`): the released helper (`tools/test_ece.py` of the ProOOD
//! repository, `ece_score_segmentation` and `ece_score_geometric`), whose figures the paper's
//! ECE table reports:
//! - every voxel but GT 255 is evaluated, GT OOD voxels included;
//! - `sem`: max softmax and argmax == GT as ours, so a GT OOD voxel is always wrong;
//! - `tail`: the helper drops the ids it is given (the non-tail classes, empty and 255), so a
//!   GT OOD voxel stays: voxels whose GT is a tail class or in the OOD range;
//! - `geo`: the bins hold P(occupied) itself (not max(P, 1 - P)), unclamped, and `acc` is the
//!   share of GT-occupied voxels in the bin (GT != 0, so GT OOD voxels count as occupied):
//!   ECE = sum_b |#occupied_b - sum_b P| / N;
//! - binning as the helper's `np.digitize(conf, edges[1:-1], right=True)` then clip: every
//!   voxel falls in a bin, a confidence <= 1/15 (0 included) in the first, > 14/15 (above 1
//!   included) in the last.
//!
//! Both: bin edges are e_i = i * (1/15) in f64 (what `numpy.linspace(0, 1, 16)` gives),
//! e_15 = 1; the released helper applies the softmax to the logits itself, here the caller's
//! probabilities are used as given.
//!
//! Merges are exact and order-independent: per bin the accumulator keeps the voxel count and
//! the number correct as u64, and the sum of confidences as a u128 fixed-point number in units
//! of 2^-90. Every f32 confidence >= 2^-67, every f64 `geo` confidence of ours (>= 0.5) and
//! every released `geo` P(occupied) >= 2^-38 is an exact multiple of 2^-90, so these sums are
//! exact; smaller confidences are truncated by < 2^-90 (each voxel alike, so merges stay
//! exact).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::labels::{GtKind, LabelConfig, check_len};

/// Number of confidence bins.
pub const ECE_BINS: usize = 15;
/// Fractional bits of the fixed-point confidence sums.
const FRAC_BITS: i32 = 90;
/// Voxels per parallel work item.
const CHUNK: usize = 1 << 14;

/// Classes, tail classes and OOD ids for ECE.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EceConfig {
    /// K, rows of the probability array. Example: `20`.
    pub num_classes: usize,
    /// Tail class ids for `ECE tail`. Example: `[2, 3, 4]`.
    pub tail_classes: Vec<u8>,
    /// OOD ids of the ground truth (left out).
    pub labels: LabelConfig,
}

impl EceConfig {
    /// Takes K, the tail classes and the OOD ids of an SSC configuration.
    pub fn from_ssc(ssc: &crate::ssc::SscConfig) -> Self {
        EceConfig {
            num_classes: ssc.num_classes(),
            tail_classes: ssc.tail_classes.clone(),
            labels: ssc.labels.clone(),
        }
    }

    /// Checks K and the tail ids.
    pub fn validate(&self) -> Result<()> {
        self.labels.validate()?;
        let k = self.num_classes;
        if k < 2 || k > self.labels.ood_range[0] as usize {
            return Err(MetricsError::config(
                "num_classes",
                format!("{k}; need 2..={}", self.labels.ood_range[0]),
            ));
        }
        if let Some(&t) = self
            .tail_classes
            .iter()
            .find(|&&t| t == 0 || t as usize >= k)
        {
            return Err(MetricsError::config(
                "tail_classes",
                format!("id {t} is not in 1..={}", k - 1),
            ));
        }
        Ok(())
    }
}

/// Per-bin sums of one ECE variant.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EceBins {
    /// N: voxels evaluated (including any whose confidence fell in no bin).
    pub total: u64,
    /// Voxels per bin.
    pub count: [u64; ECE_BINS],
    /// Correct voxels per bin.
    pub correct: [u64; ECE_BINS],
    /// Sum of confidences per bin, fixed point in units of 2^-90, as decimal strings in JSON.
    #[serde(with = "fixed_sums")]
    pub conf_sum: [u128; ECE_BINS],
}

impl Default for EceBins {
    fn default() -> Self {
        EceBins {
            total: 0,
            count: [0; ECE_BINS],
            correct: [0; ECE_BINS],
            conf_sum: [0; ECE_BINS],
        }
    }
}

impl EceBins {
    #[inline]
    fn add(&mut self, conf: f64, correct: bool) {
        self.total += 1;
        if let Some(b) = bin_of(conf) {
            self.add_to(b, conf, correct);
        }
    }

    /// Adds a voxel as the released helper bins it: always in a bin ([`released_bin_of`]).
    #[inline]
    fn add_released(&mut self, conf: f64, correct: bool) {
        self.total += 1;
        self.add_to(released_bin_of(conf), conf, correct);
    }

    #[inline]
    fn add_to(&mut self, b: usize, conf: f64, correct: bool) {
        self.count[b] += 1;
        self.correct[b] += correct as u64;
        self.conf_sum[b] += to_fixed(conf);
    }

    fn checked_merge(&self, other: &EceBins) -> Result<EceBins> {
        let of = || MetricsError::Overflow { what: "ECE bins" };
        let mut out = self.clone();
        out.total = out.total.checked_add(other.total).ok_or_else(of)?;
        for b in 0..ECE_BINS {
            out.count[b] = out.count[b].checked_add(other.count[b]).ok_or_else(of)?;
            out.correct[b] = out.correct[b]
                .checked_add(other.correct[b])
                .ok_or_else(of)?;
            out.conf_sum[b] = out.conf_sum[b]
                .checked_add(other.conf_sum[b])
                .ok_or_else(of)?;
        }
        Ok(out)
    }

    /// sum_b |correct_b - sum conf_b| / N; `None` when N = 0.
    pub fn ece(&self) -> Option<f64> {
        if self.total == 0 {
            return None;
        }
        let scale = 2f64.powi(FRAC_BITS);
        let sum: f64 = (0..ECE_BINS)
            .map(|b| (self.correct[b] as f64 - self.conf_sum[b] as f64 / scale).abs())
            .sum();
        Some(sum / self.total as f64)
    }
}

/// Lower edge of bin `i` (upper edge of bin `i - 1`), as `numpy.linspace(0, 1, 16)[i]`.
fn edge(i: usize) -> f64 {
    if i >= ECE_BINS {
        1.0
    } else {
        i as f64 * (1.0 / ECE_BINS as f64)
    }
}

/// The bin b with edge(b) < conf <= edge(b + 1), if any.
fn bin_of(conf: f64) -> Option<usize> {
    if conf.is_nan() || conf <= 0.0 || conf > 1.0 {
        return None;
    }
    let mut b = ((conf * ECE_BINS as f64).ceil() as usize).clamp(1, ECE_BINS) - 1;
    while b > 0 && conf <= edge(b) {
        b -= 1;
    }
    while b + 1 < ECE_BINS && conf > edge(b + 1) {
        b += 1;
    }
    Some(b)
}

/// The bin of the released helper: `np.digitize(conf, edges[1:-1], right=True)` clipped to
/// 0..=14, i.e. the number of inner edges below `conf`; every confidence has one (NaN is
/// refused before).
fn released_bin_of(conf: f64) -> usize {
    if conf <= edge(1) {
        0
    } else if conf > edge(ECE_BINS - 1) {
        ECE_BINS - 1
    } else {
        bin_of(conf).unwrap_or(ECE_BINS - 1)
    }
}

/// floor(conf 2^90) for a finite conf >= 0, the value of `(conf * 2^90) as u128` (an exact
/// scaling by a power of two, truncated toward zero), from the float's bits: a shift of its
/// 53-bit significand, where the conversion through `as` is a software routine that cost
/// more than the rest of a voxel's binning.
#[inline]
fn to_fixed(conf: f64) -> u128 {
    let bits = conf.to_bits();
    let biased = ((bits >> 52) & 0x7ff) as i32;
    if conf.is_sign_negative() || biased == 0x7ff {
        // Not reached for a confidence (>= 0, finite); as `as` does: 0 below, saturated above.
        return (conf * 2f64.powi(FRAC_BITS)) as u128;
    }
    let fraction = u128::from(bits & ((1u64 << 52) - 1));
    // value = significand 2^(exponent - 52); a subnormal has no implicit bit and exponent -1022.
    let (significand, exponent) = if biased == 0 {
        (fraction, -1022)
    } else {
        (fraction | (1u128 << 52), biased - 1023)
    };
    let shift = exponent - 52 + FRAC_BITS;
    if shift > 75 {
        // At least 2^128: `as` saturates.
        u128::MAX
    } else if shift >= 0 {
        significand << shift
    } else if shift > -128 {
        significand >> -shift
    } else {
        0
    }
}

/// The bins of the three variants of one protocol.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EceVariants {
    /// `sem` bins.
    pub sem: EceBins,
    /// `tail` bins.
    pub tail: EceBins,
    /// `geo` bins.
    pub geo: EceBins,
}

impl EceVariants {
    fn checked_merge(&self, other: &EceVariants) -> Result<EceVariants> {
        Ok(EceVariants {
            sem: self.sem.checked_merge(&other.sem)?,
            tail: self.tail.checked_merge(&other.tail)?,
            geo: self.geo.checked_merge(&other.geo)?,
        })
    }

    fn metrics(&self) -> EceMetrics {
        EceMetrics {
            sem: self.sem.ece(),
            tail: self.tail.ece(),
            geo: self.geo.ece(),
        }
    }
}

/// ECE figures of a run (one protocol), fractions in [0, 1]; `None` where no voxel was
/// evaluated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EceMetrics {
    /// Semantic ECE (max softmax).
    pub sem: Option<f64>,
    /// Semantic ECE over tail-class voxels.
    pub tail: Option<f64>,
    /// Geometric ECE (P(occupied)).
    pub geo: Option<f64>,
}

/// Serialised state of an [`EceAccumulator`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EceState {
    /// Classes and OOD ids.
    pub config: EceConfig,
    /// `sem` bins (ours).
    pub sem: EceBins,
    /// `tail` bins (ours).
    pub tail: EceBins,
    /// `geo` bins (ours).
    pub geo: EceBins,
    /// The bins of the released protocol; `None` in state files of format version 1, which
    /// predate it (and in whatever merges such a file): its figures are then unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub released: Option<EceVariants>,
    /// Frames added.
    pub frames: u64,
}

/// Accumulates the three ECE variants frame by frame.
#[derive(Clone, Debug, PartialEq)]
pub struct EceAccumulator {
    state: EceState,
    tail_mask: [bool; 256],
}

/// The bins of one frame (or of a merged accumulator), computed before anything is added:
/// what [`EceAccumulator::frame_bins`] returns where the probabilities are (the pipeline's
/// score stage), to be added exactly where the run is accumulated
/// ([`crate::EceInput::Bins`]). [`EceFrame::to_bytes`] is its fixed-size message form.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EceFrame {
    ours: EceVariants,
    released: Option<EceVariants>,
}

/// u64 words of one [`EceBins`] in [`EceFrame::to_bytes`]: the total, the counts, the correct
/// counts and the fixed-point sums (two words each, low first).
const BINS_WORDS: usize = 1 + 2 * ECE_BINS + 2 * ECE_BINS;

impl EceFrame {
    /// Bytes of [`EceFrame::to_bytes`]: a released flag word, then six [`EceBins`] (ours
    /// `sem`, `tail`, `geo`, then the released protocol's), little-endian u64 words.
    pub const BYTES: usize = 8 * (1 + 6 * BINS_WORDS);

    /// The fixed-size little-endian form (see [`EceFrame::BYTES`]).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w: Vec<u64> = Vec::with_capacity(Self::BYTES / 8);
        w.push(self.released.is_some() as u64);
        let empty = EceVariants::default();
        let released = self.released.as_ref().unwrap_or(&empty);
        for bins in [
            &self.ours.sem,
            &self.ours.tail,
            &self.ours.geo,
            &released.sem,
            &released.tail,
            &released.geo,
        ] {
            w.push(bins.total);
            w.extend_from_slice(&bins.count);
            w.extend_from_slice(&bins.correct);
            for s in bins.conf_sum {
                w.push(s as u64);
                w.push((s >> 64) as u64);
            }
        }
        w.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    /// Reads [`EceFrame::to_bytes`]' form back; `None` when `bytes` is not of that size or a
    /// flag is not 0 or 1.
    pub fn from_bytes(bytes: &[u8]) -> Option<EceFrame> {
        if bytes.len() != Self::BYTES {
            return None;
        }
        let w: Vec<u64> = bytes
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        if w[0] > 1 {
            return None;
        }
        let bins = |i: usize| {
            let v = &w[1 + i * BINS_WORDS..1 + (i + 1) * BINS_WORDS];
            let mut b = EceBins {
                total: v[0],
                ..EceBins::default()
            };
            b.count.copy_from_slice(&v[1..1 + ECE_BINS]);
            b.correct
                .copy_from_slice(&v[1 + ECE_BINS..1 + 2 * ECE_BINS]);
            for (j, s) in b.conf_sum.iter_mut().enumerate() {
                let lo = v[1 + 2 * ECE_BINS + 2 * j] as u128;
                let hi = v[2 + 2 * ECE_BINS + 2 * j] as u128;
                *s = lo | (hi << 64);
            }
            b
        };
        let variants = |i: usize| EceVariants {
            sem: bins(i),
            tail: bins(i + 1),
            geo: bins(i + 2),
        };
        Some(EceFrame {
            ours: variants(0),
            released: (w[0] == 1).then(|| variants(3)),
        })
    }
}

impl EceAccumulator {
    /// An empty accumulator.
    pub fn new(config: EceConfig) -> Result<Self> {
        Self::from_state(EceState {
            config,
            sem: EceBins::default(),
            tail: EceBins::default(),
            geo: EceBins::default(),
            released: Some(EceVariants::default()),
            frames: 0,
        })
    }

    /// Rebuilds an accumulator from saved state.
    pub fn from_state(state: EceState) -> Result<Self> {
        state.config.validate()?;
        let mut tail_mask = [false; 256];
        for &t in &state.config.tail_classes {
            tail_mask[t as usize] = true;
        }
        Ok(EceAccumulator { state, tail_mask })
    }

    /// The accumulated state (for saving).
    pub fn state(&self) -> &EceState {
        &self.state
    }

    /// Adds one frame. `probs` holds K x N class probabilities laid out class-major ([K, X, Y,
    /// Z] flattened); `gt` holds N training ids. On error nothing is added.
    pub fn add_frame(
        &mut self,
        frame: &str,
        dims: [usize; 3],
        probs: &[f32],
        gt: &[u8],
    ) -> Result<()> {
        let bins = self.frame_bins(frame, dims, probs, gt)?;
        let staged = self.stage(&bins, 1)?;
        self.apply(staged);
        Ok(())
    }

    /// The bins of one frame, nothing added: `probs` and `gt` as [`EceAccumulator::add_frame`]
    /// takes them. An accumulator of the same configuration adds them with the same result
    /// as adding the probabilities ([`crate::EceInput::Bins`]).
    pub fn frame_bins(
        &self,
        frame: &str,
        dims: [usize; 3],
        probs: &[f32],
        gt: &[u8],
    ) -> Result<EceFrame> {
        let n = check_len(frame, "gt", dims, gt.len())?;
        let k = self.state.config.num_classes;
        if probs.len() != k * n {
            return Err(MetricsError::Length {
                frame: frame.to_string(),
                what: "probs",
                expected: k * n,
                found: probs.len(),
                detail: format!("{k} classes x {n} voxels, class-major [K, X, Y, Z]"),
            });
        }
        let labels = &self.state.config.labels;
        let tail_mask = &self.tail_mask;
        let n_chunks = n.div_ceil(CHUNK);
        type ChunkErr = (usize, Option<usize>, u8); // (voxel, Some(class) for NaN | None for a bad gt, gt)
        let chunks: Vec<std::result::Result<(EceVariants, EceVariants), ChunkErr>> = (0..n_chunks)
            .into_par_iter()
            .map(|c| {
                let i0 = c * CHUNK;
                let i1 = (i0 + CHUNK).min(n);
                let len = i1 - i0;
                let mut best = vec![0f32; len];
                let mut arg = vec![0u8; len];
                let mut occ = vec![0f64; len];
                for class in 0..k {
                    let row = &probs[class * n + i0..class * n + i1];
                    // NaN, and anything outside [0, 1] (no softmax gives it; in the fixed-point
                    // sums an infinite or huge value would overflow).
                    // One branch-free test over the row (it vectorises), the search only when
                    // it fails.
                    let in_range = |v: &f32| *v >= 0.0 && *v <= 1.0;
                    if !row.iter().fold(true, |ok, v| ok & in_range(v)) {
                        let j = row.iter().position(|v| !in_range(v)).unwrap_or(0);
                        return Err((i0 + j, Some(class), 0));
                    }
                    if class == 0 {
                        best.copy_from_slice(row);
                        continue;
                    }
                    for j in 0..len {
                        let v = row[j];
                        if v > best[j] {
                            best[j] = v;
                            arg[j] = class as u8;
                        }
                        occ[j] += v as f64;
                    }
                }
                let (mut ours, mut released) = (EceVariants::default(), EceVariants::default());
                for j in 0..len {
                    let g = gt[i0 + j];
                    let ood = match labels.kind(g) {
                        GtKind::Ignore => continue,
                        GtKind::Invalid => return Err((i0 + j, None, g)),
                        GtKind::Class if g as usize >= k => return Err((i0 + j, None, g)),
                        GtKind::Empty | GtKind::Class => false,
                        GtKind::OodSeed | GtKind::OodOther => true,
                    };
                    let conf = best[j] as f64;
                    // Predicted ids are classes, below the OOD range: a GT OOD voxel is never
                    // correct.
                    let correct = arg[j] == g;
                    // Released: every voxel but 255; P(occupied) binned as is, GT OOD occupied.
                    released.sem.add_released(conf, correct);
                    if tail_mask[g as usize] || ood {
                        released.tail.add_released(conf, correct);
                    }
                    released.geo.add_released(occ[j], g != 0);
                    if ood {
                        continue;
                    }
                    ours.sem.add(conf, correct);
                    if tail_mask[g as usize] {
                        ours.tail.add(conf, correct);
                    }
                    let p = occ[j].clamp(0.0, 1.0);
                    let pred_occupied = p > 0.5;
                    ours.geo.add(p.max(1.0 - p), pred_occupied == (g != 0));
                }
                Ok((ours, released))
            })
            .collect();
        let (mut ours, mut released) = (EceVariants::default(), EceVariants::default());
        for chunk in chunks {
            match chunk {
                Ok((o, r)) => {
                    ours = ours.checked_merge(&o)?;
                    released = released.checked_merge(&r)?;
                }
                Err((index, Some(class), _)) => {
                    let value = probs[class * n + index];
                    return Err(MetricsError::BadProbability {
                        frame: frame.to_string(),
                        class,
                        index,
                        value,
                    });
                }
                Err((index, None, value)) => {
                    return Err(MetricsError::InvalidLabel {
                        frame: frame.to_string(),
                        what: "gt",
                        index,
                        value,
                        allowed: labels.allowed_gt(Some(k)),
                    });
                }
            }
        }
        Ok(EceFrame {
            ours,
            released: Some(released),
        })
    }

    /// The state after adding `bins` worth `frames` frames (checked, nothing changed yet).
    /// The released bins stay unknown once either side lacks them.
    pub(crate) fn stage(&self, bins: &EceFrame, frames: u64) -> Result<EceState> {
        let s = &self.state;
        let released = match (&s.released, &bins.released) {
            (Some(a), Some(b)) => Some(a.checked_merge(b)?),
            _ => None,
        };
        Ok(EceState {
            config: s.config.clone(),
            sem: s.sem.checked_merge(&bins.ours.sem)?,
            tail: s.tail.checked_merge(&bins.ours.tail)?,
            geo: s.geo.checked_merge(&bins.ours.geo)?,
            released,
            frames: s
                .frames
                .checked_add(frames)
                .ok_or(MetricsError::Overflow { what: "ECE frames" })?,
        })
    }

    /// Replaces the state by a staged one.
    pub(crate) fn apply(&mut self, state: EceState) {
        self.state = state;
    }

    /// The staged state of a merge with `other`.
    pub(crate) fn stage_merge(&self, other: &EceAccumulator) -> Result<EceState> {
        if self.state.config != other.state.config {
            return Err(MetricsError::Mismatch {
                field: "ece config",
                this: format!("{:?}", self.state.config),
                other: format!("{:?}", other.state.config),
            });
        }
        let o = &other.state;
        let bins = EceFrame {
            ours: EceVariants {
                sem: o.sem.clone(),
                tail: o.tail.clone(),
                geo: o.geo.clone(),
            },
            released: o.released.clone(),
        };
        self.stage(&bins, o.frames)
    }

    /// Adds the bins of `other` (same configuration). Exact.
    pub fn merge(&mut self, other: &EceAccumulator) -> Result<()> {
        let staged = self.stage_merge(other)?;
        self.apply(staged);
        Ok(())
    }

    /// The ECE figures of everything added so far, our protocol (GT OOD voxels left out).
    pub fn metrics(&self) -> EceMetrics {
        EceMetrics {
            sem: self.state.sem.ece(),
            tail: self.state.tail.ece(),
            geo: self.state.geo.ece(),
        }
    }

    /// The ECE figures of the released helper's protocol (every voxel but 255), or `None`
    /// when part of the state came from a file that predates it (format version 1).
    pub fn metrics_released(&self) -> Option<EceMetrics> {
        self.state.released.as_ref().map(EceVariants::metrics)
    }
}

/// Serde of the fixed-point sums as decimal strings (JSON numbers cannot hold u128 safely).
mod fixed_sums {
    use super::ECE_BINS;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u128; ECE_BINS], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| x.to_string()))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[u128; ECE_BINS], D::Error> {
        let strings = Vec::<String>::deserialize(d)?;
        if strings.len() != ECE_BINS {
            return Err(serde::de::Error::custom(format!(
                "expected {ECE_BINS} sums, found {}",
                strings.len()
            )));
        }
        let mut out = [0u128; ECE_BINS];
        for (o, s) in out.iter_mut().zip(&strings) {
            *o = s
                .parse()
                .map_err(|e| serde::de::Error::custom(format!("bad fixed-point sum {s:?}: {e}")))?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> EceConfig {
        EceConfig {
            num_classes: 2,
            tail_classes: vec![1],
            labels: LabelConfig::default(),
        }
    }

    #[test]
    fn bins_follow_linspace_edges() {
        assert_eq!(bin_of(0.0), None);
        assert_eq!(bin_of(1e-30), Some(0));
        assert_eq!(bin_of(1.0 / 15.0), Some(0)); // upper edge belongs to the lower bin
        assert_eq!(bin_of(1.0 / 15.0 + 1e-12), Some(1));
        assert_eq!(bin_of(0.5), Some(7));
        assert_eq!(bin_of(1.0), Some(14));
        assert_eq!(bin_of(1.0 + 1e-12), None);
        for i in 1..ECE_BINS {
            assert_eq!(bin_of(edge(i)), Some(i - 1));
        }
    }

    /// The fixed-point confidence from the float's bits equals the conversion through `as`,
    /// on every kind of value a sum may see and on a spread of others.
    #[test]
    fn fixed_point_from_the_bits_equals_the_float_conversion() {
        let slow = |c: f64| (c * 2f64.powi(FRAC_BITS)) as u128;
        let mut values = vec![
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            f64::from_bits(1),
            2f64.powi(-67),
            2f64.powi(-91),
            2f64.powi(-90),
            0.5,
            1.0 / 15.0,
            1.0 - f64::EPSILON,
            1.0,
            1.0 + 1e-9,
            2f64.powi(37),
            2f64.powi(38),
            1e300,
            f64::INFINITY,
            -1.0,
        ];
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..100_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let f = f32::from_bits((state >> 32) as u32 & 0x3fff_ffff); // [0, 2)
            values.push(f64::from(f));
            values.push((state >> 11) as f64 / (1u64 << 53) as f64);
        }
        for c in values {
            assert_eq!(to_fixed(c), slow(c), "{c:e}");
        }
    }

    /// Hand-worked, K = 2, two voxels, both GT 1:
    ///   voxel 0: p = (0.25, 0.75) -> argmax 1 (correct), conf 0.75, bin (0.733, 0.8]
    ///   voxel 1: p = (0.55, 0.45) -> argmax 0 (wrong),   conf 0.55, bin (0.533, 0.6]
    ///   ECE sem = (|1 - 0.75| + |0 - 0.55|) / 2 = 0.40; tail (class 1) is the same.
    ///   geo: P(occ) = 0.75 -> occupied, GT occupied: correct, conf 0.75;
    ///        P(occ) = 0.45 -> empty, GT occupied: wrong, conf 0.55 -> ECE geo = 0.40.
    /// A third voxel with GT 20 (OOD) and a fourth with GT 255 are left out.
    #[test]
    fn hand_worked_two_voxels() {
        let mut acc = EceAccumulator::new(config()).unwrap();
        let probs = [0.25f32, 0.55, 0.5, 0.5, 0.75, 0.45, 0.5, 0.5];
        acc.add_frame("f", [1, 1, 4], &probs, &[1, 1, 20, 255])
            .unwrap();
        let m = acc.metrics();
        for v in [m.sem, m.tail, m.geo] {
            assert!((v.unwrap() - 0.40).abs() < 1e-7, "{v:?}");
        }
        assert_eq!(acc.state().sem.total, 2);
    }

    #[test]
    fn released_bins_take_every_confidence() {
        assert_eq!(released_bin_of(-1.0), 0);
        assert_eq!(released_bin_of(0.0), 0);
        assert_eq!(released_bin_of(1e-30), 0);
        assert_eq!(released_bin_of(1.0 / 15.0), 0);
        assert_eq!(released_bin_of(1.0 / 15.0 + 1e-12), 1);
        assert_eq!(released_bin_of(1.0), 14);
        assert_eq!(released_bin_of(1.0 + 1e-7), 14);
        for i in 1..ECE_BINS {
            assert_eq!(released_bin_of(edge(i)), i - 1);
            assert_eq!(released_bin_of(edge(i) + 1e-12), i.min(ECE_BINS - 1));
        }
    }

    /// Hand-worked, K = 2 (class 1 tail), dyadic probabilities so every sum is exact:
    ///   a: p = (17/32, 15/32), GT 0;  b: p = (15/32, 17/32), GT 1;  c: p = (1, 0), GT 0;
    ///   d: p = (1/4, 3/4), GT 20 (OOD);  e: GT 255 (left out by both).
    /// Ours (a, b, c): sem: a, b correct at 17/32 (bin 7), c correct at 1 (bin 14):
    ///   (|2 - 34/32| + 0) / 3 = 0.3125; tail (b): |1 - 17/32| = 0.46875;
    ///   geo: a predicted empty (P = 15/32), b occupied, both correct at 17/32 (bin 7), c at 1:
    ///   0.3125.
    /// Released (a, b, c, d): sem adds d, wrong at 3/4 (bin 11): (30/32 + 3/4) / 4 = 0.421875;
    ///   tail is b and d: (15/32 + 3/4) / 2 = 0.609375; geo bins P itself: a (15/32) and b
    ///   (17/32) share bin 7 with one occupied: |1 - 1| = 0; c: P = 0 in bin 0, empty: 0;
    ///   d: P = 3/4, occupied (GT OOD): |1 - 3/4| = 1/4: 0.25 / 4 = 0.0625.
    #[test]
    fn hand_worked_released_protocol() {
        let mut acc = EceAccumulator::new(config()).unwrap();
        let probs = [
            17.0f32 / 32.0,
            15.0 / 32.0,
            1.0,
            0.25,
            0.5,
            15.0 / 32.0,
            17.0 / 32.0,
            0.0,
            0.75,
            0.5,
        ];
        acc.add_frame("f", [1, 1, 5], &probs, &[0, 1, 0, 20, 255])
            .unwrap();
        let (ours, released) = (acc.metrics(), acc.metrics_released().unwrap());
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-12;
        assert!(
            close(ours.sem, 0.3125) && close(ours.tail, 0.46875) && close(ours.geo, 0.3125),
            "{ours:?}"
        );
        assert!(
            close(released.sem, 0.421875)
                && close(released.tail, 0.609375)
                && close(released.geo, 0.0625),
            "{released:?}"
        );
        assert_eq!(
            (
                acc.state().sem.total,
                acc.state().released.as_ref().unwrap().sem.total
            ),
            (3, 4)
        );
    }

    #[test]
    fn released_bins_are_unknown_once_a_part_lacks_them() {
        let p = [0.3f32, 0.9, 0.7, 0.1];
        let mut a = EceAccumulator::new(config()).unwrap();
        a.add_frame("1", [1, 1, 2], &p, &[1, 20]).unwrap();
        let mut old = a.state().clone();
        old.released = None;
        let old = EceAccumulator::from_state(old).unwrap();
        let mut b = EceAccumulator::new(config()).unwrap();
        b.add_frame("2", [1, 1, 2], &p, &[1, 0]).unwrap();
        b.merge(&old).unwrap();
        assert!(b.metrics_released().is_none());
        assert!(b.metrics().sem.is_some());
        let json = serde_json::to_value(b.state()).unwrap();
        assert!(json.get("released").is_none(), "{json}");
    }

    #[test]
    fn nan_is_an_error_naming_frame_class_voxel() {
        let mut acc = EceAccumulator::new(config()).unwrap();
        let e = acc
            .add_frame("000010", [1, 1, 2], &[0.5, 0.5, 0.5, f32::NAN], &[0, 1])
            .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("000010") && msg.contains("class 1") && msg.contains("voxel 1"),
            "{msg}"
        );
        assert_eq!(acc.state().frames, 0);
    }

    #[test]
    fn merge_is_exact() {
        let mut a = EceAccumulator::new(config()).unwrap();
        let mut b = EceAccumulator::new(config()).unwrap();
        let mut single = EceAccumulator::new(config()).unwrap();
        let p1 = [0.3f32, 0.9, 0.7, 0.1];
        let p2 = [0.61f32, 0.2, 0.39, 0.8];
        a.add_frame("1", [1, 1, 2], &p1, &[1, 0]).unwrap();
        b.add_frame("2", [1, 1, 2], &p2, &[1, 1]).unwrap();
        single.add_frame("1", [1, 1, 2], &p1, &[1, 0]).unwrap();
        single.add_frame("2", [1, 1, 2], &p2, &[1, 1]).unwrap();
        a.merge(&b).unwrap();
        assert_eq!(a.state(), single.state());
        let json = serde_json::to_string(a.state()).unwrap();
        let back: EceState = serde_json::from_str(&json).unwrap();
        assert_eq!(&back, a.state());
    }
}
