//! OOD candidate objects of one frame: the 26-connected components of voxels whose OOD score
//! is strictly above a threshold, keeping those of at least `min_voxels` voxels. Each gets its
//! voxel count, max and mean score, axis-aligned box in voxel indices and in velodyne metres
//! (from the dataset grid's origin and voxel size), the box centre and its distance from the
//! sensor origin, the majority predicted class inside (ties: the smallest training id), and
//! the 2D image box of the 3D box's projection ([`crate::project`]). Candidates are sorted by
//! max score, descending, ties by id; ids number the components in the order of their
//! smallest flat voxel index (C order), so they do not depend on the threshold's sort.
//!
//! Written as `OUT/sequences/<seq>/candidates/<frame>.json` ([`CandidatesFile`]), atomically.
//! The same inputs give the same bytes (scores are summed in f64 in voxel order).

use crate::components::{Connectivity, components};
use crate::error::{LabellingError, Result, check_len};
pub use crate::project::ImageBox;
use proood_formats::calib::Mat34;
use proood_formats::dataset::Dataset;
use proood_formats::grid::GridSpec;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Default score threshold (scores above it are candidate voxels). EchoOOD scores are
/// min-max normalised cues fused by max, in [0, 1].
pub const DEFAULT_THRESHOLD: f32 = 0.7;
/// Default smallest candidate, voxels.
pub const DEFAULT_MIN_VOXELS: usize = 8;

/// How candidates are found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CandidateParams {
    /// Voxels with score strictly greater are candidate voxels.
    pub threshold: f32,
    /// Components smaller than this are dropped.
    pub min_voxels: usize,
}

impl Default for CandidateParams {
    fn default() -> Self {
        CandidateParams {
            threshold: DEFAULT_THRESHOLD,
            min_voxels: DEFAULT_MIN_VOXELS,
        }
    }
}

/// One frame's inputs (flat C-order slices over the dataset grid).
#[derive(Debug, Clone, Copy)]
pub struct CandidateInput<'a> {
    /// Names the frame in errors, e.g. "07/000005".
    pub frame_id: &'a str,
    /// The dataset (grid, class names).
    pub dataset: &'a Dataset,
    /// OOD scores, higher = more anomalous.
    pub scores: &'a [f32],
    /// Predicted training ids.
    pub pred: &'a [u8],
    /// `P2 @ [Tr; 0 0 0 1]` and the image size (width, height), for the 2D boxes.
    pub camera: Option<(&'a Mat34, (u32, u32))>,
}

/// A box in voxel indices, inclusive on both ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct VoxelBox {
    /// Smallest (x, y, z) index.
    pub min: [usize; 3],
    /// Largest (x, y, z) index.
    pub max: [usize; 3],
}

/// A box in velodyne metres: the outer faces of the voxel box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricBox {
    /// Smallest corner.
    pub min: [f64; 3],
    /// Largest corner.
    pub max: [f64; 3],
}

impl MetricBox {
    /// The outer faces of `b` on `grid`: origin + size * index (min), origin + size *
    /// (index + 1) (max).
    pub fn of(grid: &GridSpec, b: &VoxelBox) -> MetricBox {
        let s = f64::from(grid.voxel_size);
        let mut out = MetricBox {
            min: [0.0; 3],
            max: [0.0; 3],
        };
        for a in 0..3 {
            let o = f64::from(grid.origin[a]);
            out.min[a] = o + s * b.min[a] as f64;
            out.max[a] = o + s * (b.max[a] + 1) as f64;
        }
        out
    }

    /// The centre.
    pub fn centre(&self) -> [f64; 3] {
        [0, 1, 2].map(|a| 0.5 * (self.min[a] + self.max[a]))
    }
}

/// One OOD candidate object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Component number (order of the smallest flat voxel index), from 0.
    pub id: u32,
    /// Voxels in it.
    pub voxels: u64,
    /// Highest score.
    pub max_score: f32,
    /// Mean score.
    pub mean_score: f64,
    /// Box in voxel indices (inclusive).
    pub box_voxels: VoxelBox,
    /// Box in velodyne metres.
    pub box_m: MetricBox,
    /// Centre of `box_m`.
    pub centre_m: [f64; 3],
    /// Distance of the centre from the sensor origin (0, 0, 0), metres.
    pub distance_m: f64,
    /// Majority predicted training id inside.
    pub class_id: u8,
    /// Its name in the dataset.
    pub class_name: String,
    /// Voxels of that class inside.
    pub class_voxels: u64,
    /// The 2D box of the 3D box in the camera-2 image; `None` when behind the camera or
    /// outside the image, or when no calibration was given.
    pub image_box: Option<ImageBox>,
}

/// The candidates of a frame, with their voxels (`members[i]` are the flat indices of
/// `candidates[i]`, ascending), for evaluation and drawing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Detection {
    /// Sorted by max score, descending, ties by id.
    pub candidates: Vec<Candidate>,
    /// Flat voxel indices of each candidate.
    pub members: Vec<Vec<u32>>,
}

/// The candidates of one frame (see the module docs).
pub fn find_candidates(input: &CandidateInput<'_>, params: &CandidateParams) -> Result<Detection> {
    let grid = &input.dataset.grid;
    let dims = grid.dims;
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
    if !params.threshold.is_finite() {
        return Err(LabellingError::Invalid(format!(
            "candidate threshold must be finite, found {}",
            params.threshold
        )));
    }
    let mut mask = Vec::with_capacity(input.scores.len());
    for (i, &s) in input.scores.iter().enumerate() {
        if s.is_nan() {
            return Err(LabellingError::NaN {
                what: format!("scores of {}", input.frame_id),
                voxel: i,
            });
        }
        mask.push(s > params.threshold);
    }
    let comps = components(dims, &mask, Connectivity::TwentySix);
    let mut found: Vec<(Candidate, Vec<u32>)> = Vec::new();
    let mut class_counts = [0u64; 256];
    for (id, vox) in comps.iter().enumerate() {
        if vox.len() < params.min_voxels.max(1) {
            continue;
        }
        class_counts.fill(0);
        let mut b = VoxelBox {
            min: [usize::MAX; 3],
            max: [0; 3],
        };
        let (mut max_score, mut sum) = (f32::NEG_INFINITY, 0f64);
        for &v in vox {
            let v = v as usize;
            let c = grid.coords(v);
            for a in 0..3 {
                b.min[a] = b.min[a].min(c[a]);
                b.max[a] = b.max[a].max(c[a]);
            }
            let s = input.scores[v];
            max_score = max_score.max(s);
            sum += f64::from(s);
            class_counts[usize::from(input.pred[v])] += 1;
        }
        // Majority class; the smallest id wins a tie (max_by_key keeps the last maximum).
        let (class_id, class_voxels) = class_counts
            .iter()
            .enumerate()
            .rev()
            .max_by_key(|&(_, &n)| n)
            .map(|(c, &n)| (c as u8, n))
            .unwrap_or((0, 0));
        let class_name = input
            .dataset
            .classes
            .get(usize::from(class_id))
            .map_or_else(|| format!("id {class_id}"), |c| c.name.clone());
        let box_m = MetricBox::of(grid, &b);
        let centre_m = box_m.centre();
        let distance_m =
            (centre_m[0] * centre_m[0] + centre_m[1] * centre_m[1] + centre_m[2] * centre_m[2])
                .sqrt();
        let image_box = input
            .camera
            .and_then(|(m, size)| crate::project::image_box(m, box_m.min, box_m.max, size));
        let cand = Candidate {
            id: id as u32,
            voxels: vox.len() as u64,
            max_score,
            mean_score: sum / vox.len() as f64,
            box_voxels: b,
            box_m,
            centre_m,
            distance_m,
            class_id,
            class_name,
            class_voxels,
            image_box,
        };
        found.push((cand, vox.to_vec()));
    }
    found.sort_by(|a, b| {
        b.0.max_score
            .total_cmp(&a.0.max_score)
            .then(a.0.id.cmp(&b.0.id))
    });
    let (candidates, members) = found.into_iter().unzip();
    Ok(Detection {
        candidates,
        members,
    })
}

/// The file `OUT/sequences/<seq>/candidates/<frame>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidatesFile {
    /// Sequence name.
    pub sequence: String,
    /// Frame name, six digits.
    pub frame: String,
    /// Parameters used.
    pub threshold: f32,
    /// Parameters used.
    pub min_voxels: usize,
    /// The label grid: dims, voxel size, origin (velodyne frame).
    pub grid: GridSpec,
    /// Image size (width, height) the 2D boxes are clipped to, when known.
    pub image_size: Option<[u32; 2]>,
    /// The candidates, by max score descending.
    pub candidates: Vec<Candidate>,
}

impl CandidatesFile {
    /// The file of a detection.
    pub fn new(
        sequence: &str,
        frame: u32,
        params: &CandidateParams,
        input: &CandidateInput<'_>,
        detection: &Detection,
    ) -> Self {
        CandidatesFile {
            sequence: sequence.to_owned(),
            frame: proood_formats::layout::frame_name(frame),
            threshold: params.threshold,
            min_voxels: params.min_voxels,
            grid: input.dataset.grid,
            image_size: input.camera.map(|(_, s)| [s.0, s.1]),
            candidates: detection.candidates.clone(),
        }
    }
}

/// Finds the candidates of a frame and writes them to `path` (the run's
/// `sequences/<seq>/candidates/<frame>.json`); returns the detection for evaluation and
/// pictures. `proood infer`, the pipeline's score stage and `proood candidates` all use it,
/// so their files are byte-identical for the same inputs.
pub fn detect_and_write(
    path: &Path,
    sequence: &str,
    frame: u32,
    input: &CandidateInput<'_>,
    params: &CandidateParams,
) -> Result<Detection> {
    let detection = find_candidates(input, params)?;
    write_candidates(
        path,
        &CandidatesFile::new(sequence, frame, params, input, &detection),
    )?;
    Ok(detection)
}

/// Writes a candidates file as pretty JSON, atomically.
pub fn write_candidates(path: &Path, file: &CandidatesFile) -> Result<()> {
    let mut text = serde_json::to_string_pretty(file).map_err(|e| LabellingError::Json {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    text.push('\n');
    proood_formats::atomic::write_bytes(path, text.as_bytes())?;
    Ok(())
}

/// Reads a candidates file.
pub fn read_candidates(path: &Path) -> Result<CandidatesFile> {
    let text = proood_formats::atomic::read_text(path)?;
    serde_json::from_str(&text).map_err(|e| LabellingError::Json {
        path: path.to_owned(),
        message: format!("not a candidates file: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dataset(dims: [usize; 3]) -> Dataset {
        let mut d = Dataset::builtin("semantic-kitti").unwrap();
        d.grid = GridSpec::kitti_extent(dims);
        d
    }

    #[test]
    fn boxes_scores_classes_and_order_on_a_hand_built_grid() {
        let d = dataset([8, 8, 4]); // voxel 1.6 m from (0, -25.6, -2)
        let g = d.grid;
        let mut scores = vec![0.0f32; g.len()];
        let mut pred = vec![0u8; g.len()];
        // Object A: (1,1,0), (2,2,1) (corner neighbours) and (2,1,0): scores 0.8, 0.9, 0.8;
        // classes car, car, person.
        for (p, s, c) in [
            ([1, 1, 0], 0.8, 1),
            ([2, 2, 1], 0.9, 1),
            ([2, 1, 0], 0.8, 6),
        ] {
            scores[g.index(p[0], p[1], p[2])] = s;
            pred[g.index(p[0], p[1], p[2])] = c;
        }
        // Object B: two voxels at the far border with score 0.95, one person one car (tie).
        for (p, c) in [([7, 7, 3], 6), ([7, 7, 2], 1)] {
            scores[g.index(p[0], p[1], p[2])] = 0.95;
            pred[g.index(p[0], p[1], p[2])] = c;
        }
        // A lone voxel: dropped by min_voxels = 2; a voxel exactly at the threshold: not in.
        scores[g.index(5, 0, 0)] = 0.99;
        scores[g.index(1, 1, 1)] = 0.5;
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
                min_voxels: 2,
            },
        )
        .unwrap();
        assert_eq!(det.candidates.len(), 2);
        let (b, a) = (&det.candidates[0], &det.candidates[1]);
        assert_eq!((a.id, a.voxels, a.max_score), (0, 3, 0.9));
        assert!((a.mean_score - (0.8f32 as f64 * 2.0 + 0.9f32 as f64) / 3.0).abs() < 1e-12);
        assert_eq!(
            a.box_voxels,
            VoxelBox {
                min: [1, 1, 0],
                max: [2, 2, 1]
            }
        );
        let s = f64::from(g.voxel_size);
        let want_min = [0.0 + s, -25.6f32 as f64 + s, -2.0];
        let want_max = [3.0 * s, -25.6f32 as f64 + 3.0 * s, -2.0 + 2.0 * s];
        for k in 0..3 {
            assert!((a.box_m.min[k] - want_min[k]).abs() < 1e-5, "{:?}", a.box_m);
            assert!((a.box_m.max[k] - want_max[k]).abs() < 1e-5, "{:?}", a.box_m);
        }
        let c = a.centre_m;
        assert!((a.distance_m - (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()).abs() < 1e-12);
        assert_eq!(
            (a.class_id, a.class_name.as_str(), a.class_voxels),
            (1, "car", 2)
        );
        // B: the tie car/person goes to car (id 1 < 6); the lone voxel (id 1) is dropped.
        assert_eq!((b.id, b.voxels, b.class_id), (2, 2, 1));
        assert_eq!(
            det.members[0],
            vec![g.index(7, 7, 2) as u32, g.index(7, 7, 3) as u32]
        );
    }

    #[test]
    fn ties_sort_by_id_and_errors_name_the_input() {
        let d = dataset([4, 4, 4]);
        let mut scores = vec![0.0f32; 64];
        scores[0] = 1.0;
        scores[63] = 1.0;
        scores[30] = 2.0;
        let pred = vec![0u8; 64];
        let input = CandidateInput {
            frame_id: "07/000005",
            dataset: &d,
            scores: &scores,
            pred: &pred,
            camera: None,
        };
        let det = find_candidates(
            &input,
            &CandidateParams {
                threshold: 0.0,
                min_voxels: 1,
            },
        )
        .unwrap();
        assert_eq!(
            det.candidates.iter().map(|c| c.id).collect::<Vec<_>>(),
            vec![1, 0, 2]
        );
        let empty = find_candidates(
            &input,
            &CandidateParams {
                threshold: 5.0,
                min_voxels: 1,
            },
        )
        .unwrap();
        assert!(empty.candidates.is_empty());
        let short = CandidateInput {
            scores: &scores[..10],
            ..input
        };
        let e = find_candidates(&short, &CandidateParams::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scores of 07/000005")
                && e.contains("expected 64")
                && e.contains("found 10"),
            "{e}"
        );
        let mut nan = scores.clone();
        nan[7] = f32::NAN;
        let e = find_candidates(
            &CandidateInput {
                scores: &nan,
                ..input
            },
            &CandidateParams::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("voxel 7"), "{e}");
    }

    #[test]
    fn file_round_trips() {
        let d = dataset([4, 4, 4]);
        let scores = vec![1.0f32; 64];
        let pred = vec![9u8; 64];
        let input = CandidateInput {
            frame_id: "t",
            dataset: &d,
            scores: &scores,
            pred: &pred,
            camera: None,
        };
        let p = CandidateParams::default();
        let det = find_candidates(&input, &p).unwrap();
        let f = CandidatesFile::new("07", 5, &p, &input, &det);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c/000005.json");
        write_candidates(&path, &f).unwrap();
        let back = read_candidates(&path).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.frame, "000005");
        assert_eq!(back.candidates[0].class_name, "road");
        std::fs::write(&path, "{}").unwrap();
        let e = read_candidates(&path).unwrap_err().to_string();
        assert!(e.contains("000005.json"), "{e}");
    }
}
