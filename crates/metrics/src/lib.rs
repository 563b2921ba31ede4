//! Benchmark metrics of whole proood runs, accumulated frame by frame in bounded memory and
//! mergeable exactly across shards. Definitions: REFERENCE.md section 5 (the paper, Sec. 4
//! "metrics", adopts OccOoD's AuPRC_r / AuROC and the released ECE helper without equations).
//!
//! # Inputs per frame
//! Plain slices in C order over (x, y, z), z fastest, for a grid `[X, Y, Z]`:
//! `gt: &[u8]` training ids (0 empty, 1..K-1 classes, 255 ignore, OOD range 20..=254 whose
//! first id 20 is the OOD id of the VAA sets; both configurable, [`LabelConfig`]),
//! `pred: &[u8]` predicted ids 0..K-1, `scores: &[f32]` OOD scores (higher = more anomalous;
//! NaN is an error naming the frame and voxel), and optionally class probabilities `[K, N]`.
//!
//! # Protocols
//! - **SSC** ([`SscAccumulator`]): geometry IoU (occupied vs empty), per-class IoU
//!   tp / (tp + fp + fn + 1e-5) for classes 1..K-1 (released formula: an absent class counts
//!   0), mIoU, tail mIoU; one confusion matrix summed over all frames (u64), divided once.
//!   GT 255 is ignored. **GT OOD voxels (20..=254) are excluded from every SSC figure**, a
//!   deliberate departure from the released code (which counts GT 20 as occupied and as a
//!   false positive of the predicted class).
//! - **AuROC** ([`OodAccumulator`]): undilated labels, GT < 20 negative (GT-empty voxels
//!   included), 20..=254 positive, 255 dropped; all frames pooled; ties grouped; (0, 0)
//!   prepended; trapezoid.
//! - **AuPRC_r**, r = 4, 5, 6 voxels (configurable; named by r x voxel size in metres with
//!   one decimal: "0.8", "1.0", "1.2"): seeds = GT == OOD id; cube (Chebyshev) dilation of
//!   radius r within each frame (never across frames); dilated voxels become positives only
//!   where GT is 0 or 255; then evaluated voxels are those whose label is not 255, positives
//!   those labelled OOD id. So GT 21..=254 are *negatives* for AuPRC_r (as released) while
//!   they are positives for AuROC. Scores are ranked descending, each tie group is one point
//!   taken after the whole group; two protocols:
//!   - `released`: recall = tp / (2 x #seeds), the released code's denominator (recall can
//!     exceed 1), trapezoid between consecutive points, no extra point at recall 0;
//!   - `standard`: recall = tp / #positives after dilation, AP = sum (R_n - R_{n-1}) P_n.
//! - **ECE** ([`EceAccumulator`]): 15 equal-width bins on (lo, hi];
//!   ECE = sum_b |B_b| |acc_b - conf_b| / N for `sem` (max softmax, argmax == GT), `tail`
//!   (tail-class GT only) and `geo` (P(occupied) = sum softmax[1..], predicted occupied iff
//!   P > 0.5, confidence max(P, 1 - P)). Two protocols in one pass: ours (`ece`) leaves GT
//!   255 and GT OOD voxels out; `released` (`ece_released`, the released helper, as the
//!   paper's ECE table) leaves out only GT 255: a GT OOD voxel is wrong for `sem`, stays in
//!   `tail`, is occupied for `geo`, whose bins hold P(occupied) itself with acc = share of
//!   GT-occupied voxels; every confidence falls in a bin (its `np.digitize` + clip).
//!
//! # Bounded memory, exact results
//! The whole-run curves need every distinct score of the run with its (positives, negatives)
//! per label set. Per frame the seeds are dilated for all radii in O(N) per radius (separable
//! 1-D distance sweeps over the seeds' bounding box), each evaluated voxel is tagged with its
//! order-preserving score key and a category, the tags are radix-sorted and grouped into one
//! entry per distinct score, and the frame's sorted run is kept in memory, varint-encoded.
//! Past a byte budget (default 256 MiB) the in-memory runs are k-way merged into one
//! zstd-compressed run file in a temporary directory; runs of the same level are merged
//! LSM-style when `fan_in` of them pile up. [`OodAccumulator::finish`] k-way merges all runs
//! once and integrates all curves on that single descending stream. Equal scores from
//! different frames become one entry; -0.0 and 0.0 are one score. Besides the budget, the
//! per-frame scratch buffers take about 20 bytes per grid voxel (about 45 MB at
//! 256 x 256 x 32), and each run being merged holds one block (64 KiB) plus a zstd context.
//!
//! All counts are integers and the merged stream does not depend on frame order, sharding or
//! spilling, so results are bit-identical across them. ECE keeps its confidence sums in u128
//! fixed point (2^-90), so its merges are exact and order-independent too.
//!
//! [`RunAccumulator`] bundles the three with the list of frame ids (a frame counted twice is
//! an error) and saves/loads one self-describing state file ([`state_file`]: magic, version,
//! JSON header, zstd run; written atomically) that [`RunAccumulator::merge`] combines.
//! [`RunMetrics`] is the JSON result and [`render_markdown`] prints the paper-style tables.

#![deny(missing_docs)]

mod accumulator;
mod ece;
mod error;
mod labels;
mod named;
mod ood;
mod report;
mod ssc;
pub mod state_file;

pub use accumulator::{EceInput, FrameInput, RunAccumulator, RunConfig};
pub use ece::{
    ECE_BINS, EceAccumulator, EceBins, EceConfig, EceFrame, EceMetrics, EceState, EceVariants,
};
pub use error::{MetricsError, Result};
pub use labels::{DEFAULT_OOD_ID, DEFAULT_OOD_RANGE, IGNORE_ID, LabelConfig};
pub use named::NamedValues;
pub use ood::{
    MAX_RADII, MAX_RADIUS, OodAccumulator, OodConfig, OodMetrics, OodState, OodStats, OodTotals,
    SpillConfig,
};
pub use report::{RunMetrics, render_markdown};
pub use ssc::{CLASS_IOU_EPS, SscAccumulator, SscConfig, SscMetrics, SscState};
