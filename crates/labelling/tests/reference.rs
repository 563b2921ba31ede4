//! The labelling outputs against independent computations: 2D boxes and calibrated
//! thresholds from numpy (`scripts/reference/labelling_ref.py`, run through
//! `$PROOOD_PYTHON`, else `python3`; a missing interpreter or numpy fails the test), and the
//! preview picture decoded back from its PNG with a planted high-score voxel located in the
//! bird's-eye view, and the camera overlay's frame-relative cut.

use proood_formats::calib::{Calib, Mat34, project};
use proood_formats::dataset::Dataset;
use proood_formats::grid::GridSpec;
use proood_formats::image::{RgbImage, read_png};
use proood_labelling::calibrate::{ScorePool, Target, calibrate};
use proood_labelling::candidates::Candidate;
use proood_labelling::colors::{BACKGROUND, score_rgb};
use proood_labelling::preview::{
    PreviewInput, PreviewLayout, colour_range, overlay_cut, render, write_preview,
};
use proood_labelling::{CandidateInput, CandidateParams, find_candidates};
use std::path::{Path, PathBuf};
use std::process::Command;

fn python(args: &[&str]) -> String {
    let py = std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/reference/labelling_ref.py");
    let out = Command::new(&py)
        .arg(&script)
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run {py} (set PROOOD_PYTHON: source scripts/env.sh): {e}")
        });
    assert!(
        out.status.success(),
        "{py} {}: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn nums(s: &str) -> Vec<f64> {
    s.split_whitespace().map(|x| x.parse().unwrap()).collect()
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[test]
fn image_box_of_a_full_grid_candidate_matches_numpy() {
    let d = Dataset::builtin("semantic-kitti").unwrap();
    let g = d.grid;
    let mut scores = vec![0.0f32; g.len()];
    let pred = vec![1u8; g.len()];
    // A 6 x 11 x 5 block of voxels 8-9 m ahead, left of centre.
    for x in 40..46 {
        for y in 120..131 {
            for z in 10..15 {
                scores[g.index(x, y, z)] = 0.9;
            }
        }
    }
    let calib = Calib::kitti_odometry_00();
    let cam = calib.cam2_from_velo();
    let size = (1226, 370);
    let input = CandidateInput {
        frame_id: "t",
        dataset: &d,
        scores: &scores,
        pred: &pred,
        camera: Some((&cam, size)),
    };
    let t0 = std::time::Instant::now();
    let det = find_candidates(&input, &CandidateParams::default()).unwrap();
    eprintln!("find_candidates on 256x256x32: {:?}", t0.elapsed());
    assert_eq!(det.candidates.len(), 1);
    let c = &det.candidates[0];
    assert_eq!(c.voxels, 6 * 11 * 5);
    let dir = tmp();
    let path = dir.path().join("calib.txt");
    calib.write(&path).unwrap();
    // numpy derives the metric box from the voxel indices itself.
    let lo = [0.2 * 40.0, -25.6 + 0.2 * 120.0, -2.0 + 0.2 * 10.0];
    let hi = [0.2 * 46.0, -25.6 + 0.2 * 131.0, -2.0 + 0.2 * 15.0];
    for a in 0..3 {
        assert!(
            (c.box_m.min[a] - lo[a]).abs() < 1e-5 && (c.box_m.max[a] - hi[a]).abs() < 1e-5,
            "{:?}",
            c.box_m
        );
    }
    let args: Vec<String> = [path.display().to_string(), "1226".into(), "370".into()]
        .into_iter()
        .chain(lo.iter().chain(&hi).map(|v| format!("{v}")))
        .collect();
    let mut a: Vec<&str> = vec!["box2d"];
    a.extend(args.iter().map(String::as_str));
    let want = nums(&python(&a));
    let b = c.image_box.expect("box in front of the camera");
    let got = [b.u_min, b.v_min, b.u_max, b.v_max];
    for k in 0..4 {
        // The Rust box uses the f32 grid's corners: agree to well under a pixel.
        assert!((got[k] - want[k]).abs() < 1e-3, "{got:?} vs numpy {want:?}");
    }
    assert!(
        b.u_max - b.u_min > 10.0 && b.v_max - b.v_min > 10.0,
        "{b:?}"
    );
}

#[test]
fn calibrated_thresholds_match_numpy() {
    let mut d = Dataset::builtin("vaa-kitti").unwrap();
    d.grid = GridSpec::kitti_extent([16, 16, 8]);
    let n = d.grid.len();
    let dir = tmp();
    let mut pool = ScorePool::new();
    let (mut all_gt, mut all_s) = (Vec::new(), Vec::new());
    let mut state = 12345u64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for f in 0..3 {
        let mut gt = vec![0u8; n];
        let mut s = vec![0f32; n];
        for i in 0..n {
            let r = rnd() % 100;
            gt[i] = if r < 8 {
                20
            } else if r < 10 {
                21
            } else if r < 15 {
                255
            } else {
                (r % 20) as u8
            };
            // Scores on a 0.01 grid (many ties), higher for anomalies.
            let base = (rnd() % 70) as f32 / 100.0;
            s[i] = if gt[i] >= 20 && gt[i] != 255 {
                base + 0.3
            } else {
                base
            };
        }
        pool.add_frame(&d, &format!("f{f}"), &gt, &s).unwrap();
        all_gt.extend_from_slice(&gt);
        all_s.extend_from_slice(&s);
    }
    let gp = dir.path().join("gt.npy");
    let sp = dir.path().join("s.npy");
    proood_formats::npy::write_npy(&gp, &[all_gt.len()], &all_gt).unwrap();
    proood_formats::npy::write_npy(&sp, &[all_s.len()], &all_s).unwrap();
    for (kind, value, target) in [
        ("recall", 0.9, Target::Recall(0.9)),
        ("recall", 0.5, Target::Recall(0.5)),
        ("precision", 0.8, Target::Precision(0.8)),
    ] {
        let want = nums(&python(&[
            "calibrate",
            gp.to_str().unwrap(),
            sp.to_str().unwrap(),
            kind,
            &value.to_string(),
        ]));
        let c = calibrate(&mut pool, target).unwrap();
        assert_eq!(f64::from(c.operating_score), want[0], "{kind} {value}");
        assert!(
            (c.precision - want[1]).abs() < 1e-12 && (c.recall - want[2]).abs() < 1e-12,
            "{c:?} vs {want:?}"
        );
        assert_eq!(
            (c.true_positives as f64, c.false_positives as f64),
            (want[3], want[4])
        );
        // score > threshold selects exactly score >= operating_score.
        let selected = all_s
            .iter()
            .zip(&all_gt)
            .filter(|(s, g)| **g != 255 && **s > c.threshold)
            .count() as u64;
        assert_eq!(selected, c.true_positives + c.false_positives);
    }
}

fn preview_dataset() -> Dataset {
    let mut d = Dataset::builtin("vaa-kitti").unwrap();
    d.grid = GridSpec::kitti_extent([16, 16, 4]);
    d
}

/// A preview of frame `id` with the candidates' threshold at 0.5.
fn preview_input<'a>(
    id: &'a str,
    d: &'a Dataset,
    image: &'a RgbImage,
    cam: &'a Mat34,
    frame: (&'a [u8], &'a [f32], Option<&'a [u8]>),
    candidates: &'a [Candidate],
) -> PreviewInput<'a> {
    let (pred, scores, gt) = frame;
    PreviewInput {
        frame_id: id,
        dataset: d,
        image,
        image_from_velo: cam,
        pred,
        scores,
        gt,
        candidates,
        overlay_threshold: 0.5,
    }
}

#[test]
fn preview_png_has_the_layout_size_and_the_planted_voxel_in_the_bev() {
    let d = preview_dataset();
    let g = d.grid;
    let mut scores = vec![0.0f32; g.len()];
    let mut pred = vec![0u8; g.len()];
    let mut gt = vec![0u8; g.len()];
    // The planted anomaly: voxel (10, 5, 2), score 1, predicted car, GT OOD.
    scores[g.index(10, 5, 2)] = 1.0;
    pred[g.index(10, 5, 2)] = 1;
    gt[g.index(10, 5, 2)] = 20;
    let image = RgbImage::new(200, 60);
    let cam = Calib::kitti_odometry_00()
        .scaled_to((1241, 376), (200, 60))
        .cam2_from_velo();
    let input = CandidateInput {
        frame_id: "t",
        dataset: &d,
        scores: &scores,
        pred: &pred,
        camera: Some((&cam, (200, 60))),
    };
    let det = find_candidates(
        &input,
        &CandidateParams {
            threshold: 0.5,
            min_voxels: 1,
        },
    )
    .unwrap();
    let p = preview_input(
        "t",
        &d,
        &image,
        &cam,
        (&pred, &scores, Some(&gt)),
        &det.candidates,
    );
    let img = render(&p).unwrap();
    let dir = tmp();
    let path: PathBuf = dir.path().join("previews/07/000000.png");
    write_preview(&path, &img).unwrap();
    let back = read_png(&path).unwrap();
    let l = PreviewLayout::new(g.dims, (200, 60), true);
    assert_eq!((back.width, back.height), l.size);
    assert_eq!(l.scale, 32);
    // Inside the planted column (away from the candidate's outline): the top of the ramp.
    let (u, v) = l.bev_pixel(g.dims, l.bev_score, 10, 5);
    assert_eq!(back.get(u + 10, v + 10), score_rgb(1.0));
    let (u0, v0) = l.bev_pixel(g.dims, l.bev_score, 3, 3);
    assert_eq!(back.get(u0 + 10, v0 + 10), score_rgb(0.0));
    // Class and GT panes: car colour and the OOD colour at the planted column, background elsewhere.
    let (u, v) = l.bev_pixel(g.dims, l.bev_pred, 10, 5);
    assert_eq!(back.get(u + 10, v + 10), d.class_rgb(1));
    let (u, v) = l.bev_pixel(g.dims, l.bev_gt.unwrap(), 10, 5);
    assert_eq!(back.get(u + 10, v + 10), d.class_rgb(20));
    let (u, v) = l.bev_pixel(g.dims, l.bev_pred, 3, 3);
    assert_eq!(back.get(u + 10, v + 10), BACKGROUND);
    // The candidate's box outline surrounds the planted column in the BEV.
    let (u, v) = l.bev_pixel(g.dims, l.bev_score, 10, 5);
    assert_eq!(back.get(u, v), proood_labelling::colors::BOX);
    // The GT anomaly's footprint is outlined one pixel outside, in the score pane only.
    let outline = proood_labelling::colors::GT_OOD_OUTLINE;
    for (du, dv) in [(-1i64, 10i64), (32, 10), (10, -1), (10, 32)] {
        assert_eq!(
            back.get((i64::from(u) + du) as u32, (i64::from(v) + dv) as u32),
            outline,
            "({du}, {dv})"
        );
    }
    assert_eq!(back.get(u - 2, v + 10), score_rgb(0.0));
    let (u, v) = l.bev_pixel(g.dims, l.bev_pred, 10, 5);
    assert_ne!(back.get(u - 1, v + 10), outline);
    // A contact sheet of two frames.
    std::fs::copy(&path, dir.path().join("previews/07/000005.png")).unwrap();
    let sheet =
        proood_labelling::sheet::write_contact_sheet(&dir.path().join("previews/07")).unwrap();
    let s = read_png(&sheet).unwrap();
    let f = l.size.0.div_ceil(proood_labelling::sheet::THUMB_WIDTH);
    assert_eq!(
        (s.width, s.height),
        (2 * (l.size.0 / f + 2), l.size.1 / f + 2)
    );
}

#[test]
fn preview_rejects_a_grid_mismatch_naming_the_input() {
    let d = preview_dataset();
    let image = RgbImage::new(20, 10);
    let cam = Calib::kitti_odometry_00().cam2_from_velo();
    let small = vec![0.0f32; 10];
    let pred = vec![0u8; d.grid.len()];
    let p = preview_input("07/000003", &d, &image, &cam, (&pred, &small, None), &[]);
    let e = render(&p).unwrap_err().to_string();
    assert!(
        e.contains("scores of 07/000003") && e.contains("16x16x4"),
        "{e}"
    );
}

#[test]
fn the_camera_overlay_does_not_paint_a_voxel_hidden_behind_a_predicted_surface() {
    let d = preview_dataset();
    let g = d.grid;
    let (w, h) = (400u32, 120u32);
    let cam = Calib::kitti_odometry_00()
        .scaled_to((1241, 376), (w, h))
        .cam2_from_velo();
    let focal = (cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2]).sqrt();
    // (voxel, pixel of its centre, depth, half-width of its square) of the voxels in view.
    let seen: Vec<(usize, (i64, i64), f64, i64)> = (0..g.len())
        .filter_map(|i| {
            let [x, y, z] = g.coords(i);
            let c = g.centre(x, y, z);
            let (u, v, depth) = project(&cam, [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])]);
            let r = (0.5 * focal * f64::from(g.voxel_size) / depth)
                .round()
                .max(1.0) as i64;
            (depth > 1.0 && u >= 0.0 && v >= 0.0 && u < f64::from(w) && v < f64::from(h))
                .then(|| (i, (u as i64, v as i64), depth, r))
        })
        .collect();
    // A near voxel whose square covers the centre pixel of a voxel more than one voxel farther.
    let (near, far) = seen
        .iter()
        .flat_map(|a| seen.iter().map(move |b| (a, b)))
        .find(|(a, b)| {
            b.2 > a.2 + 2.0 * f64::from(g.voxel_size)
                && (b.1.0 - a.1.0).abs() < a.3 - 1
                && (b.1.1 - a.1.1).abs() < a.3 - 1
        })
        .expect("the test needs one voxel behind another");
    let mut scores = vec![0.0f32; g.len()];
    let mut pred = vec![0u8; g.len()];
    scores[far.0] = 0.9; // above the threshold of 0.5: drawn when seen
    pred[far.0] = 1;
    let image = RgbImage::new(w, h);
    let l = PreviewLayout::new(g.dims, (w, h), false);
    let at_far = |pred: &[u8]| {
        let img = render(&preview_input(
            "t",
            &d,
            &image,
            &cam,
            (pred, &scores, None),
            &[],
        ))
        .unwrap();
        img.get(l.camera.0 + far.1.0 as u32, l.camera.1 + far.1.1 as u32)
    };
    assert_ne!(
        at_far(&pred),
        [0, 0, 0],
        "with nothing in front, the far voxel is overlaid"
    );
    pred[near.0] = 1; // a predicted surface in front of it, scoring 0
    assert_eq!(
        at_far(&pred),
        [0, 0, 0],
        "hidden behind the near voxel, it is not"
    );
}

#[test]
fn the_colour_range_leaves_the_outliers_of_occupied_columns_out() {
    // 16 x 16 x 4: columns 0..=100 hold a predicted-occupied voxel at z = 3; column c scores
    // c / 100 at z = 0 and 0.5 less above, except column 100 (10.0 at z = 0, an outlier). The
    // pane shows each column's maximum, the z = 0 voxel. The other columns score 50 and are
    // not part of the range.
    let d = preview_dataset();
    let g = d.grid;
    let mut scores = vec![50.0f32; g.len()];
    let mut pred = vec![0u8; g.len()];
    for c in 0..=100usize {
        let (x, y) = (c / 16, c % 16);
        let top = if c == 100 { 10.0 } else { c as f32 / 100.0 };
        for z in 0..4 {
            scores[g.index(x, y, z)] = if z == 0 { top } else { top - 0.5 };
        }
        pred[g.index(x, y, 3)] = 1;
    }
    // 101 column maxima 0.00 .. 0.99 and 10.0: nearest ranks 2 and 98 of 0..=100.
    let (lo, hi) = colour_range(&scores, &pred, g.dims);
    assert_eq!((lo, hi), (0.02, 0.98));
    // Drawn on that range: the outlier column clipped at the top of the ramp, column 50 in
    // the middle, column 1 clipped at the bottom.
    let image = RgbImage::new(200, 60);
    let cam = Calib::kitti_odometry_00()
        .scaled_to((1241, 376), (200, 60))
        .cam2_from_velo();
    let img = render(&preview_input(
        "t",
        &d,
        &image,
        &cam,
        (&pred, &scores, None),
        &[],
    ))
    .unwrap();
    let l = PreviewLayout::new(g.dims, (200, 60), false);
    let at = |c: usize| {
        let (u, v) = l.bev_pixel(g.dims, l.bev_score, c / 16, c % 16);
        img.get(u + 10, v + 10)
    };
    assert_eq!(at(100), score_rgb(1.0));
    assert_eq!(at(1), score_rgb(0.0));
    assert_eq!(at(50), score_rgb((0.5 - 0.02) / (0.98 - 0.02)));
    // Nothing occupied: the frame's full range.
    assert_eq!(
        colour_range(&scores, &vec![0u8; g.len()], g.dims),
        (-0.5, 50.0)
    );
}

#[test]
fn overlay_cut_takes_the_brightest_share_of_occupied_voxels_or_the_threshold() {
    // Three occupied voxels and one predicted empty: the brightest 1 % of three is one voxel.
    let scores = [0.1f32, 0.2, 0.3, 0.9];
    let pred = [1u8, 1, 1, 0];
    let cut = overlay_cut(&scores, &pred, 0.5, 0.01);
    let drawn: Vec<f32> = scores.iter().copied().filter(|s| *s > cut).collect();
    assert_eq!(drawn, [0.3, 0.9], "cut {cut}");
    // A threshold under the share's score wins: every voxel above it is drawn.
    assert_eq!(overlay_cut(&scores, &pred, 0.15, 0.01), 0.15);
    // Ties at the share's score are all drawn; NaN and predicted-empty voxels do not count.
    let scores = [0.3f32, 0.3, 0.1, f32::NAN, 0.8];
    let pred = [1u8, 1, 1, 1, 0];
    let cut = overlay_cut(&scores, &pred, 0.5, 0.34);
    assert_eq!(scores.iter().filter(|s| **s > cut).count(), 3, "cut {cut}");
    // No occupied voxel: the threshold alone.
    assert_eq!(overlay_cut(&[0.9, 0.1], &[0, 0], 0.5, 0.01), 0.5);
}

#[test]
fn a_map_floored_over_most_of_the_grid_is_drawn_on_the_scale_of_what_it_claims() {
    // 100 predicted-occupied voxels: 90 floored to the grid minimum (-1, as `unseen = "floor"`
    // leaves them), 10 claiming 0.1 .. 1.0. The floor is no part of the statistics: the
    // overlay draws the brightest 1 % of the 10 claims (one voxel), not of all 100 (which
    // would be the floor's whole population, at -1, hence every claim).
    let mut scores = vec![-1.0f32; 100];
    for (k, s) in scores.iter_mut().take(10).enumerate() {
        *s = (k + 1) as f32 / 10.0;
    }
    let pred = vec![1u8; 100];
    let cut = overlay_cut(&scores, &pred, 2.0, 0.01);
    assert_eq!(scores.iter().filter(|s| **s > cut).count(), 1, "cut {cut}");
    // Floored columns leave the colour range too: 16 x 16 x 4, 10 columns claiming
    // 0.1 .. 1.0, 200 occupied columns at the floor.
    let d = preview_dataset();
    let g = d.grid;
    let mut scores = vec![-1.0f32; g.len()];
    let mut pred = vec![0u8; g.len()];
    for c in 0..210usize {
        let (x, y) = (c / 16, c % 16);
        pred[g.index(x, y, 0)] = 1;
        if c < 10 {
            scores[g.index(x, y, 0)] = (c + 1) as f32 / 10.0;
        }
    }
    // Nearest ranks 2 % and 98 % of the 10 claims: 0.1 and 1.0 (not -1 and 0.x).
    let (lo, hi) = colour_range(&scores, &pred, g.dims);
    assert!(
        (lo - 0.1).abs() < 1e-6 && (hi - 1.0).abs() < 1e-6,
        "({lo}, {hi})"
    );
}

#[test]
fn camera_pane_overlays_the_brightest_occupied_voxel_under_the_threshold() {
    let d = preview_dataset();
    let g = d.grid;
    let (w, h) = (400u32, 120u32);
    let cam = Calib::kitti_odometry_00()
        .scaled_to((1241, 376), (w, h))
        .cam2_from_velo();
    // Voxels whose centre projects into the image, with their pixels.
    let seen: Vec<(usize, (u32, u32))> = (0..g.len())
        .filter_map(|i| {
            let [x, y, z] = g.coords(i);
            let c = g.centre(x, y, z);
            let (u, v, depth) = project(&cam, [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])]);
            (depth > 1.0 && u >= 0.0 && v >= 0.0 && u < f64::from(w) && v < f64::from(h))
                .then(|| (i, (u as u32, v as u32)))
        })
        .collect();
    assert!(seen.len() >= 2, "the test needs two voxels in view");
    // The farthest-apart pair in the image: the bright one and a dim one.
    let (a, b) = seen
        .iter()
        .flat_map(|p| seen.iter().map(move |q| (p, q)))
        .max_by_key(|(p, q)| {
            (i64::from(p.1.0) - i64::from(q.1.0)).abs()
                + (i64::from(p.1.1) - i64::from(q.1.1)).abs()
        })
        .unwrap();
    // Two voxels predicted occupied, both under the threshold of 0.5; the brightest 1 % of two
    // is voxel a alone. The empty voxels score 0.
    let mut scores = vec![0.0f32; g.len()];
    let mut pred = vec![0u8; g.len()];
    (scores[a.0], scores[b.0]) = (0.3, 0.1);
    (pred[a.0], pred[b.0]) = (1, 1);
    let image = RgbImage::new(w, h);
    let p = preview_input("t", &d, &image, &cam, (&pred, &scores, None), &[]);
    let img = render(&p).unwrap();
    let l = PreviewLayout::new(g.dims, (w, h), false);
    let at = |(u, v): (u32, u32)| img.get(l.camera.0 + u, l.camera.1 + v);
    assert_ne!(
        at(a.1),
        [0, 0, 0],
        "the frame's brightest occupied voxel is overlaid"
    );
    assert_eq!(
        at(b.1),
        [0, 0, 0],
        "a voxel under the threshold and outside the brightest 1 % is not"
    );
}
