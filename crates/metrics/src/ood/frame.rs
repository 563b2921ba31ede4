//! One frame's contribution to the OOD accumulator: a sorted run of (score, counts) tie
//! groups, built without any per-voxel allocation.
//!
//! 1. Dilate the seeds for all radii ([`super::dilate::min_cover`]).
//! 2. In parallel chunks: reject NaN scores and invalid labels, and tag every voxel that is
//!    evaluated somewhere with `key << 8 | category` (see [`super::config::Layout`]).
//! 3. Sort the tags by key, walk the tie groups, expand the categories into (positives,
//!    negatives) per label set, and encode the run ([`super::bucket`], in parallel key
//!    ranges).

use rayon::prelude::*;

use super::bucket::{Encoded, sort_and_encode};
use super::config::{Layout, TAG_INVALID, TAG_SKIP};
use super::dilate::{DilateScratch, min_cover};
use super::key::desc_key;
use super::run::MemRun;
use crate::error::{MetricsError, Result};
use crate::labels::{LabelConfig, check_len};

/// Voxels per parallel work item.
const CHUNK: usize = 1 << 15;

/// Buffers reused from frame to frame.
#[derive(Debug, Default)]
pub(crate) struct FrameScratch {
    cover: Vec<u8>,
    dilate: DilateScratch,
    tagged: Vec<u64>,
    tmp: Vec<u64>,
    range_ids: Vec<u8>,
}

/// What one frame adds.
#[derive(Debug)]
pub(crate) struct OodFrame {
    pub run: MemRun,
    /// Per label set (positives, negatives).
    pub counts: Vec<u64>,
    /// Voxels with GT == OOD id.
    pub seeds: u64,
    /// Voxels of the grid.
    pub voxels: u64,
}

enum ChunkError {
    Nan(usize),
    Label(usize, u8),
}

/// Builds the frame's run. Nothing is kept from a frame that fails.
#[allow(clippy::too_many_arguments)]
pub(crate) fn build_frame(
    frame: &str,
    layout: &Layout,
    labels: &LabelConfig,
    radii: &[u32],
    dims: [usize; 3],
    gt: &[u8],
    scores: &[f32],
    scratch: &mut FrameScratch,
) -> Result<OodFrame> {
    let n = check_len(frame, "gt", dims, gt.len())?;
    check_len(frame, "scores", dims, scores.len())?;
    let FrameScratch {
        cover,
        dilate,
        tagged,
        tmp,
        range_ids,
    } = scratch;
    min_cover(gt, labels.ood_id, dims, radii, cover, dilate);

    tagged.resize(n, 0);
    let seed_id = labels.ood_id;
    let results: Vec<std::result::Result<(usize, u64), ChunkError>> = tagged
        .par_chunks_mut(CHUNK)
        .zip(gt.par_chunks(CHUNK))
        .zip(scores.par_chunks(CHUNK))
        .zip(cover.par_chunks(CHUNK))
        .enumerate()
        .map(|(c, (((out, g), s), m))| {
            let mut written = 0usize;
            let mut seeds = 0u64;
            for (j, ((&gv, &sv), &mv)) in g.iter().zip(s).zip(m).enumerate() {
                if sv.is_nan() {
                    return Err(ChunkError::Nan(c * CHUNK + j));
                }
                seeds += (gv == seed_id) as u64;
                let cat = layout.tag(gv, mv);
                if cat >= TAG_SKIP {
                    if cat == TAG_INVALID {
                        return Err(ChunkError::Label(c * CHUNK + j, gv));
                    }
                    continue;
                }
                out[written] = ((desc_key(sv) as u64) << 8) | cat as u64;
                written += 1;
            }
            Ok((written, seeds))
        })
        .collect();
    let mut used = 0usize;
    let mut seeds = 0u64;
    for (c, r) in results.into_iter().enumerate() {
        match r {
            Ok((written, s)) => {
                tagged.copy_within(c * CHUNK..c * CHUNK + written, used);
                used += written;
                seeds += s;
            }
            Err(ChunkError::Nan(index)) => {
                return Err(MetricsError::NanScore {
                    frame: frame.to_string(),
                    index,
                });
            }
            Err(ChunkError::Label(index, value)) => {
                return Err(MetricsError::InvalidLabel {
                    frame: frame.to_string(),
                    what: "gt",
                    index,
                    value,
                    allowed: labels.allowed_gt(None),
                });
            }
        }
    }

    tmp.resize(n, 0);
    let Encoded { run, totals } =
        sort_and_encode(&mut tagged[..used], &mut tmp[..used], range_ids, layout);
    Ok(OodFrame {
        run,
        counts: totals,
        seeds,
        voxels: n as u64,
    })
}
