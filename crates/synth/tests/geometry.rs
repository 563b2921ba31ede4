//! The ground truth agrees with the ray-cast geometry: depth back-projects onto occupied
//! voxels, occluded voxels lie behind occupied ones along camera rays, voxels the camera
//! sees are valid. On the SemanticKITTI grid (256 x 256 x 32 of 0.2 m) with a small image.

mod common;

use common::{layout, read_gt, small};
use proood_formats::npy::read_npy;
use proood_synth::material::{Material, code_of};
use proood_synth::raycast::{Geom, walk};
use proood_synth::{generate, simulate};

const GRID: [usize; 3] = [256, 256, 32];
const IMAGE: (u32, u32) = (320, 96);

/// The voxel containing velodyne point `p`.
fn voxel(g: &Geom, p: [f64; 3]) -> Option<[usize; 3]> {
    g.cell_of([p[0] as f32, p[1] as f32, p[2] as f32])
}

/// True when voxel `c` or one of its 26 neighbours is occupied.
fn near_occupied(g: &Geom, occupied: &dyn Fn(usize) -> bool, c: [usize; 3]) -> bool {
    for dx in -1i64..=1 {
        for dy in -1i64..=1 {
            for dz in -1i64..=1 {
                let q = [c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz];
                if (0..3).all(|a| q[a] >= 0 && q[a] < g.dims[a] as i64)
                    && occupied(g.index([q[0] as usize, q[1] as usize, q[2] as usize]))
                {
                    return true;
                }
            }
        }
    }
    false
}

#[test]
fn depth_occlusion_and_validity_follow_the_rays() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small(dir.path(), GRID, IMAGE, 1, 11);
    cfg.sequences = vec!["07".into()];
    generate(&cfg, &|_, _, _| {}).unwrap();
    let sim = simulate(&cfg, "07").unwrap();
    let window = sim.window(0, 0);
    let f = sim.frame(&window, 0, true);
    let g = sim.label;
    let cam = &sim.cam;
    let gt = f.gt.as_ref().unwrap();
    let files = read_gt(dir.path(), "07", 0, GRID);
    // The in-memory frame is what was written.
    assert!(gt.invalid == files.invalid && gt.occluded == files.occluded && gt.scan == files.bin);
    let occupied = |i: usize| gt.codes[i] != Material::Empty as u8;
    assert!(
        files
            .raw
            .iter()
            .enumerate()
            .all(|(i, &r)| (r != 0) == occupied(i))
    );

    let (w, h) = (IMAGE.0 as usize, IMAGE.1 as usize);
    let (mut inside, mut on_surface, mut surface_valid, mut front_valid, mut surface_occluded) =
        (0, 0, 0, 0, 0);
    let (mut at_surface, mut in_labelled) = (0, 0);
    for v in 0..h {
        for u in 0..w {
            let z = f64::from(f.render.depth[v * w + u]);
            if z <= 0.0 {
                continue;
            }
            // The surface point itself, as a perfect depth sensor would give it, lies in a
            // voxel labelled occupied (labels hold the surfaces, as LiDAR-voxelised ones do).
            if let Some(c) = voxel(&g, cam.back_project(u as f64, v as f64, z)) {
                at_surface += 1;
                in_labelled += usize::from(occupied(g.index(c)));
            }
            // Just past the entry face, inside the voxel the ray hit.
            let p = cam.back_project(u as f64, v as f64, z + 0.01);
            let Some(c) = voxel(&g, p) else { continue };
            inside += 1;
            let i = g.index(c);
            on_surface += usize::from(near_occupied(&g, &occupied, c));
            surface_valid += usize::from(!gt.invalid[i]);
            surface_occluded += usize::from(gt.occluded[i]);
            // Halfway along the ray: free space the camera sees through.
            if let Some(m) = voxel(&g, cam.back_project(u as f64, v as f64, z * 0.5)) {
                front_valid += usize::from(!gt.invalid[g.index(m)] && !occupied(g.index(m)));
            }
        }
    }
    assert!(inside > 5000, "{inside} pixels see into the grid");
    let frac = |k: usize| k as f64 / inside as f64;
    let labelled = in_labelled as f64 / at_surface as f64;
    eprintln!("exact surface points in labelled voxels: {labelled:.4} of {at_surface}");
    // A label voxel sees a world cell that reaches a sixth of a voxel into it (three
    // sub-samples per axis); surfaces in the outer sixth of a voxel are missed. With one
    // sample at the centre this was about a half for the camera-facing faces.
    assert!(
        labelled > 0.8,
        "exact surface points in a voxel labelled occupied: {labelled}"
    );
    assert!(
        frac(on_surface) > 0.995,
        "exact depth lands on an occupied voxel or its neighbour: {}",
        frac(on_surface)
    );
    assert!(
        frac(surface_valid) > 0.97,
        "the surfaces the camera sees are valid: {}",
        frac(surface_valid)
    );
    assert!(
        frac(front_valid) > 0.97,
        "free space in front of them is valid and empty: {}",
        frac(front_valid)
    );
    // 2.8 % with the surface-holding labels: a voxel a surface reaches only a sixth into has
    // its centre behind that surface, and its face neighbours towards the camera can be
    // labelled too, so nothing marks it observed (one centre sample: under 2 %).
    assert!(
        frac(surface_occluded) < 0.035,
        "seen surfaces are not occluded: {}",
        frac(surface_occluded)
    );

    // The noisy depth file: near pixels back-project onto occupied voxels or neighbours.
    let (_, l) = layout(dir.path());
    let noisy = read_npy::<f32>(&l.depth_path("07", 0), Some(&[h, w])).unwrap();
    let (mut near, mut near_ok) = (0, 0);
    for v in 0..h {
        for u in 0..w {
            let z = f64::from(noisy[v * w + u]);
            if z <= 0.0 || z > 8.0 {
                continue;
            }
            if let Some(c) = voxel(&g, cam.back_project(u as f64, v as f64, z + 0.01)) {
                near += 1;
                near_ok += usize::from(near_occupied(&g, &occupied, c));
            }
        }
    }
    assert!(
        near > 1000 && near_ok as f64 > 0.9 * near as f64,
        "noisy near depth: {near_ok} of {near}"
    );

    // Occluded voxels: the ray from the camera to the voxel's centre crosses an occupied
    // voxel first.
    let o = cam.centre_velo();
    let o = [o[0] as f32, o[1] as f32, o[2] as f32];
    let (mut tested, mut behind) = (0, 0);
    for (i, _) in gt
        .occluded
        .iter()
        .enumerate()
        .filter(|(_, b)| **b)
        .step_by(97)
    {
        let c = [
            i / (GRID[1] * GRID[2]),
            (i / GRID[2]) % GRID[1],
            i % GRID[2],
        ];
        let centre = [0, 1, 2].map(|a| g.origin[a] + (c[a] as f32 + 0.5) * g.voxel);
        let d = [centre[0] - o[0], centre[1] - o[1], centre[2] - o[2]];
        let blocked = walk(&g, o, d, 1.0, |s| {
            s.index != i && occupied(s.index) && s.t1 < 0.999
        })
        .is_some();
        tested += 1;
        behind += usize::from(blocked);
    }
    assert!(
        tested > 200 && behind as f64 > 0.97 * tested as f64,
        "occluded voxels behind occupied ones: {behind} of {tested}"
    );

    // Anomalies are labelled in the ground truth and seen in the image.
    let anomaly = Material::Anomaly as u8;
    assert!(gt.codes.contains(&anomaly));
    assert!(f.render.hit.contains(&anomaly));
    assert!(window.cells.iter().any(|&c| code_of(c) == anomaly));
}

#[test]
fn the_right_camera_sees_the_same_surfaces_shifted_by_their_disparity() {
    // Camera 3 is P3: 0.53 m right of camera 2. A surface point of exact depth z at left
    // pixel (u, v) appears at (u - f B / z, v) in the right image; there the colours agree
    // up to the two sensors' noise, unlike at the same pixel (u, v).
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small(dir.path(), [64, 64, 8], IMAGE, 1, 11);
    cfg.sequences = vec!["07".into()];
    generate(&cfg, &|_, _, _| {}).unwrap();
    let (_, l) = layout(dir.path());
    let calib = proood_formats::calib::Calib::read(&l.calib_path("07")).unwrap();
    let left = proood_formats::image::read_png(&l.image_path("07", 0)).unwrap();
    let right = proood_formats::image::read_png(&l.right_image_path("07", 0)).unwrap();
    assert_eq!((right.width, right.height), IMAGE);
    let sim = simulate(&cfg, "07").unwrap();
    let f = sim.frame(&sim.window(0, 0), 0, false);
    assert_eq!(
        f.right.as_deref(),
        Some(&right.data[..]),
        "the in-memory right image is what was written"
    );
    assert_eq!(
        f.render.rgb, left.data,
        "the left image is unchanged by rendering the right one"
    );
    let fb = calib.p[2][0] * (calib.p[2][3] - calib.p[3][3]) / calib.p[2][0];
    assert!(
        (fb / calib.p[2][0] - 0.532).abs() < 0.002,
        "baseline {}",
        fb / calib.p[2][0]
    );
    let (w, h) = (IMAGE.0 as usize, IMAGE.1 as usize);
    let grey = |img: &[u8], u: usize, v: usize| {
        img[(v * w + u) * 3..(v * w + u) * 3 + 3]
            .iter()
            .map(|&c| f64::from(c))
            .sum::<f64>()
            / 3.0
    };
    let (mut n, mut shifted, mut unshifted) = (0usize, 0.0, 0.0);
    for v in 0..h {
        for u in 0..w {
            let z = f64::from(f.render.depth[v * w + u]);
            let d = fb / z;
            if z <= 0.0 || d < 3.0 || (u as f64) < d + 1.0 {
                continue;
            }
            let ur = (u as f64 - d).round() as usize;
            n += 1;
            shifted += (grey(&left.data, u, v) - grey(&right.data, ur, v)).abs();
            unshifted += (grey(&left.data, u, v) - grey(&right.data, u, v)).abs();
        }
    }
    let (shifted, unshifted) = (shifted / n as f64, unshifted / n as f64);
    assert!(
        n > 5000 && shifted < 0.5 * unshifted,
        "{n} pixels: mean grey difference {shifted:.2} at the disparity, {unshifted:.2} without"
    );
    // Without the right camera nothing else changes and no image_3 is left behind.
    let plain = dir.path().join("plain");
    let mut cfg2 = cfg.clone();
    cfg2.out = plain.clone();
    cfg2.right_camera = false;
    generate(&cfg2, &|_, _, _| {}).unwrap();
    let (_, l2) = layout(&plain);
    assert!(!l2.right_image_dir("07").exists());
    assert_eq!(
        std::fs::read(l2.image_path("07", 0)).unwrap(),
        std::fs::read(l.image_path("07", 0)).unwrap()
    );
    assert_eq!(
        std::fs::read(l2.depth_path("07", 0)).unwrap(),
        std::fs::read(l.depth_path("07", 0)).unwrap()
    );
    // Regenerating into the first folder without it removes the old right images.
    cfg2.out = dir.path().to_owned();
    generate(&cfg2, &|_, _, _| {}).unwrap();
    assert!(!l.right_image_path("07", 0).exists());
}
