//! Expected calibration error (REFERENCE.md section 5, "ECE", the released helper):
//! 15 equal-width confidence bins on (lo, hi], ECE = sum_b |B_b| * |acc_b - conf_b| / N.
//!
//! - `sem`: confidence = max softmax, correct = (argmax == GT); first maximum wins on ties.
//! - `tail`: as `sem`, only voxels whose GT is a tail class.
//! - `geo`: P(occupied) = sum of softmax[1..] (summed in f64 in class order, clamped to
//!   [0, 1] against rounding); predicted occupied iff P > 0.5; confidence = max(P, 1 - P);
//!   correct iff predicted occupancy == GT occupancy (GT != 0).
//! - GT 255 and GT OOD voxels are left out (N counts only the rest).
//! - Bin edges are e_i = i * (1/15) in f64 (what `numpy.linspace(0, 1, 16)` gives), e_15 = 1.
//!   A confidence <= 0 or > 1 falls in no bin but still counts in N, as in the released
//!   helper's `(conf > lo) & (conf <= hi)` masks.
//!
//! Merges are exact and order-independent: per bin the accumulator keeps the voxel count and
//! the number correct as u64, and the sum of confidences as a u128 fixed-point number in units
//! of 2^-90. Every f32 confidence >= 2^-67 and every f64 `geo` confidence (>= 0.5) is an exact
//! multiple of 2^-90, so these sums are exact; smaller confidences are truncated by < 2^-90.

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
        if let Some(&t) = self.tail_classes.iter().find(|&&t| t == 0 || t as usize >= k) {
            return Err(MetricsError::config("tail_classes", format!("id {t} is not in 1..={}", k - 1)));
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
        EceBins { total: 0, count: [0; ECE_BINS], correct: [0; ECE_BINS], conf_sum: [0; ECE_BINS] }
    }
}

impl EceBins {
    #[inline]
    fn add(&mut self, conf: f64, correct: bool) {
        self.total += 1;
        if let Some(b) = bin_of(conf) {
            self.count[b] += 1;
            self.correct[b] += correct as u64;
            self.conf_sum[b] += to_fixed(conf);
        }
    }

    fn checked_merge(&self, other: &EceBins) -> Result<EceBins> {
        let of = || MetricsError::Overflow { what: "ECE bins" };
        let mut out = self.clone();
        out.total = out.total.checked_add(other.total).ok_or_else(of)?;
        for b in 0..ECE_BINS {
            out.count[b] = out.count[b].checked_add(other.count[b]).ok_or_else(of)?;
            out.correct[b] = out.correct[b].checked_add(other.correct[b]).ok_or_else(of)?;
            out.conf_sum[b] = out.conf_sum[b].checked_add(other.conf_sum[b]).ok_or_else(of)?;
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
    if i >= ECE_BINS { 1.0 } else { i as f64 * (1.0 / ECE_BINS as f64) }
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

fn to_fixed(conf: f64) -> u128 {
    // Exact scaling by a power of two; `as` truncates toward zero (conf > 0 here).
    (conf * 2f64.powi(FRAC_BITS)) as u128
}

/// ECE figures of a run, fractions in [0, 1]; `None` where no voxel was evaluated.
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
    /// `sem` bins.
    pub sem: EceBins,
    /// `tail` bins.
    pub tail: EceBins,
    /// `geo` bins.
    pub geo: EceBins,
    /// Frames added.
    pub frames: u64,
}

/// Accumulates the three ECE variants frame by frame.
#[derive(Clone, Debug, PartialEq)]
pub struct EceAccumulator {
    state: EceState,
    tail_mask: [bool; 256],
}

/// Bins of one frame, computed before anything is added.
pub(crate) struct EceFrame {
    sem: EceBins,
    tail: EceBins,
    geo: EceBins,
}

impl EceAccumulator {
    /// An empty accumulator.
    pub fn new(config: EceConfig) -> Result<Self> {
        Self::from_state(EceState {
            config,
            sem: EceBins::default(),
            tail: EceBins::default(),
            geo: EceBins::default(),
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
    pub fn add_frame(&mut self, frame: &str, dims: [usize; 3], probs: &[f32], gt: &[u8]) -> Result<()> {
        let bins = self.count_frame(frame, dims, probs, gt)?;
        let staged = self.stage(&bins, 1)?;
        self.apply(staged);
        Ok(())
    }

    pub(crate) fn count_frame(&self, frame: &str, dims: [usize; 3], probs: &[f32], gt: &[u8]) -> Result<EceFrame> {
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
        let chunks: Vec<std::result::Result<EceFrame, ChunkErr>> = (0..n_chunks)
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
                    if let Some(j) = row.iter().position(|v| v.is_nan()) {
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
                let mut out = EceFrame { sem: EceBins::default(), tail: EceBins::default(), geo: EceBins::default() };
                for j in 0..len {
                    let g = gt[i0 + j];
                    match labels.kind(g) {
                        GtKind::Ignore | GtKind::OodSeed | GtKind::OodOther => continue,
                        GtKind::Invalid => return Err((i0 + j, None, g)),
                        GtKind::Class if g as usize >= k => return Err((i0 + j, None, g)),
                        GtKind::Empty | GtKind::Class => {}
                    }
                    let conf = best[j] as f64;
                    let correct = arg[j] == g;
                    out.sem.add(conf, correct);
                    if tail_mask[g as usize] {
                        out.tail.add(conf, correct);
                    }
                    let p = occ[j].clamp(0.0, 1.0);
                    let pred_occupied = p > 0.5;
                    out.geo.add(p.max(1.0 - p), pred_occupied == (g != 0));
                }
                Ok(out)
            })
            .collect();
        let mut total = EceFrame { sem: EceBins::default(), tail: EceBins::default(), geo: EceBins::default() };
        for chunk in chunks {
            match chunk {
                Ok(c) => {
                    total.sem = total.sem.checked_merge(&c.sem)?;
                    total.tail = total.tail.checked_merge(&c.tail)?;
                    total.geo = total.geo.checked_merge(&c.geo)?;
                }
                Err((index, Some(class), _)) => {
                    return Err(MetricsError::NanProbability { frame: frame.to_string(), class, index });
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
        Ok(total)
    }

    /// The state after adding `bins` worth `frames` frames (checked, nothing changed yet).
    pub(crate) fn stage(&self, bins: &EceFrame, frames: u64) -> Result<EceState> {
        let s = &self.state;
        Ok(EceState {
            config: s.config.clone(),
            sem: s.sem.checked_merge(&bins.sem)?,
            tail: s.tail.checked_merge(&bins.tail)?,
            geo: s.geo.checked_merge(&bins.geo)?,
            frames: s.frames.checked_add(frames).ok_or(MetricsError::Overflow { what: "ECE frames" })?,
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
        let bins = EceFrame { sem: o.sem.clone(), tail: o.tail.clone(), geo: o.geo.clone() };
        self.stage(&bins, o.frames)
    }

    /// Adds the bins of `other` (same configuration). Exact.
    pub fn merge(&mut self, other: &EceAccumulator) -> Result<()> {
        let staged = self.stage_merge(other)?;
        self.apply(staged);
        Ok(())
    }

    /// The ECE figures of everything added so far.
    pub fn metrics(&self) -> EceMetrics {
        EceMetrics { sem: self.state.sem.ece(), tail: self.state.tail.ece(), geo: self.state.geo.ece() }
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
            return Err(serde::de::Error::custom(format!("expected {ECE_BINS} sums, found {}", strings.len())));
        }
        let mut out = [0u128; ECE_BINS];
        for (o, s) in out.iter_mut().zip(&strings) {
            *o = s.parse().map_err(|e| serde::de::Error::custom(format!("bad fixed-point sum {s:?}: {e}")))?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> EceConfig {
        EceConfig { num_classes: 2, tail_classes: vec![1], labels: LabelConfig::default() }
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
        acc.add_frame("f", [1, 1, 4], &probs, &[1, 1, 20, 255]).unwrap();
        let m = acc.metrics();
        for v in [m.sem, m.tail, m.geo] {
            assert!((v.unwrap() - 0.40).abs() < 1e-7, "{v:?}");
        }
        assert_eq!(acc.state().sem.total, 2);
    }

    #[test]
    fn nan_is_an_error_naming_frame_class_voxel() {
        let mut acc = EceAccumulator::new(config()).unwrap();
        let e = acc.add_frame("000010", [1, 1, 2], &[0.5, 0.5, 0.5, f32::NAN], &[0, 1]).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("000010") && msg.contains("class 1") && msg.contains("voxel 1"), "{msg}");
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
