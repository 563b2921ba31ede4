//! The preview picture of one frame, `OUT/previews/<seq>/<frame>.png`:
//!
//! ```text
//! +-------------------------------------------+
//! | camera image, OOD score overlaid, 2D boxes |
//! +-------------+-------------+----+----------+
//! | BEV pred    | BEV score   |bar | BEV GT   |
//! +-------------+-------------+----+----------+
//! ```
//!
//! - camera: the centre of every voxel with score above `overlay_threshold` (the candidates'
//!   threshold) and of the frame's brightest [`OVERLAY_TOP_SHARE`] of predicted-occupied voxels,
//!   projected through `P2 @ [Tr; 0 0 0 1]`, drawn as a square of about the voxel's footprint,
//!   depth-tested against the predicted-occupied voxels (a voxel hidden more than one voxel
//!   behind a predicted surface is not drawn), keeping the highest score per pixel, blended over
//!   the image in the score colours on the frame's full score range; candidates' 2D boxes
//!   outlined. The share is there because a fixed threshold suits one score's scale only: 0.7
//!   lies just above the floor of EchoOOD with the released logit cue, but above most anomaly
//!   voxels with the paper's cue, and MSP or energy spread differently again;
//! - bird's-eye views (x forward = up, y left = left, `scale` pixels per voxel): predicted
//!   classes (the topmost non-empty voxel of each column, in the dataset's colours), the OOD
//!   score (max over z, on the frame's robust colour range, [`colour_range`]) with a colour bar
//!   labelled with that range, and the ground truth (topmost labelled voxel; OOD voxels in the
//!   dataset's OOD colour) when present; candidate boxes (x-y extent) outlined in every BEV; with
//!   ground truth, the footprint of its OOD voxels (columns holding any) is outlined one pixel
//!   outside in the score pane, so whether the map lights up on the anomalies can be read off the
//!   score pane alone.

use crate::candidates::Candidate;
use crate::colors::{BACKGROUND, BOX, GT_OOD_OUTLINE, TEXT, normalise, score_rgb};
use crate::draw::{blend, fill, paste, rect, text};
use crate::error::{Result, check_len};
use proood_formats::calib::{Mat34, project};
use proood_formats::dataset::Dataset;
use proood_formats::image::RgbImage;

/// Share of a frame's predicted-occupied voxels, the highest-scoring, that the camera pane
/// overlays in any case (besides every voxel above `overlay_threshold`).
pub const OVERLAY_TOP_SHARE: f64 = 0.01;

/// The camera overlay's cut: voxels scoring above it are drawn. It is the lower of
/// `threshold` and the score just under the frame's brightest `share` of the predicted-occupied
/// (`pred != 0`) voxels the map makes a claim about (a finite score above the grid's minimum,
/// [`claims`]); `threshold` alone when there are none.
pub fn overlay_cut(scores: &[f32], pred: &[u8], threshold: f32, share: f64) -> f32 {
    let floor = range(scores).0;
    let mut occupied: Vec<f32> = scores
        .iter()
        .zip(pred)
        .filter(|(s, p)| **p != 0 && claims(**s, floor))
        .map(|(s, _)| *s)
        .collect();
    if occupied.is_empty() {
        return threshold;
    }
    let k = ((occupied.len() as f64 * share).ceil() as usize).clamp(1, occupied.len());
    let (_, kth, _) = occupied.select_nth_unstable_by(k - 1, |a, b| b.total_cmp(a));
    threshold.min(kth.next_down())
}

/// Whether a score says anything: finite and above the grid's minimum `floor`. A voxel at the
/// minimum is one the map makes no claim about: EchoOOD puts predicted-empty voxels there, and
/// `unseen = "floor"` the voxels the camera did not see. The previews' statistics (the overlay's
/// top share, the colour range) are taken over the claims only, so a map floored over most of
/// the grid is drawn on the scale of what it does claim.
pub fn claims(score: f32, floor: f32) -> bool {
    score.is_finite() && score > floor
}

/// Gap between panes, pixels.
pub const GAP: u32 = 4;
/// Colour bar width, pixels (the labels take as much again).
pub const BAR: u32 = 16;

/// One frame's inputs (flat C-order slices over the dataset grid).
#[derive(Debug, Clone, Copy)]
pub struct PreviewInput<'a> {
    /// Names the frame in errors.
    pub frame_id: &'a str,
    /// The dataset (grid, colours).
    pub dataset: &'a Dataset,
    /// The camera-2 image.
    pub image: &'a RgbImage,
    /// `P2 @ [Tr; 0 0 0 1]`.
    pub image_from_velo: &'a Mat34,
    /// Predicted training ids.
    pub pred: &'a [u8],
    /// OOD scores.
    pub scores: &'a [f32],
    /// Ground truth in training ids, when present.
    pub gt: Option<&'a [u8]>,
    /// The frame's candidates.
    pub candidates: &'a [Candidate],
    /// Voxels with a score above this are drawn on the camera image, and so are the frame's
    /// brightest [`OVERLAY_TOP_SHARE`] of predicted-occupied voxels.
    pub overlay_threshold: f32,
}

/// Where each pane lies in the picture (top-left corners, pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PreviewLayout {
    /// Whole picture (width, height).
    pub size: (u32, u32),
    /// Pixels per voxel in the BEV panes.
    pub scale: u32,
    /// A BEV pane's (width, height): (Y * scale, X * scale).
    pub pane: (u32, u32),
    /// Camera pane.
    pub camera: (u32, u32),
    /// BEV of the predicted classes.
    pub bev_pred: (u32, u32),
    /// BEV of the OOD score.
    pub bev_score: (u32, u32),
    /// Colour bar.
    pub bar: (u32, u32),
    /// BEV of the ground truth.
    pub bev_gt: Option<(u32, u32)>,
}

impl PreviewLayout {
    /// The layout for a grid of `dims`, an image of `image` (width, height) pixels.
    pub fn new(dims: [usize; 3], image: (u32, u32), has_gt: bool) -> Self {
        let scale = (512 / dims[0].max(dims[1]).max(1)).max(1) as u32;
        let pane = (dims[1] as u32 * scale, dims[0] as u32 * scale);
        let top = image.1 + GAP;
        let bev_pred = (0, top);
        let bev_score = (pane.0 + GAP, top);
        let bar = (bev_score.0 + pane.0 + GAP, top);
        let after_bar = bar.0 + 2 * BAR + GAP;
        let bev_gt = has_gt.then_some((after_bar, top));
        let row_w = if has_gt {
            after_bar + pane.0
        } else {
            after_bar
        };
        PreviewLayout {
            size: (image.0.max(row_w), top + pane.1),
            scale,
            pane,
            camera: (0, 0),
            bev_pred,
            bev_score,
            bar,
            bev_gt,
        }
    }

    /// The top-left pixel, within a BEV pane at `origin`, of voxel column (x, y).
    pub fn bev_pixel(
        &self,
        dims: [usize; 3],
        origin: (u32, u32),
        x: usize,
        y: usize,
    ) -> (u32, u32) {
        let col = (dims[1] - 1 - y) as u32 * self.scale;
        let row = (dims[0] - 1 - x) as u32 * self.scale;
        (origin.0 + col, origin.1 + row)
    }
}

/// Share, in percent, of the score pane's occupied columns that [`colour_range`] leaves
/// beyond each end of the colour ramp.
pub const ROBUST_PERCENT: f64 = 2.0;

/// The score colours' range (lo, hi) of a frame's score pane and its colour bar: the
/// [`ROBUST_PERCENT`]-th and (100 - [`ROBUST_PERCENT`])-th percentiles (nearest rank) of what
/// the score pane shows over the columns holding a predicted-occupied voxel (each column's
/// maximum score) whose maximum is a claim ([`claims`]), colours clipped beyond them, as
/// plotting libraries' "robust" colour limits. The frame's full range would let a handful of
/// voxels set the scale: EchoOOD as released min-max normalises its local prototype cue per
/// predicted class, so some voxel of every class scores 1 whatever the scene holds, and most of
/// the map then sits in the dark half of the ramp. Falls back to the frame's full range when no
/// column is occupied or the two percentiles coincide.
pub fn colour_range(scores: &[f32], pred: &[u8], dims: [usize; 3]) -> (f32, f32) {
    let z = dims[2].max(1);
    let floor = range(scores).0;
    let mut maxima: Vec<f32> = scores
        .chunks(z)
        .zip(pred.chunks(z))
        .filter(|(_, p)| p.iter().any(|&c| c != 0))
        .map(|(s, _)| {
            s.iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(f32::NEG_INFINITY, f32::max)
        })
        .filter(|&m| claims(m, floor))
        .collect();
    if maxima.is_empty() {
        return range(scores);
    }
    let mut at = |percent: f64| {
        let k = ((percent / 100.0) * (maxima.len() - 1) as f64).round() as usize;
        *maxima.select_nth_unstable_by(k, f32::total_cmp).1
    };
    let (lo, hi) = (at(ROBUST_PERCENT), at(100.0 - ROBUST_PERCENT));
    if hi > lo { (lo, hi) } else { range(scores) }
}

/// The frame's score range (min, max).
fn range(scores: &[f32]) -> (f32, f32) {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for &s in scores {
        if s.is_finite() {
            lo = lo.min(s);
            hi = hi.max(s);
        }
    }
    if lo > hi { (0.0, 0.0) } else { (lo, hi) }
}

/// Draws the preview of one frame (see the module docs).
pub fn render(input: &PreviewInput<'_>) -> Result<RgbImage> {
    let d = input.dataset;
    let dims = d.grid.dims;
    check_len(
        &format!("scores of {}", input.frame_id),
        dims,
        input.scores.len(),
    )?;
    check_len(
        &format!("predictions of {}", input.frame_id),
        dims,
        input.pred.len(),
    )?;
    if let Some(gt) = input.gt {
        check_len(
            &format!("ground truth of {}", input.frame_id),
            dims,
            gt.len(),
        )?;
    }
    let img = input.image;
    let l = PreviewLayout::new(dims, (img.width, img.height), input.gt.is_some());
    let mut out = RgbImage::new(l.size.0, l.size.1);
    // The overlay draws only the frame's brightest voxels, which the robust range would clip
    // to one colour: it keeps the full range.
    let (min, max) = range(input.scores);
    camera_pane(&mut out, input, min, max);
    let (lo, hi) = colour_range(input.scores, input.pred, dims);
    let column = |values: &[u8], skip: &dyn Fn(u8) -> bool, x: usize, y: usize| -> Option<u8> {
        let base = (x * dims[1] + y) * dims[2];
        (0..dims[2])
            .rev()
            .map(|z| values[base + z])
            .find(|&v| !skip(v))
    };
    let s = i64::from(l.scale);
    // Columns holding a GT OOD voxel, filled in the same pass as the GT pane.
    let mut ood_columns = vec![
        false;
        if input.gt.is_some() {
            dims[0] * dims[1]
        } else {
            0
        }
    ];
    for x in 0..dims[0] {
        for y in 0..dims[1] {
            let base = (x * dims[1] + y) * dims[2];
            let (u, v) = l.bev_pixel(dims, l.bev_pred, x, y);
            let c = column(input.pred, &|p| p == 0, x, y).map_or(BACKGROUND, |p| d.class_rgb(p));
            fill(
                &mut out,
                i64::from(u),
                i64::from(v),
                i64::from(u) + s,
                i64::from(v) + s,
                c,
            );
            let m = input.scores[base..base + dims[2]]
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max);
            let (u, v) = l.bev_pixel(dims, l.bev_score, x, y);
            fill(
                &mut out,
                i64::from(u),
                i64::from(v),
                i64::from(u) + s,
                i64::from(v) + s,
                score_rgb(normalise(m, lo, hi)),
            );
            if let (Some(gt), Some(origin)) = (input.gt, l.bev_gt) {
                let c = column(gt, &|g| g == 0 || g == d.ignore_id, x, y)
                    .map_or(BACKGROUND, |g| d.class_rgb(g));
                let (u, v) = l.bev_pixel(dims, origin, x, y);
                fill(
                    &mut out,
                    i64::from(u),
                    i64::from(v),
                    i64::from(u) + s,
                    i64::from(v) + s,
                    c,
                );
                ood_columns[x * dims[1] + y] =
                    gt[base..base + dims[2]].iter().any(|&g| d.is_ood_id(g));
            }
        }
    }
    colour_bar(&mut out, &l, lo, hi);
    outline_ood_footprint(&mut out, &l, dims, &ood_columns);
    for origin in [Some(l.bev_pred), Some(l.bev_score), l.bev_gt]
        .into_iter()
        .flatten()
    {
        for c in input.candidates {
            let b = &c.box_voxels;
            let (u0, v0) = l.bev_pixel(dims, origin, b.max[0], b.max[1]);
            let (u1, v1) = l.bev_pixel(dims, origin, b.min[0], b.min[1]);
            rect(
                &mut out,
                i64::from(u0),
                i64::from(v0),
                i64::from(u1) + s - 1,
                i64::from(v1) + s - 1,
                BOX,
            );
        }
    }
    Ok(out)
}

/// Outlines, one pixel outside, the BEV footprint of the ground truth's OOD columns
/// (`ood_columns`, x-major; empty without ground truth) in the score pane: each side of an
/// OOD column that borders a non-OOD column of the grid gets a one-pixel strip in the outline
/// colour on the neighbour's side.
fn outline_ood_footprint(
    out: &mut RgbImage,
    l: &PreviewLayout,
    dims: [usize; 3],
    ood_columns: &[bool],
) {
    if ood_columns.is_empty() {
        return;
    }
    let s = i64::from(l.scale);
    let ood = |x: usize, y: usize| ood_columns[x * dims[1] + y];
    for x in 0..dims[0] {
        for y in 0..dims[1] {
            if !ood(x, y) {
                continue;
            }
            let (u, v) = l.bev_pixel(dims, l.bev_score, x, y);
            let (u, v) = (i64::from(u), i64::from(v));
            // Left in the pane is +y, up is +x (`PreviewLayout::bev_pixel`).
            if y + 1 < dims[1] && !ood(x, y + 1) {
                fill(out, u - 1, v, u, v + s, GT_OOD_OUTLINE);
            }
            if y > 0 && !ood(x, y - 1) {
                fill(out, u + s, v, u + s + 1, v + s, GT_OOD_OUTLINE);
            }
            if x + 1 < dims[0] && !ood(x + 1, y) {
                fill(out, u, v - 1, u + s, v, GT_OOD_OUTLINE);
            }
            if x > 0 && !ood(x - 1, y) {
                fill(out, u, v + s, u + s, v + s + 1, GT_OOD_OUTLINE);
            }
        }
    }
}

/// A voxel's square in the image: the pixel rows and columns it covers (clipped) and its
/// camera depth; `None` behind the near plane or wholly off the image.
struct Footprint {
    rows: std::ops::Range<i64>,
    cols: std::ops::Range<i64>,
    depth: f32,
}

impl Footprint {
    /// The flat (row-major) indices of the pixels it covers in an image `width` wide.
    fn pixels(&self, width: usize) -> impl Iterator<Item = usize> + '_ {
        self.rows.clone().flat_map(move |pv| {
            self.cols
                .clone()
                .map(move |pu| pv as usize * width + pu as usize)
        })
    }
}

/// Projects voxel `i`'s centre and sizes its square to about the voxel's footprint.
fn footprint(input: &PreviewInput<'_>, i: usize, focal: f64) -> Option<Footprint> {
    let (w, h) = (i64::from(input.image.width), i64::from(input.image.height));
    let grid = &input.dataset.grid;
    let [x, y, z] = grid.coords(i);
    let c = grid.centre(x, y, z);
    let (u, v, depth) = project(
        input.image_from_velo,
        [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])],
    );
    if depth < crate::project::NEAR_M || !u.is_finite() || !v.is_finite() {
        return None;
    }
    let r = (0.5 * focal * f64::from(grid.voxel_size) / depth)
        .round()
        .max(1.0) as i64;
    let (u, v) = (u.floor() as i64, v.floor() as i64);
    let (rows, cols) = (
        (v - r).max(0)..(v + r).min(h),
        (u - r).max(0)..(u + r).min(w),
    );
    (!rows.is_empty() && !cols.is_empty()).then_some(Footprint {
        rows,
        cols,
        depth: depth as f32,
    })
}

/// The camera image with the projected high-score voxels and the 2D boxes. The overlay is
/// depth-tested against the predicted scene: a pixel shows a voxel only where no
/// predicted-occupied voxel lies more than one voxel size nearer the camera, so a voxel
/// hidden behind a surface the camera sees (inside or behind a parked car, say) does not
/// paint that surface.
fn camera_pane(out: &mut RgbImage, input: &PreviewInput<'_>, lo: f32, hi: f32) {
    let img = input.image;
    paste(out, img, 0, 0);
    let (w, h) = (img.width as usize, img.height as usize);
    let m = input.image_from_velo;
    // Pixels per metre at depth 1: the norm of the first row's rotation part (~ fx).
    let focal = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
    // Nearest predicted-occupied depth per pixel.
    let mut nearest = vec![f32::INFINITY; w * h];
    for i in (0..input.pred.len()).filter(|&i| input.pred[i] != 0) {
        if let Some(f) = footprint(input, i, focal) {
            for k in f.pixels(w) {
                nearest[k] = nearest[k].min(f.depth);
            }
        }
    }
    let tolerance = input.dataset.grid.voxel_size;
    let mut best = vec![f32::NEG_INFINITY; w * h];
    let cut = overlay_cut(
        input.scores,
        input.pred,
        input.overlay_threshold,
        OVERLAY_TOP_SHARE,
    );
    for (i, &s) in input.scores.iter().enumerate() {
        if !(s > cut) {
            continue;
        }
        let Some(f) = footprint(input, i, focal) else {
            continue;
        };
        for k in f.pixels(w) {
            if f.depth <= nearest[k] + tolerance {
                best[k] = best[k].max(s);
            }
        }
    }
    for (k, &s) in best.iter().enumerate() {
        if s > f32::NEG_INFINITY {
            blend(
                out,
                (k % w) as i64,
                (k / w) as i64,
                score_rgb(normalise(s, lo, hi)),
                0.7,
            );
        }
    }
    for c in input.candidates {
        if let Some(b) = c.image_box {
            let (u0, v0) = (b.u_min.floor() as i64, b.v_min.floor() as i64);
            let (u1, v1) = (
                (b.u_max.ceil() as i64 - 1).max(u0),
                (b.v_max.ceil() as i64 - 1).max(v0),
            );
            rect(out, u0, v0, u1, v1, BOX);
        }
    }
}

/// A vertical colour bar (high at the top) with the range's ends written beside it.
fn colour_bar(out: &mut RgbImage, l: &PreviewLayout, lo: f32, hi: f32) {
    let (u, v) = (i64::from(l.bar.0), i64::from(l.bar.1));
    let h = i64::from(l.pane.1);
    for r in 0..h {
        let t = 1.0 - r as f32 / (h - 1).max(1) as f32;
        fill(out, u, v + r, u + i64::from(BAR), v + r + 1, score_rgb(t));
    }
    let tx = u + i64::from(BAR) + 2;
    text(out, tx, v, &format!("{hi:.2}"), 1, TEXT);
    text(out, tx, v + h - 6, &format!("{lo:.2}"), 1, TEXT);
}

/// Writes a preview PNG atomically.
pub fn write_preview(path: &std::path::Path, img: &RgbImage) -> Result<()> {
    proood_formats::image::write_png(path, img)?;
    Ok(())
}
