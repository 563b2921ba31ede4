//! Deterministic synthetic frames for tests, examples and `model info` timings: a KITTI-like
//! camera (sequence 08's P2 and Tr), a depth map of a flat road with a wall, a smooth image,
//! and a label grid with a few classes. Not data: shapes and magnitudes only.

use tch::{Device, Kind, Tensor};

use crate::geometry::ImageFromVelo;
use crate::interfaces::FrameInputs;

/// KITTI sequence 08 camera-2 projection P2 (1226 x 370 images).
pub const KITTI_P2: [[f64; 4]; 3] = [
    [718.856, 0.0, 607.1928, 45.38225],
    [0.0, 718.856, 185.2157, -0.1130887],
    [0.0, 0.0, 1.0, 0.003779761],
];

/// KITTI odometry velodyne-to-camera-0 transform Tr (typical values).
pub const KITTI_TR: [[f64; 4]; 3] = [
    [4.276802e-04, -9.999672e-01, -8.084491e-03, -1.198459e-02],
    [-7.210626e-03, 8.081198e-03, -9.999413e-01, -5.403984e-02],
    [9.999738e-01, 4.859485e-04, -7.206933e-03, -2.921968e-01],
];

/// The projection for an image of `[h, w]` (P2's principal point and focal length scaled
/// from 1226 x 370).
pub fn kitti_like_projection(h: i64, w: i64) -> ImageFromVelo {
    let (sx, sy) = (w as f64 / 1226.0, h as f64 / 370.0);
    let mut p = KITTI_P2;
    for v in p[0].iter_mut() {
        *v *= sx;
    }
    for v in p[1].iter_mut() {
        *v *= sy;
    }
    ImageFromVelo::from_p_tr(p, KITTI_TR)
}

/// A synthetic frame of `[h, w]`: road plane below the horizon (camera 1.73 m high), a wall
/// at 30 m above it, an image with gentle gradients plus seeded noise.
pub fn synthetic_frame(h: i64, w: i64, seed: i64, device: Device) -> FrameInputs {
    tch::manual_seed(seed);
    let proj = kitti_like_projection(h, w);
    let (fy, cy) = (
        KITTI_P2[1][1] * h as f64 / 370.0,
        KITTI_P2[1][2] * h as f64 / 370.0,
    );
    let v = Tensor::arange(h, (Kind::Float, device))
        .view([h, 1])
        .expand([h, w], false);
    let below = v.gt(cy + 1.0);
    let road = (fy * 1.73) / (&v - cy).clamp_min(1.0);
    let depth = road
        .clamp_max(30.0)
        .where_self(&below, &Tensor::full([h, w], 30.0, (Kind::Float, device)));
    let u = Tensor::arange(w, (Kind::Float, device))
        .view([1, w])
        .expand([h, w], false);
    let base = Tensor::stack(
        &[&u / w as f64, &v / h as f64, (&u + &v) / (h + w) as f64],
        0,
    );
    let image = (base * 0.8 + Tensor::rand([3, h, w], (Kind::Float, device)) * 0.2).clamp(0.0, 1.0);
    FrameInputs {
        image,
        depth,
        image_from_velo: proj,
    }
}

/// A label grid [X, Y, Z] (int64): mostly empty, a ground layer of road (9) and sidewalk
/// (11), blocks of car (1), building (13), vegetation (15), a few tail voxels (pole 18,
/// person 6), and an ignore (255) slab.
pub fn synthetic_labels(grid: [i64; 3], device: Device) -> Tensor {
    let [x, y, z] = grid;
    let l = Tensor::zeros([x, y, z], (Kind::Int64, device));
    let fill = |l: &Tensor, xr: (i64, i64), yr: (i64, i64), zr: (i64, i64), v: i64| {
        let xs = (xr.0.min(x), xr.1.min(x));
        let ys = (yr.0.min(y), yr.1.min(y));
        let zs = (zr.0.min(z), zr.1.min(z));
        if xs.0 < xs.1 && ys.0 < ys.1 && zs.0 < zs.1 {
            let _ = l
                .narrow(0, xs.0, xs.1 - xs.0)
                .narrow(1, ys.0, ys.1 - ys.0)
                .narrow(2, zs.0, zs.1 - zs.0)
                .fill_(v);
        }
    };
    fill(&l, (0, x), (0, y / 2), (0, 1), 9);
    fill(&l, (0, x), (y / 2, y), (0, 1), 11);
    fill(&l, (x / 4, x / 2), (y / 4, y / 2), (1, (z / 2).max(2)), 1);
    fill(&l, (x / 2, x), (3 * y / 4, y), (1, z), 13);
    fill(&l, (3 * x / 4, x), (0, y / 4), (1, z), 15);
    fill(&l, (x / 8, x / 8 + 2), (y / 8, y / 8 + 2), (1, z), 18);
    fill(
        &l,
        (x / 2 + 1, x / 2 + 3),
        (y / 2, y / 2 + 2),
        (1, (z / 2).max(2)),
        6,
    );
    fill(&l, (x - 2, x), (y / 4, y / 2), (0, z), 255);
    l
}
