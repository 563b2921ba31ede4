//! A straightforward implementation of the released evaluation algorithm of the OOD metrics
//! (REFERENCE.md section 5), written independently of `proood-metrics` as the baseline and
//! the check of the metrics benchmark: per frame, dilate the OOD seeds with a cube (Chebyshev)
//! kernel and label every voxel for AuROC and each AuPRC_r; keep every evaluated voxel of
//! the run; rank all of them with one global sort by score, descending; then one running
//! count over the ranking, each group of equal scores one curve point taken after the whole
//! group (the project's deterministic tie rule; -0.0 and 0.0 are one score):
//!
//! - AuROC: (FPR_n, TPR_n) with (0, 0) prepended, trapezoid rule;
//! - AuPRC_r `released`: R_n = tp_n / (2 x #seeds), P_n = tp_n / (tp_n + fp_n), trapezoid
//!   between consecutive points, no point at recall 0;
//! - AuPRC_r `standard`: AP = sum_n (R_n - R_{n-1}) P_n with R_n = tp_n / #positives.
//!
//! Memory: 8 bytes per evaluated voxel of the whole run (the released code keeps every
//! score; this is what the bounded-memory accumulator avoids).

use crate::error::{Result, measurement};

/// Label sets per voxel: bit 0/1 AuROC positive/negative, bits 2 + 2i / 3 + 2i radius i.
const MAX_RADII: usize = 7;

/// The whole-run state of the straightforward evaluation.
#[derive(Debug, Default)]
pub struct NaiveOod {
    radii: Vec<u32>,
    ood_id: u8,
    ood_range: [u8; 2],
    /// (score, label-set bits) of every voxel evaluated by at least one set.
    entries: Vec<(f32, u16)>,
    seeds: u64,
    /// Positives per set: AuROC, then each radius.
    positives: Vec<u64>,
    negatives: Vec<u64>,
}

/// Results of [`NaiveOod::finish`]; `None` where undefined.
#[derive(Clone, Debug, PartialEq)]
pub struct NaiveMetrics {
    /// AuROC.
    pub auroc: Option<f64>,
    /// AuPRC_r released protocol, per radius.
    pub released: Vec<Option<f64>>,
    /// AuPRC_r standard protocol, per radius.
    pub standard: Vec<Option<f64>>,
}

impl NaiveOod {
    /// Radii in voxels (at most 7), the OOD id and the inclusive OOD range.
    pub fn new(radii: &[u32], ood_id: u8, ood_range: [u8; 2]) -> Result<NaiveOod> {
        if radii.len() > MAX_RADII {
            return Err(measurement(
                "naive evaluation",
                format!("{} radii, at most {MAX_RADII}", radii.len()),
            ));
        }
        Ok(NaiveOod {
            radii: radii.to_vec(),
            ood_id,
            ood_range,
            positives: vec![0; 1 + radii.len()],
            negatives: vec![0; 1 + radii.len()],
            ..NaiveOod::default()
        })
    }

    /// Adds one frame (C order over `dims`, z fastest).
    pub fn add_frame(&mut self, dims: [usize; 3], gt: &[u8], scores: &[f32]) -> Result<()> {
        let n = dims[0] * dims[1] * dims[2];
        if gt.len() != n || scores.len() != n {
            return Err(measurement(
                "naive evaluation",
                format!(
                    "grid {dims:?} is {n} voxels, gt {} and scores {}",
                    gt.len(),
                    scores.len()
                ),
            ));
        }
        if let Some(i) = scores.iter().position(|s| s.is_nan()) {
            return Err(measurement(
                "naive evaluation",
                format!("score of voxel {i} is NaN"),
            ));
        }
        let seed: Vec<bool> = gt.iter().map(|&g| g == self.ood_id).collect();
        self.seeds += seed.iter().filter(|&&s| s).count() as u64;
        let covers: Vec<Vec<bool>> = self
            .radii
            .iter()
            .map(|&r| dilate(&seed, dims, r as usize))
            .collect();
        let is_ood = |g: u8| g >= self.ood_range[0] && g <= self.ood_range[1];
        for i in 0..n {
            let g = gt[i];
            let mut bits = 0u16;
            if g != 255 {
                bits |= if is_ood(g) { 1 } else { 2 };
            }
            for (k, cover) in covers.iter().enumerate() {
                let pos = g == self.ood_id || (cover[i] && (g == 0 || g == 255));
                if pos {
                    bits |= 1 << (2 + 2 * k);
                } else if g != 255 {
                    bits |= 1 << (3 + 2 * k);
                }
            }
            if bits != 0 {
                for set in 0..=self.radii.len() {
                    self.positives[set] += u64::from(bits >> (2 * set) & 1);
                    self.negatives[set] += u64::from(bits >> (2 * set + 1) & 1);
                }
                // + 0.0 turns -0.0 into 0.0: one score.
                self.entries.push((scores[i] + 0.0, bits));
            }
        }
        Ok(())
    }

    /// One global sort, then the running counts.
    pub fn finish(mut self) -> NaiveMetrics {
        self.entries.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
        let sets = 1 + self.radii.len();
        let mut tp = vec![0u64; sets];
        let mut fp = vec![0u64; sets];
        let (mut roc, mut prev_roc) = (0.0f64, (0.0f64, 0.0f64));
        let mut released = vec![0.0f64; sets];
        let mut standard = vec![0.0f64; sets];
        let mut prev_pr: Vec<Option<(f64, f64)>> = vec![None; sets];
        let mut prev_std_recall = vec![0.0f64; sets];
        let mut i = 0;
        while i < self.entries.len() {
            let mut j = i;
            let mut touched = vec![false; sets];
            while j < self.entries.len() && self.entries[j].0 == self.entries[i].0 {
                let bits = self.entries[j].1;
                for s in 0..sets {
                    if bits >> (2 * s) & 1 == 1 {
                        tp[s] += 1;
                        touched[s] = true;
                    }
                    if bits >> (2 * s + 1) & 1 == 1 {
                        fp[s] += 1;
                        touched[s] = true;
                    }
                }
                j += 1;
            }
            i = j;
            if touched[0] && self.positives[0] > 0 && self.negatives[0] > 0 {
                let p = (
                    fp[0] as f64 / self.negatives[0] as f64,
                    tp[0] as f64 / self.positives[0] as f64,
                );
                roc += (p.0 - prev_roc.0) * (p.1 + prev_roc.1) / 2.0;
                prev_roc = p;
            }
            for s in 1..sets {
                if !touched[s] {
                    continue;
                }
                let precision = tp[s] as f64 / (tp[s] + fp[s]) as f64;
                let r_rel = tp[s] as f64 / (2.0 * self.seeds as f64);
                if let Some((r0, p0)) = prev_pr[s] {
                    released[s] += (r_rel - r0) * (precision + p0) / 2.0;
                }
                prev_pr[s] = Some((r_rel, precision));
                if self.positives[s] > 0 {
                    let r = tp[s] as f64 / self.positives[s] as f64;
                    standard[s] += (r - prev_std_recall[s]) * precision;
                    prev_std_recall[s] = r;
                }
            }
        }
        NaiveMetrics {
            auroc: (self.positives[0] > 0 && self.negatives[0] > 0).then_some(roc),
            released: (1..sets)
                .map(|s| (self.seeds > 0).then_some(released[s]))
                .collect(),
            standard: (1..sets)
                .map(|s| (self.positives[s] > 0).then_some(standard[s]))
                .collect(),
        }
    }
}

/// Cube dilation of radius `r` (Chebyshev ball = product of intervals): three 1-D passes,
/// each marking a voxel when any voxel within `r` along that axis is marked (prefix counts).
pub fn dilate(mask: &[bool], dims: [usize; 3], r: usize) -> Vec<bool> {
    let mut cur = mask.to_vec();
    let strides = [dims[1] * dims[2], dims[2], 1];
    for axis in 0..3 {
        let len = dims[axis];
        let stride = strides[axis];
        let mut next = vec![false; cur.len()];
        let mut prefix = vec![0u32; len + 1];
        for start in 0..cur.len() {
            // `start` is the first voxel of a line along `axis` when its coordinate there is 0.
            if (start / stride) % len != 0 {
                continue;
            }
            for k in 0..len {
                prefix[k + 1] = prefix[k] + u32::from(cur[start + k * stride]);
            }
            for k in 0..len {
                let (lo, hi) = (k.saturating_sub(r), (k + r).min(len - 1));
                next[start + k * stride] = prefix[hi + 1] > prefix[lo];
            }
        }
        cur = next;
    }
    cur
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand-worked: AuROC of scores 0.9 (pos), 0.8 (pos), 0.8 (neg), 0.1 (neg) is 0.875 (see
    /// crates/metrics curves.rs for the same case); one-voxel radius-1 dilation covers 3 x 3 x 3.
    #[test]
    fn auroc_and_dilation_by_hand() {
        let mut e = NaiveOod::new(&[], 20, [20, 254]).unwrap();
        e.add_frame([1, 1, 4], &[20, 20, 1, 0], &[0.9, 0.8, 0.8, 0.1])
            .unwrap();
        assert_eq!(e.finish().auroc, Some(0.875));
        let mut m = vec![false; 125];
        m[62] = true; // centre of 5 x 5 x 5
        let d = dilate(&m, [5, 5, 5], 1);
        assert_eq!(d.iter().filter(|&&x| x).count(), 27);
        assert!(d[(1 * 5 + 1) * 5 + 1] && !d[0]);
    }

    /// AuPRC_r by hand, grid 1 x 1 x 5, GT [20, 1, 0, 0, 0], radius 1 (covers voxel 1, a
    /// class, which stays negative), scores [0.9, 0.5, 0.1, 0.1, 0.1]: points 0.9 -> tp 1 fp 0
    /// (P 1, released R 1/2); 0.5 -> tp 1 fp 1 (P 0.5, R 1/2); 0.1 -> tp 1 fp 4 (P 0.2, R 1/2).
    /// Released area: every trapezoid has zero width, 0. Standard AP: R goes 0 -> 1 at P 1, 1.
    #[test]
    fn auprc_by_hand() {
        let mut e = NaiveOod::new(&[1], 20, [20, 254]).unwrap();
        e.add_frame([1, 1, 5], &[20, 1, 0, 0, 0], &[0.9, 0.5, 0.1, 0.1, 0.1])
            .unwrap();
        let m = e.finish();
        assert_eq!(m.released, vec![Some(0.0)]);
        assert_eq!(m.standard, vec![Some(1.0)]);
    }
}
