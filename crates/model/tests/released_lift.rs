//! The released lift part against the plain-PyTorch reference of the released network
//! (`scripts/reference/released_sgn/`), stage by stage, on a seeded stand-in checkpoint and a
//! synthetic frame at the small size (`proood-sgn-small` = the reference's `small-semkitti`).
//!
//! The fixture (`common::released`) is made once and cached: `make_checkpoint.py`,
//! `synthetic_frame.py`, `run_reference.py --threads 1`, and `read_pth.py` to turn the `.pth`
//! into the safetensors an import reads. The comparisons run with one libtorch thread, as the
//! reference did (two threads give float differences of about 1e-7 relative).
//! [`ReleasedLift::trace`] also runs the rest of the depth branch from the reference's
//! `pts_soft_occ`, so each step is checked on the reference's own input.

mod common;

use std::path::Path;
use std::time::Instant;

use common::released::{Fixture, npy, read_calib, run_python};
use common::{reference_dir, run_reference};
use proood_model::released::{
    Calibration, LiftInputs, ReleasedCamera, ReleasedConfig, ReleasedLift, lift, points, view,
};
use tch::{Device, Kind, Tensor, nn};

/// Float stages: largest difference over the largest magnitude (or range) of the reference.
const REL_TOL: f64 = 1e-5;
/// Seeds may differ where the logit is this close to 0.
const SEED_NEAR_TIE: f64 = 1e-4;

fn fixture() -> &'static Fixture {
    common::released::small()
}

/// max |a - b| / scale, scale = max |b| (or b's range when `range`), as float64.
fn rel_diff(name: &str, ours: &Tensor, want: &Tensor, range: bool) -> f64 {
    assert_eq!(ours.size(), want.size(), "{name}: shape");
    let a = ours.to_device(Device::Cpu).to_kind(Kind::Double);
    let b = want.to_kind(Kind::Double);
    let diff = (&a - &b).abs().max().double_value(&[]);
    let scale = if range {
        (b.max() - b.min()).double_value(&[])
    } else {
        b.abs().max().double_value(&[])
    };
    let rel = diff / scale.max(f64::MIN_POSITIVE);
    println!(
        "{name:>16}: max |diff| {diff:.3e}, {} {scale:.3e}, relative {rel:.3e}",
        if range { "range" } else { "max |ref|" }
    );
    rel
}

fn assert_equal(name: &str, ours: &Tensor, want: &Tensor) {
    assert_eq!(ours.size(), want.size(), "{name}: shape");
    let a = ours.to_device(Device::Cpu);
    let b = want.to_kind(a.kind());
    let differ = a.ne_tensor(&b).sum(Kind::Int64).int64_value(&[]);
    println!("{name:>16}: {} values, {differ} differ", a.numel());
    assert_eq!(differ, 0, "{name}: {differ} values differ");
}

fn load_lift(cfg: &ReleasedConfig, checkpoint: &Path) -> (nn::VarStore, ReleasedLift) {
    let mut vs = nn::VarStore::new(Device::Cpu);
    let part = ReleasedLift::new(&vs.root(), cfg).unwrap();
    // the file holds all 714 released tensors; load fills the part's and ignores the rest
    vs.load(checkpoint).unwrap();
    (vs, part)
}

#[test]
fn lift_matches_the_reference_stage_by_stage() {
    tch::set_num_threads(1);
    let f = fixture();
    let cfg = ReleasedConfig::preset("proood-sgn-small").unwrap();

    // every variable is a released key with the released shape; unused keys are not built
    let names = lift::variable_names(&cfg).unwrap();
    let file: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&f.raw)
        .unwrap()
        .into_iter()
        .collect();
    for (name, shape) in &names {
        let t = file
            .get(name)
            .unwrap_or_else(|| panic!("{name} is not a released key"));
        assert_eq!(&t.size(), shape, "{name}");
    }
    assert!(!names.iter().any(|(n, _)| n.contains("layer4")
        || n.contains("__1_1")
        || n.contains("num_batches_tracked")));
    println!(
        "lift variables: {} of the checkpoint's {} tensors",
        names.len(),
        file.len()
    );
    drop(file);

    let (_vs, part) = load_lift(&cfg, &f.raw);
    let image = Tensor::read_npy(&f.image)
        .unwrap()
        .permute([2, 0, 1])
        .contiguous();
    let depth = Tensor::read_npy(&f.depth).unwrap();
    let calib = read_calib(&f.calib);
    let inputs = LiftInputs {
        image: &image,
        depth: Some(&depth),
        points: None,
        calib,
    };
    let soft = npy(&f.dump, "pts_soft_occ");
    let t = part.trace(&inputs, Some(&soft)).unwrap();
    let d = &f.dump;

    // image branch
    assert!(rel_diff("image", &t.image, &npy(d, "image"), false) <= REL_TOL);
    assert!(rel_diff("layer3", &t.layer3, &npy(d, "layer3"), false) <= REL_TOL);
    assert!(rel_diff("img_feat", &t.image_features, &npy(d, "img_feat"), false) <= REL_TOL);
    // view transform: the index is exact
    assert_equal("vt_gather", &t.view.gather, &npy(d, "vt_gather"));
    assert_equal("vt_fov", &t.view.in_view, &npy(d, "vt_fov"));
    let fov = t.view.in_view.unsqueeze(1);
    assert_equal(
        "vt_pixel (fov)",
        &t.view.pixel.masked_select(&fov),
        &npy(d, "vt_pixel").masked_select(&fov),
    );
    assert!(rel_diff("x3d_view", &t.lifted, &npy(d, "x3d_view"), false) <= REL_TOL);
    assert!(
        rel_diff(
            "x3d_bottleneck",
            &t.out.features,
            &npy(d, "x3d_bottleneck"),
            false
        ) <= REL_TOL
    );
    // depth branch up to the sparse stage
    assert_equal("points", &t.points, &npy(d, "points"));
    assert!(!t.voxels.substituted);
    assert_equal(
        "pts_voxels",
        &t.voxels.voxels,
        &npy(d, "pts_voxels").to_kind(Kind::Int64),
    );
    assert!(
        rel_diff(
            "pts_voxel_feats",
            &t.voxel_features,
            &npy(d, "pts_voxel_feats"),
            false
        ) <= REL_TOL
    );
    // from the reference's soft occupancy on
    assert!(rel_diff("pts_bev_1_2", &t.bev, &npy(d, "pts_bev_1_2"), true) <= REL_TOL);
    let logit_ref = npy(d, "occ_logit");
    assert!(rel_diff("occ_logit", &t.out.occupancy, &logit_ref, true) <= REL_TOL);
    assert!(
        rel_diff(
            "occ_guidance",
            &t.out.guidance,
            &npy(d, "occ_guidance"),
            true
        ) <= REL_TOL
    );
    let seeds = t.out.occupancy.gt(0.0);
    let seeds_ref = npy(d, "seed_mask");
    let flipped = seeds
        .ne_tensor(&seeds_ref)
        .logical_and(&logit_ref.abs().ge(SEED_NEAR_TIE))
        .sum(Kind::Int64)
        .int64_value(&[]);
    let n_seeds = seeds.sum(Kind::Int64).int64_value(&[]);
    println!(
        "      seed mask: {n_seeds} seeds (reference {}), {flipped} differ away from a near-tie",
        seeds_ref.sum(Kind::Int64).int64_value(&[])
    );
    assert_eq!(flipped, 0);

    // the layouts of the part's outputs
    assert_eq!(t.out.features.size(), [128, 32, 32, 16]);
    assert_eq!(t.out.occupancy.size(), [32, 32, 16]);
    assert_eq!(t.out.guidance.size(), [8, 32, 32, 16]);

    // the given points instead of the depth map give the same depth branch
    let pts = npy(d, "points");
    let by_points = LiftInputs {
        image: &image,
        depth: None,
        points: Some(&pts),
        calib,
    };
    let t2 = part.trace(&by_points, Some(&soft)).unwrap();
    assert_equal("voxels (points)", &t2.voxels.voxels, &t.voxels.voxels);
    assert_equal(
        "voxel feats (points)",
        &t2.voxel_features,
        &t.voxel_features,
    );

    // the whole forward, the sparse point stage included
    let full = part.forward(&inputs).unwrap();
    assert!(
        rel_diff(
            "occ_logit (forward)",
            &full.occupancy,
            &npy(d, "occ_logit"),
            false
        ) <= REL_TOL
    );
    assert!(
        rel_diff(
            "occ_guidance (forward)",
            &full.guidance,
            &npy(d, "occ_guidance"),
            false
        ) <= REL_TOL
    );
}

/// The reference's weight-free geometry at full size, for SemanticKITTI (the frame's
/// calib.txt) and KITTI-360 (the released loader's constants): view index, pseudo-LiDAR and
/// voxels. Arguments: the frame folder, the output folder.
const GEOMETRY_PY: &str = r#"
import sys
import numpy as np
import torch
sys.path.insert(0, sys.argv[3])
import network as net
import pseudo_lidar as pl
frame, out = sys.argv[1], sys.argv[2]
depth = np.load(frame + "/depth/000000.npy")
cal = pl.read_calib(frame + "/calib.txt")
cases = (("semkitti", "full-semkitti", cal, pl.depth_to_points_kitti(depth, cal)),
         ("kitti360", "full-kitti360", pl.kitti360_released_calib(), pl.depth_to_points_kitti360(depth)))
for name, variant, calib, pts in cases:
    cfg = net.variant(variant)
    H, W = cfg.image_hw
    gather, pix, fov = net.view_transform_index(cfg, calib["P2"], calib["Tr"], (-(-H // 16), -(-W // 16)))
    _, _, voxels, _ = net.voxelise_points(cfg, torch.from_numpy(pts))
    np.save(f"{out}/{name}_gather.npy", gather)
    np.save(f"{out}/{name}_points.npy", pts)
    np.save(f"{out}/{name}_voxels.npy", voxels.numpy())
"#;

#[test]
fn geometry_matches_the_reference_at_full_size_for_both_calibrations() {
    let dir = tempfile::tempdir().unwrap();
    let frame = dir.path().join("frame");
    run_reference(
        "released_sgn/synthetic_frame.py",
        &[frame.to_str().unwrap(), "--size", "full"],
    );
    let script = dir.path().join("geometry.py");
    std::fs::write(&script, GEOMETRY_PY).unwrap();
    let out = dir.path();
    run_python(&[
        script.to_str().unwrap(),
        frame.to_str().unwrap(),
        out.to_str().unwrap(),
        reference_dir().join("released_sgn").to_str().unwrap(),
    ]);
    let depth = Tensor::read_npy(frame.join("depth/000000.npy")).unwrap();
    let calib = read_calib(&frame.join("calib.txt"));
    for (name, preset) in [
        ("semkitti", "proood-sgn"),
        ("kitti360", "proood-sgn-kitti360"),
    ] {
        let cfg = ReleasedConfig::preset(preset).unwrap();
        let camera = ReleasedCamera::resolve(&calib, cfg.calibration);
        let [h, w] = cfg.image_crop.map(|s| (s + 15) / 16);
        let view = view::view_index(&cfg, &camera, [h, w]).unwrap();
        assert_equal(
            &format!("{name} vt_gather"),
            &view.gather,
            &npy(out, &format!("{name}_gather")),
        );
        let points = points::pseudo_lidar(&depth, &camera).unwrap();
        assert_equal(
            &format!("{name} points"),
            &points,
            &npy(out, &format!("{name}_points")),
        );
        let vox = points::voxelise(&cfg, &points).unwrap();
        assert_equal(
            &format!("{name} pts_voxels"),
            &vox.voxels,
            &npy(out, &format!("{name}_voxels")),
        );
    }
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let cfg = ReleasedConfig::preset("proood-sgn-small").unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let part = ReleasedLift::new(&vs.root(), &cfg).unwrap();
    let eye = [
        [100.0, 0.0, 160.0, 0.0],
        [0.0, 100.0, 48.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ];
    let calib = Calibration {
        p0: eye,
        p2: eye,
        tr: [
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ],
    };
    let image = Tensor::zeros([3, 100, 330], (Kind::Uint8, Device::Cpu));
    let depth = Tensor::ones([100, 330], (Kind::Float, Device::Cpu));
    let soft = Tensor::zeros([64, 64, 32], (Kind::Float, Device::Cpu));
    let run = |image: &Tensor, depth: Option<&Tensor>, points: Option<&Tensor>, soft: &Tensor| {
        part.trace(
            &LiftInputs {
                image,
                depth,
                points,
                calib,
            },
            Some(soft),
        )
        .map(|_| ())
        .map_err(|e| e.to_string())
    };
    run(&image, Some(&depth), None, &soft).unwrap();
    let small = Tensor::zeros([3, 90, 330], (Kind::Uint8, Device::Cpu));
    assert!(
        run(&small, Some(&depth), None, &soft)
            .unwrap_err()
            .contains("smaller than the released crop")
    );
    assert!(
        run(&image.to_kind(Kind::Float), Some(&depth), None, &soft)
            .unwrap_err()
            .contains("uint8")
    );
    assert!(
        run(&image.narrow(0, 0, 1), Some(&depth), None, &soft)
            .unwrap_err()
            .contains("[3, H, W]")
    );
    assert!(
        run(&image, None, None, &soft)
            .unwrap_err()
            .contains("depth map or pseudo-LiDAR points")
    );
    let pts = Tensor::zeros([5, 3], (Kind::Float, Device::Cpu));
    assert!(
        run(&image, Some(&depth), Some(&pts), &soft)
            .unwrap_err()
            .contains("not both")
    );
    assert!(
        run(&image, None, Some(&pts.narrow(1, 0, 2)), &soft)
            .unwrap_err()
            .contains("points")
    );
    assert!(
        run(&image, Some(&depth.view([-1])), None, &soft)
            .unwrap_err()
            .contains("depth")
    );
    assert!(
        run(&image, Some(&depth), None, &soft.narrow(2, 0, 16))
            .unwrap_err()
            .contains("soft occupancy")
    );
    // fewer than 10 points: the documented fixed substitute, not an error
    let t = part
        .trace(
            &LiftInputs {
                image: &image,
                depth: None,
                points: Some(&pts),
                calib,
            },
            Some(&soft),
        )
        .unwrap();
    assert!(t.voxels.substituted);
    assert_eq!(t.voxel_features.size()[1], 16);
}

/// Full size (image 370 x 1220, grid 256 x 256 x 32) on this machine's threads, without the
/// sparse stage (its output replaced by zeros): `cargo test --release -p proood-model --test
/// released_lift -- --ignored --nocapture`. Untrained weights: the time does not depend on
/// their values.
#[test]
#[ignore]
fn full_size_timing() {
    let threads: i32 = std::env::var("PROOOD_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(threads);
    let dir = tempfile::tempdir().unwrap();
    let frame = dir.path().join("frame");
    run_reference(
        "released_sgn/synthetic_frame.py",
        &[frame.to_str().unwrap(), "--size", "full"],
    );
    let image_npy = dir.path().join("image.npy");
    let code = format!(
        "import sys, numpy as np; sys.path.insert(0, {:?}); import synthetic_frame as sf; np.save({:?}, sf.read_image({:?}))",
        reference_dir().join("released_sgn").to_str().unwrap(),
        image_npy.to_str().unwrap(),
        frame.join("image_2/000000.png").to_str().unwrap()
    );
    run_python(&["-c", &code]);
    let image = Tensor::read_npy(&image_npy)
        .unwrap()
        .permute([2, 0, 1])
        .contiguous();
    let depth = Tensor::read_npy(frame.join("depth/000000.npy")).unwrap();
    let calib = read_calib(&frame.join("calib.txt"));
    let cfg = ReleasedConfig::preset("proood-sgn").unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let part = ReleasedLift::new(&vs.root(), &cfg).unwrap();
    let soft = Tensor::zeros([256, 256, 32], (Kind::Float, Device::Cpu));
    let inputs = LiftInputs {
        image: &image,
        depth: Some(&depth),
        points: None,
        calib,
    };
    let _ = part.trace(&inputs, Some(&soft)).unwrap(); // warm-up
    let mut times = Vec::new();
    for _ in 0..3 {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let t = part.trace(&inputs, Some(&soft)).unwrap();
        times.push((
            t0.elapsed().as_secs_f64(),
            cpu_seconds().zip(c0).map(|(b, a)| b - a),
        ));
        assert_eq!(t.out.features.size(), [128, 128, 128, 16]);
        println!(
            "points {}, voxels {}",
            t.points.size()[0],
            t.voxels.voxels.size()[0]
        );
    }
    times.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (wall, cpu) = times[1];
    println!(
        "released lift, full size, {threads} threads, without the sparse stage: median {wall:.2} s wall, {} CPU (runs {times:?})",
        cpu.map_or("?".to_owned(), |c| format!("{c:.2} s"))
    );
}

/// This process's user + system CPU time (Linux `/proc/self/stat`, 100 ticks a second).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
