//! Semantic scene completion metrics (REFERENCE.md section 5, "SSC"): geometry IoU, per-class
//! IoU, mIoU and tail mIoU from one K x K confusion matrix accumulated over all frames.
//!
//! - Counts are summed over all frames (u64) and divided once at the end, never a mean of
//!   per-frame IoUs; merging two accumulators adds their matrices, so merges are exact.
//! - Per-class IoU is the released formula tp / (tp + fp + fn + 1e-5): a class absent from
//!   both ground truth and prediction scores 0 and still counts in the means.
//! - Geometry IoU is tp / (tp + fp + fn) of occupied (id != 0) vs empty, 0 when the
//!   denominator is 0.
//! - Ground truth 255 is ignored. **Ground-truth OOD voxels (the OOD range, default
//!   20..=254) are left out of every SSC figure.** This is a deliberate departure from the
//!   released code, which counts GT 20 as occupied and as a false positive of whatever class
//!   is predicted there; reports must say so.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::labels::{GtKind, LabelConfig, check_len};
use crate::named::NamedValues;

/// The epsilon of the released per-class IoU formula.
pub const CLASS_IOU_EPS: f64 = 1e-5;

/// Voxels per parallel work item.
const CHUNK: usize = 1 << 15;

/// Classes, tail classes and OOD ids of one benchmark.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SscConfig {
    /// Names of training ids 0..K-1 (id 0 is "empty"); K = the number of names.
    /// Example: `["empty", "car", ...]`.
    pub class_names: Vec<String>,
    /// Training ids of the tail classes (each in 1..K-1). Example: `[2, 3, 4]`.
    pub tail_classes: Vec<u8>,
    /// OOD ids of the ground truth.
    pub labels: LabelConfig,
}

impl SscConfig {
    /// K, the number of training ids including empty.
    pub fn num_classes(&self) -> usize {
        self.class_names.len()
    }

    /// Checks K >= 2, K <= first OOD id, unique names, tail ids in 1..K-1 without repeats.
    pub fn validate(&self) -> Result<()> {
        self.labels.validate()?;
        let k = self.num_classes();
        if k < 2 || k > self.labels.ood_range[0] as usize {
            return Err(MetricsError::config(
                "class_names",
                format!(
                    "{k} classes given; need 2..={} (ids must stay below the OOD range)",
                    self.labels.ood_range[0]
                ),
            ));
        }
        for (i, name) in self.class_names.iter().enumerate() {
            if self.class_names[..i].contains(name) {
                return Err(MetricsError::config(
                    "class_names",
                    format!("name {name:?} appears twice"),
                ));
            }
        }
        for (i, &t) in self.tail_classes.iter().enumerate() {
            if t == 0 || t as usize >= k {
                return Err(MetricsError::config(
                    "tail_classes",
                    format!("id {t} is not a class id in 1..={}", k - 1),
                ));
            }
            if self.tail_classes[..i].contains(&t) {
                return Err(MetricsError::config(
                    "tail_classes",
                    format!("id {t} appears twice"),
                ));
            }
        }
        Ok(())
    }
}

/// SSC figures of a run, fractions in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SscMetrics {
    /// Geometry IoU, occupied vs empty.
    pub iou: f64,
    /// Mean of the per-class IoUs over classes 1..K-1.
    pub miou: f64,
    /// Mean over the tail classes; `None` when no tail class is configured.
    pub tail_miou: Option<f64>,
    /// IoU of classes 1..K-1 by name, in id order.
    pub per_class: NamedValues<f64>,
}

/// Serialised state of an [`SscAccumulator`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SscState {
    /// Classes and OOD ids.
    pub config: SscConfig,
    /// Confusion matrix, row = ground truth, column = prediction, K x K row-major.
    pub confusion: Vec<u64>,
    /// Ground-truth OOD voxels left out.
    pub ood_voxels: u64,
    /// Ground-truth 255 voxels left out.
    pub ignored_voxels: u64,
    /// Frames added.
    pub frames: u64,
}

/// Accumulates the SSC confusion matrix frame by frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SscAccumulator {
    state: SscState,
    /// Row index for each ground-truth byte, or one of the `ROW_*` markers.
    rows: [u16; 256],
}

const ROW_IGNORE: u16 = u16::MAX;
const ROW_OOD: u16 = u16::MAX - 1;
const ROW_INVALID: u16 = u16::MAX - 2;

/// The counts of one frame, computed before anything is added (so a bad frame adds nothing).
pub(crate) struct SscFrame {
    confusion: Vec<u64>,
    ood: u64,
    ignored: u64,
}

impl SscAccumulator {
    /// An empty accumulator.
    pub fn new(config: SscConfig) -> Result<Self> {
        config.validate()?;
        let k = config.num_classes();
        Self::from_state(SscState {
            config,
            confusion: vec![0; k * k],
            ood_voxels: 0,
            ignored_voxels: 0,
            frames: 0,
        })
    }

    /// Rebuilds an accumulator from saved state, checking its shape.
    pub fn from_state(state: SscState) -> Result<Self> {
        state.config.validate()?;
        let k = state.config.num_classes();
        if state.confusion.len() != k * k {
            return Err(MetricsError::config(
                "confusion",
                format!("has {} entries, expected {k} x {k}", state.confusion.len()),
            ));
        }
        let mut rows = [ROW_INVALID; 256];
        for (id, row) in rows.iter_mut().enumerate() {
            let id = id as u8;
            *row = match state.config.labels.kind(id) {
                GtKind::Empty => 0,
                GtKind::Class if (id as usize) < k => id as u16,
                GtKind::Class | GtKind::Invalid => ROW_INVALID,
                GtKind::OodSeed | GtKind::OodOther => ROW_OOD,
                GtKind::Ignore => ROW_IGNORE,
            };
        }
        Ok(SscAccumulator { state, rows })
    }

    /// The configuration.
    pub fn config(&self) -> &SscConfig {
        &self.state.config
    }

    /// The accumulated state (for saving).
    pub fn state(&self) -> &SscState {
        &self.state
    }

    /// Adds one frame: `gt` and `pred` are training ids, C order over (x, y, z).
    /// On error nothing is added.
    pub fn add_frame(
        &mut self,
        frame: &str,
        dims: [usize; 3],
        gt: &[u8],
        pred: &[u8],
    ) -> Result<()> {
        let counts = self.count_frame(frame, dims, gt, pred)?;
        let staged = self.stage(&counts, 1)?;
        self.apply(staged);
        Ok(())
    }

    pub(crate) fn count_frame(
        &self,
        frame: &str,
        dims: [usize; 3],
        gt: &[u8],
        pred: &[u8],
    ) -> Result<SscFrame> {
        check_len(frame, "gt", dims, gt.len())?;
        check_len(frame, "pred", dims, pred.len())?;
        let k = self.state.config.num_classes();
        let rows = &self.rows;
        let chunks: Vec<std::result::Result<SscFrame, (usize, &'static str, u8)>> = gt
            .par_chunks(CHUNK)
            .zip(pred.par_chunks(CHUNK))
            .enumerate()
            .map(|(c, (g, p))| {
                let mut out = SscFrame {
                    confusion: vec![0u64; k * k],
                    ood: 0,
                    ignored: 0,
                };
                for (j, (&gv, &pv)) in g.iter().zip(p).enumerate() {
                    let row = rows[gv as usize];
                    if (pv as usize) >= k {
                        return Err((c * CHUNK + j, "pred", pv));
                    }
                    match row {
                        ROW_IGNORE => out.ignored += 1,
                        ROW_OOD => out.ood += 1,
                        ROW_INVALID => return Err((c * CHUNK + j, "gt", gv)),
                        r => out.confusion[r as usize * k + pv as usize] += 1,
                    }
                }
                Ok(out)
            })
            .collect();
        let mut total = SscFrame {
            confusion: vec![0u64; k * k],
            ood: 0,
            ignored: 0,
        };
        for chunk in chunks {
            match chunk {
                Ok(c) => {
                    for (t, v) in total.confusion.iter_mut().zip(&c.confusion) {
                        *t += v;
                    }
                    total.ood += c.ood;
                    total.ignored += c.ignored;
                }
                Err((index, what, value)) => {
                    let allowed = if what == "pred" {
                        format!("predicted training ids 0..={}", k - 1)
                    } else {
                        self.state.config.labels.allowed_gt(Some(k))
                    };
                    return Err(MetricsError::InvalidLabel {
                        frame: frame.to_string(),
                        what,
                        index,
                        value,
                        allowed,
                    });
                }
            }
        }
        Ok(total)
    }

    /// The state after adding counts worth `frames` frames (checked, nothing changed yet).
    pub(crate) fn stage(&self, counts: &SscFrame, frames: u64) -> Result<SscState> {
        let of = |what| move || MetricsError::Overflow { what };
        let s = &self.state;
        let confusion = s
            .confusion
            .iter()
            .zip(&counts.confusion)
            .map(|(t, v)| t.checked_add(*v).ok_or_else(of("SSC confusion matrix")))
            .collect::<Result<Vec<u64>>>()?;
        Ok(SscState {
            config: s.config.clone(),
            confusion,
            ood_voxels: s
                .ood_voxels
                .checked_add(counts.ood)
                .ok_or_else(of("SSC OOD voxels"))?,
            ignored_voxels: s
                .ignored_voxels
                .checked_add(counts.ignored)
                .ok_or_else(of("SSC ignored voxels"))?,
            frames: s.frames.checked_add(frames).ok_or_else(of("SSC frames"))?,
        })
    }

    /// Replaces the state by a staged one.
    pub(crate) fn apply(&mut self, state: SscState) {
        self.state = state;
    }

    /// The staged state of a merge with `other`.
    pub(crate) fn stage_merge(&self, other: &SscAccumulator) -> Result<SscState> {
        if self.state.config != other.state.config {
            return Err(MetricsError::Mismatch {
                field: "ssc config",
                this: format!("{:?}", self.state.config),
                other: format!("{:?}", other.state.config),
            });
        }
        let o = &other.state;
        let counts = SscFrame {
            confusion: o.confusion.clone(),
            ood: o.ood_voxels,
            ignored: o.ignored_voxels,
        };
        self.stage(&counts, o.frames)
    }

    /// Adds the counts of `other` (same configuration). Exact.
    pub fn merge(&mut self, other: &SscAccumulator) -> Result<()> {
        let staged = self.stage_merge(other)?;
        self.apply(staged);
        Ok(())
    }

    /// The SSC figures of everything added so far.
    pub fn metrics(&self) -> SscMetrics {
        let k = self.state.config.num_classes();
        let m = &self.state.confusion;
        let (mut tp, mut fp, mut fneg) = (0u64, 0u64, 0u64);
        for g in 0..k {
            for p in 0..k {
                let v = m[g * k + p];
                match (g != 0, p != 0) {
                    (true, true) => tp += v,
                    (false, true) => fp += v,
                    (true, false) => fneg += v,
                    (false, false) => {}
                }
            }
        }
        let denom = tp + fp + fneg;
        let iou = if denom == 0 {
            0.0
        } else {
            tp as f64 / denom as f64
        };
        let class_iou = |c: usize| -> f64 {
            let tp = m[c * k + c];
            let col: u64 = (0..k).map(|g| m[g * k + c]).sum();
            let row: u64 = m[c * k..(c + 1) * k].iter().sum();
            let fp = col - tp;
            let fneg = row - tp;
            tp as f64 / (tp as f64 + fp as f64 + fneg as f64 + CLASS_IOU_EPS)
        };
        let ious: Vec<f64> = (1..k).map(class_iou).collect();
        let miou = ious.iter().sum::<f64>() / ious.len() as f64;
        let tail = &self.state.config.tail_classes;
        let tail_miou = if tail.is_empty() {
            None
        } else {
            Some(tail.iter().map(|&t| ious[t as usize - 1]).sum::<f64>() / tail.len() as f64)
        };
        let per_class = NamedValues(
            self.state.config.class_names[1..]
                .iter()
                .cloned()
                .zip(ious.iter().copied())
                .collect(),
        );
        SscMetrics {
            iou,
            miou,
            tail_miou,
            per_class,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_config() -> SscConfig {
        SscConfig {
            class_names: vec!["empty".into(), "a".into(), "b".into()],
            tail_classes: vec![2],
            labels: LabelConfig::default(),
        }
    }

    /// Hand-worked: gt  = [0, 1, 1, 2, 255, 20, 21]
    ///              pred = [0, 1, 2, 2, 1,   1,  0]
    /// Left out: 255 (ignored) and 20, 21 (OOD). Kept pairs (gt, pred):
    /// (0,0) (1,1) (1,2) (2,2).
    /// class a: tp 1, fp 0, fn 1 -> 1 / (2 + 1e-5); class b: tp 1, fp 1, fn 0 -> 1 / (2 + 1e-5).
    /// geometry: tp 3 ((1,1), (1,2), (2,2)), fp 0, fn 0 -> 1.
    #[test]
    fn hand_worked_frame() {
        let mut acc = SscAccumulator::new(tiny_config()).unwrap();
        acc.add_frame(
            "f",
            [1, 1, 7],
            &[0, 1, 1, 2, 255, 20, 21],
            &[0, 1, 2, 2, 1, 1, 0],
        )
        .unwrap();
        let m = acc.metrics();
        let half = 1.0 / (2.0 + 1e-5);
        assert_eq!(m.iou, 1.0);
        assert!((m.per_class.get("a").unwrap() - half).abs() < 1e-15);
        assert!((m.per_class.get("b").unwrap() - half).abs() < 1e-15);
        assert!((m.miou - half).abs() < 1e-15);
        assert!((m.tail_miou.unwrap() - half).abs() < 1e-15);
        assert_eq!(acc.state().ood_voxels, 2);
        assert_eq!(acc.state().ignored_voxels, 1);
    }

    /// A class absent from GT and prediction scores 0 (0 / (0 + 1e-5)) and counts in the mean:
    /// class a perfect (tp 2 -> 2 / (2 + 1e-5)), class b absent -> mIoU = (2 / 2.00001) / 2.
    #[test]
    fn absent_class_counts_zero() {
        let mut acc = SscAccumulator::new(tiny_config()).unwrap();
        acc.add_frame("f", [2, 1, 1], &[1, 1], &[1, 1]).unwrap();
        let m = acc.metrics();
        assert_eq!(*m.per_class.get("b").unwrap(), 0.0);
        assert!((m.miou - (2.0 / (2.0 + 1e-5)) / 2.0).abs() < 1e-15);
        assert_eq!(m.tail_miou, Some(0.0));
    }

    #[test]
    fn bad_values_are_errors_and_add_nothing() {
        let mut acc = SscAccumulator::new(tiny_config()).unwrap();
        let e = acc
            .add_frame("000005", [1, 1, 3], &[0, 5, 1], &[0, 0, 0])
            .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("000005") && msg.contains("value 5") && msg.contains("voxel 1"),
            "{msg}"
        );
        let e = acc
            .add_frame("000005", [1, 1, 3], &[0, 1, 1], &[0, 3, 0])
            .unwrap_err();
        assert!(e.to_string().contains("`pred` value 3"), "{e}");
        assert!(
            acc.add_frame("f", [1, 1, 4], &[0, 1, 1], &[0, 1, 1])
                .is_err()
        );
        assert_eq!(acc.state().frames, 0);
        assert!(acc.state().confusion.iter().all(|&c| c == 0));
    }

    #[test]
    fn merge_equals_single() {
        let gt = [0u8, 1, 2, 2, 1, 0, 255, 20];
        let pred = [0u8, 1, 2, 1, 1, 2, 0, 1];
        let mut single = SscAccumulator::new(tiny_config()).unwrap();
        single.add_frame("a", [1, 1, 8], &gt, &pred).unwrap();
        single.add_frame("b", [1, 1, 8], &pred, &pred).unwrap();
        let mut left = SscAccumulator::new(tiny_config()).unwrap();
        left.add_frame("a", [1, 1, 8], &gt, &pred).unwrap();
        let mut right = SscAccumulator::new(tiny_config()).unwrap();
        right.add_frame("b", [1, 1, 8], &pred, &pred).unwrap();
        left.merge(&right).unwrap();
        assert_eq!(left, single);
        assert_eq!(left.state().frames, 2);
    }
}
