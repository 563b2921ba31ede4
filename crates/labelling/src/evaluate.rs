//! Object-level evaluation of OOD candidates against ground-truth anomalies.
//!
//! GT objects are the 26-connected components of the frame's GT OOD voxels (training ids
//! in the dataset's OOD range, 20..=254 in the VAA sets, 255 excluded), of any size. The
//! overlap rule is **at least one shared voxel** (exact on the grid, unlike a box IoU that
//! counts two diagonal boxes as overlapping): a GT object is *recalled* when some candidate
//! has a voxel in it; a candidate is a *false positive* when none of its voxels is a GT OOD
//! voxel. Recall = recalled / GT objects over all frames; FP per frame = false positives /
//! frames evaluated. Counts are integers, so [`ObjectCounts::merge`] is exact and
//! order-independent.

use crate::candidates::Detection;
use crate::components::{Connectivity, components};
use crate::error::{Result, check_len};
use proood_formats::dataset::Dataset;
use serde::{Deserialize, Serialize};

/// Object-level counts, summed over frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectCounts {
    /// Frames evaluated (with ground truth).
    pub frames: u64,
    /// GT anomaly objects.
    pub gt_objects: u64,
    /// GT objects overlapped by a candidate.
    pub gt_recalled: u64,
    /// Candidates.
    pub candidates: u64,
    /// Candidates overlapping no GT object.
    pub false_positives: u64,
}

impl ObjectCounts {
    /// Adds another set of counts (another frame, shard or run).
    pub fn merge(&mut self, other: &ObjectCounts) {
        self.frames += other.frames;
        self.gt_objects += other.gt_objects;
        self.gt_recalled += other.gt_recalled;
        self.candidates += other.candidates;
        self.false_positives += other.false_positives;
    }

    /// Recalled / GT objects; `None` without GT objects.
    pub fn recall(&self) -> Option<f64> {
        (self.gt_objects > 0).then(|| self.gt_recalled as f64 / self.gt_objects as f64)
    }

    /// False positives per frame; `None` without frames.
    pub fn fp_per_frame(&self) -> Option<f64> {
        (self.frames > 0).then(|| self.false_positives as f64 / self.frames as f64)
    }

    /// Candidates overlapping a GT object / candidates; `None` without candidates.
    pub fn precision(&self) -> Option<f64> {
        (self.candidates > 0)
            .then(|| (self.candidates - self.false_positives) as f64 / self.candidates as f64)
    }
}

/// The counts of one frame: its `detection` against its ground truth `gt` (training ids).
pub fn evaluate_frame(
    dataset: &Dataset,
    frame_id: &str,
    gt: &[u8],
    detection: &Detection,
) -> Result<ObjectCounts> {
    let dims = dataset.grid.dims;
    check_len(&format!("ground truth of {frame_id}"), dims, gt.len())?;
    let mask: Vec<bool> = gt.iter().map(|&g| dataset.is_ood_id(g)).collect();
    let gt_objects = components(dims, &mask, Connectivity::TwentySix);
    // Candidate index per voxel would cost a grid; instead mark the GT objects' voxels with
    // their object number and look each candidate voxel up.
    let mut object_of = vec![u32::MAX; gt.len()];
    for (k, vox) in gt_objects.iter().enumerate() {
        for &v in vox {
            object_of[v as usize] = k as u32;
        }
    }
    let mut recalled = vec![false; gt_objects.len()];
    let mut false_positives = 0u64;
    for members in &detection.members {
        let mut hit = false;
        for &v in members {
            if let Some(&k) = object_of.get(v as usize) {
                if k != u32::MAX {
                    recalled[k as usize] = true;
                    hit = true;
                }
            }
        }
        if !hit {
            false_positives += 1;
        }
    }
    Ok(ObjectCounts {
        frames: 1,
        gt_objects: gt_objects.len() as u64,
        gt_recalled: recalled.iter().filter(|&&r| r).count() as u64,
        candidates: detection.candidates.len() as u64,
        false_positives,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::candidates::{CandidateInput, CandidateParams, find_candidates};
    use proood_formats::grid::GridSpec;

    #[test]
    fn recall_and_false_positives_on_a_hand_built_frame() {
        let mut d = Dataset::builtin("vaa-kitti").unwrap();
        d.grid = GridSpec::kitti_extent([8, 8, 4]);
        let g = d.grid;
        let mut gt = vec![0u8; g.len()];
        let mut scores = vec![0.0f32; g.len()];
        let pred = vec![1u8; g.len()];
        // GT object 1: two voxels, id 20, found by a candidate that overlaps one of them.
        gt[g.index(1, 1, 1)] = 20;
        gt[g.index(2, 2, 2)] = 21;
        scores[g.index(2, 2, 2)] = 1.0;
        scores[g.index(3, 3, 3)] = 1.0;
        // GT object 2: missed. An ignored voxel (255) is no object.
        gt[g.index(6, 0, 0)] = 20;
        gt[g.index(0, 6, 0)] = 255;
        // A false positive far away, two voxels.
        scores[g.index(7, 7, 0)] = 1.0;
        scores[g.index(7, 7, 1)] = 1.0;
        let input = CandidateInput {
            frame_id: "t",
            dataset: &d,
            scores: &scores,
            pred: &pred,
            camera: None,
        };
        let det = find_candidates(
            &input,
            &CandidateParams {
                threshold: 0.5,
                min_voxels: 1,
            },
        )
        .unwrap();
        let c = evaluate_frame(&d, "t", &gt, &det).unwrap();
        assert_eq!(
            c,
            ObjectCounts {
                frames: 1,
                gt_objects: 2,
                gt_recalled: 1,
                candidates: 2,
                false_positives: 1
            }
        );
        let mut sum = ObjectCounts::default();
        sum.merge(&c);
        sum.merge(&ObjectCounts {
            frames: 1,
            ..ObjectCounts::default()
        });
        assert_eq!(sum.recall(), Some(0.5));
        assert_eq!(sum.fp_per_frame(), Some(0.5));
        assert_eq!(sum.precision(), Some(0.5));
        assert_eq!(ObjectCounts::default().recall(), None);
        let e = evaluate_frame(&d, "07/000010", &gt[..5], &det)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ground truth of 07/000010"), "{e}");
    }
}
