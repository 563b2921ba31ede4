//! Threshold calibration for the candidates: pools the voxel scores of a labelled split and
//! picks the threshold that reaches a target voxel-level recall or precision.
//!
//! Voxels are evaluated as for AuROC (REFERENCE.md section 5, `proood-metrics`): GT 255 is
//! dropped, GT OOD ids (20..=254) are positives, every other voxel (GT-empty included) is a
//! negative, all frames pooled. Scores are ranked descending and each group of equal scores
//! is one operating point, taken after the whole group (the tie rule of `proood-metrics`):
//! at the group of score `s`, the selected voxels are those with score >= `s`, with
//! precision tp / (tp + fp) and recall tp / #positives.
//!
//! - `Target::Recall(r)`: the first (highest-score) point with recall >= r (the highest
//!   threshold that reaches it);
//! - `Target::Precision(p)`: the deepest point with precision >= p (the most recall at that
//!   precision; precision is not monotone along the ranking).
//!
//! Candidates select `score > threshold`, so the returned threshold is the f32 just below
//! `s` (`s.next_down()`): exactly the voxels with score >= `s` pass.
//!
//! Memory: one (score, positives, negatives) entry per distinct score of each frame, merged
//! as frames come in (about 20 bytes per distinct score of the split; in memory, no spill).

use crate::error::{LabellingError, Result, check_len};
use proood_formats::dataset::Dataset;
use serde::{Deserialize, Serialize};

/// What the threshold must reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Voxel-level recall in (0, 1].
    Recall(f64),
    /// Voxel-level precision in (0, 1].
    Precision(f64),
}

/// Order-preserving key of a score (NaN is rejected before; -0.0 and 0.0 are one key).
fn key(s: f32) -> u32 {
    let b = (s + 0.0).to_bits();
    if b >> 31 == 1 { !b } else { b | 0x8000_0000 }
}

fn unkey(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & 0x7fff_ffff } else { !k })
}

/// The pooled (score, positives, negatives) counts of a split.
#[derive(Debug, Clone, Default)]
pub struct ScorePool {
    entries: Vec<(u32, u64, u64)>,
    sorted_len: usize,
    frames: u64,
}

impl ScorePool {
    /// An empty pool.
    pub fn new() -> Self {
        Self::default()
    }

    /// Frames added.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Adds one frame: training-id ground truth and scores over the dataset grid.
    pub fn add_frame(
        &mut self,
        dataset: &Dataset,
        frame_id: &str,
        gt: &[u8],
        scores: &[f32],
    ) -> Result<()> {
        let dims = dataset.grid.dims;
        check_len(&format!("ground truth of {frame_id}"), dims, gt.len())?;
        check_len(&format!("scores of {frame_id}"), dims, scores.len())?;
        let mut tagged: Vec<u64> = Vec::with_capacity(gt.len());
        for (i, (&g, &s)) in gt.iter().zip(scores).enumerate() {
            if s.is_nan() {
                return Err(LabellingError::NaN {
                    what: format!("scores of {frame_id}"),
                    voxel: i,
                });
            }
            if g == dataset.ignore_id {
                continue;
            }
            tagged.push(u64::from(key(s)) << 1 | u64::from(dataset.is_ood_id(g)));
        }
        tagged.sort_unstable();
        let mut i = 0;
        while i < tagged.len() {
            let k = (tagged[i] >> 1) as u32;
            let (mut pos, mut neg) = (0u64, 0u64);
            while i < tagged.len() && (tagged[i] >> 1) as u32 == k {
                if tagged[i] & 1 == 1 {
                    pos += 1
                } else {
                    neg += 1
                }
                i += 1;
            }
            self.entries.push((k, pos, neg));
        }
        self.frames += 1;
        if self.entries.len() > 2 * self.sorted_len.max(1 << 20) {
            self.compact();
        }
        Ok(())
    }

    /// Adds another pool (e.g. another shard's).
    pub fn merge(&mut self, other: &ScorePool) {
        self.entries.extend_from_slice(&other.entries);
        self.frames += other.frames;
        self.compact();
    }

    /// Sorts by key and merges equal keys.
    fn compact(&mut self) {
        self.entries.sort_unstable_by_key(|e| e.0);
        let mut out: Vec<(u32, u64, u64)> = Vec::with_capacity(self.entries.len());
        for &(k, p, n) in &self.entries {
            match out.last_mut() {
                Some(last) if last.0 == k => {
                    last.1 += p;
                    last.2 += n;
                }
                _ => out.push((k, p, n)),
            }
        }
        self.entries = out;
        self.sorted_len = self.entries.len();
    }

    /// Distinct scores pooled so far (after merging equal ones).
    pub fn distinct_scores(&mut self) -> usize {
        self.compact();
        self.entries.len()
    }
}

/// A chosen threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// "recall" or "precision".
    pub target: String,
    /// The value asked for.
    pub target_value: f64,
    /// Candidate voxels are those with score > threshold (`candidates_threshold`).
    pub threshold: f32,
    /// The lowest selected score: score >= this is selected.
    pub operating_score: f32,
    /// Voxel-level precision there.
    pub precision: f64,
    /// Voxel-level recall there.
    pub recall: f64,
    /// Selected positives.
    pub true_positives: u64,
    /// Selected negatives.
    pub false_positives: u64,
    /// Positives of the split.
    pub positives: u64,
    /// Negatives of the split.
    pub negatives: u64,
    /// Frames pooled.
    pub frames: u64,
}

/// The threshold of `target` on `pool` (see the module docs).
pub fn calibrate(pool: &mut ScorePool, target: Target) -> Result<Calibration> {
    let (name, value) = match target {
        Target::Recall(r) => ("recall", r),
        Target::Precision(p) => ("precision", p),
    };
    if !(value > 0.0 && value <= 1.0) {
        return Err(LabellingError::Invalid(format!(
            "target {name} must be in (0, 1], found {value}"
        )));
    }
    pool.compact();
    let positives: u64 = pool.entries.iter().map(|e| e.1).sum();
    let negatives: u64 = pool.entries.iter().map(|e| e.2).sum();
    if positives == 0 {
        return Err(LabellingError::Invalid(format!(
            "no ground-truth OOD voxel in the {} labelled frames: a threshold for a target {name} needs anomalies",
            pool.frames
        )));
    }
    let (mut tp, mut fp) = (0u64, 0u64);
    let mut best: Option<Calibration> = None;
    for &(k, p, n) in pool.entries.iter().rev() {
        tp += p;
        fp += n;
        let precision = tp as f64 / (tp + fp) as f64;
        let recall = tp as f64 / positives as f64;
        let s = unkey(k);
        let point = || Calibration {
            target: name.to_owned(),
            target_value: value,
            threshold: s.next_down(),
            operating_score: s,
            precision,
            recall,
            true_positives: tp,
            false_positives: fp,
            positives,
            negatives,
            frames: pool.frames,
        };
        match target {
            Target::Recall(r) if recall >= r => return Ok(point()),
            Target::Precision(q) if precision >= q => best = Some(point()),
            _ => {}
        }
    }
    best.ok_or_else(|| {
        LabellingError::Invalid(format!(
            "no threshold reaches {name} {value} on the {} labelled frames",
            pool.frames
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proood_formats::grid::GridSpec;

    #[test]
    fn hand_worked_points_with_ties() {
        let mut d = Dataset::builtin("vaa-kitti").unwrap();
        d.grid = GridSpec::kitti_extent([2, 2, 2]);
        // scores: 0.9 pos, 0.8 pos, 0.8 neg (tie), 0.5 pos, 0.3 neg, 0.1 neg, 255 ignored, -0.0 neg
        let gt = [20, 21, 1, 20, 0, 9, 255, 0];
        let scores = [0.9, 0.8, 0.8, 0.5, 0.3, 0.1, 5.0, -0.0];
        let mut pool = ScorePool::new();
        pool.add_frame(&d, "f", &gt, &scores).unwrap();
        // Recall 0.5 needs 2 of 3 positives: the 0.8 group (tp 2, fp 1).
        let c = calibrate(&mut pool, Target::Recall(0.5)).unwrap();
        assert_eq!(
            (c.operating_score, c.true_positives, c.false_positives),
            (0.8, 2, 1)
        );
        assert!(c.threshold < 0.8 && c.threshold.next_up() == 0.8);
        // Precision 0.75: points 1.0 (0.9), 0.667 (0.8), 0.75 (0.5): the deepest is 0.5.
        let c = calibrate(&mut pool, Target::Precision(0.75)).unwrap();
        assert_eq!((c.operating_score, c.recall), (0.5, 1.0));
        assert_eq!((c.positives, c.negatives, c.frames), (3, 4, 1));
        assert!(calibrate(&mut pool, Target::Recall(0.0)).is_err());
        let mut none = ScorePool::new();
        none.add_frame(&d, "f", &[0; 8], &[0.0; 8]).unwrap();
        assert!(
            calibrate(&mut none, Target::Recall(0.5))
                .unwrap_err()
                .to_string()
                .contains("no ground-truth OOD voxel")
        );
        // -0.0 and 0.0 are one score; merging pools sums the groups.
        let mut other = ScorePool::new();
        other.add_frame(&d, "g", &[0; 8], &[0.0; 8]).unwrap();
        pool.merge(&other);
        assert_eq!(pool.distinct_scores(), 6);
        assert_eq!(pool.frames(), 2);
    }
}
