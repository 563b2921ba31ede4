//! The released view transform (the dataset's `vox2pix` + FLoSP, docs/released-sgn.md
//! quirk 2): every half-grid voxel centre is projected into the image crop and reads the
//! stride-16 feature map at the nearest cell; voxels out of view get zeros. No weights.
//!
//! Arithmetic as released: voxel centres `origin + 0.4 * (index + 0.5)` in float32;
//! `cam = Tr [p, 1]` in float64; `K = P2[:3, :3]` rounded to float32, then used in float64;
//! `pixel = round-half-to-even((K cam)[:2] / max((K cam)[2], 1e-6))` as int64. In view iff
//! `0 <= u < W`, `0 <= v < H` (the crop) and `cam z > 0`; the feature comes from cell
//! `(v // 16, u // 16)`.
//!
//! RELEASED QUIRK: P2's translation column is ignored (camera 2's baseline offset is not
//! applied): the projection is that of a camera at camera 0's centre with camera 2's
//! intrinsics. The index is computed on the CPU in float64, the products summed as numpy's
//! `np.dot` does (`camera::dot`).

use tch::Tensor;

use super::camera::{ReleasedCamera, dot};
use super::config::{IMAGE_STRIDE, ReleasedConfig};
use crate::error::{Result, input_error, shape_error};

/// Where each half-grid voxel reads the image features. N = X * Y * Z of the half grid,
/// voxels in C order (z fastest); all on the CPU.
#[derive(Debug)]
pub struct ViewIndex {
    /// Projected pixel (u, v) of each voxel centre, int64 [N, 2] (meaningful where in view).
    pub pixel: Tensor,
    /// Voxel centre inside the crop with positive camera depth, bool [N].
    pub in_view: Tensor,
    /// Flat index `(v // 16) * w + u // 16` into the [h, w] feature map, int64 [N]; `h * w`
    /// (one past the map) for voxels out of view.
    pub gather: Tensor,
}

/// The view index of `cfg`'s half grid for `camera`, against a feature map of `feat_hw`.
pub fn view_index(
    cfg: &ReleasedConfig,
    camera: &ReleasedCamera,
    feat_hw: [i64; 2],
) -> Result<ViewIndex> {
    let [xh, yh, zh] = cfg.feature_grid();
    let [crop_h, crop_w] = cfg.image_crop;
    let [h, w] = feat_hw;
    if (crop_h - 1) / IMAGE_STRIDE >= h || (crop_w - 1) / IMAGE_STRIDE >= w {
        return Err(input_error(
            "image features",
            format!(
                "map {h} x {w} does not cover the crop {crop_h} x {crop_w} at stride {IMAGE_STRIDE}"
            ),
        ));
    }
    // float32 voxel centres, as released (0.4 m = two label voxels)
    let size = (2.0 * cfg.voxel_size) as f32;
    let origin = cfg.grid_origin().map(|o| o as f32);
    let tr = camera.velo_to_cam;
    // K rounded to float32, then used in float64
    let k: [[f64; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| camera.p2[i][j] as f32 as f64));
    let n = (xh * yh * zh) as usize;
    let mut pixel = Vec::with_capacity(2 * n);
    let mut in_view = Vec::with_capacity(n);
    let mut gather = Vec::with_capacity(n);
    for ix in 0..xh {
        for iy in 0..yh {
            for iz in 0..zh {
                let centre = [ix, iy, iz].map(|i| i as f32 + 0.5);
                let p: [f64; 3] = std::array::from_fn(|a| (origin[a] + size * centre[a]) as f64);
                let cam: [f64; 3] = std::array::from_fn(|r| dot(&tr[r], &[p[0], p[1], p[2], 1.0]));
                let uvw: [f64; 3] = std::array::from_fn(|r| dot(&k[r], &cam));
                let depth = uvw[2].max(1e-6);
                let u = round_to_i64(uvw[0] / depth);
                let v = round_to_i64(uvw[1] / depth);
                let seen = (0..crop_w).contains(&u) && (0..crop_h).contains(&v) && cam[2] > 0.0;
                pixel.push(u);
                pixel.push(v);
                in_view.push(seen);
                gather.push(if seen {
                    (v / IMAGE_STRIDE) * w + u / IMAGE_STRIDE
                } else {
                    h * w
                });
            }
        }
    }
    Ok(ViewIndex {
        pixel: Tensor::from_slice(&pixel).view([n as i64, 2]),
        in_view: Tensor::from_slice(&in_view),
        gather: Tensor::from_slice(&gather),
    })
}

/// numpy's `round` (half to even) then `astype(int64)`; non-finite and out-of-range values
/// (never in view) saturate.
fn round_to_i64(x: f64) -> i64 {
    x.round_ties_even() as i64
}

/// Nearest gather of image features [C, h, w] to the half grid: [C, X, Y, Z] (contiguous),
/// zeros where out of view. Runs on the features' device.
pub fn lift_features(features: &Tensor, view: &ViewIndex, grid: [i64; 3]) -> Result<Tensor> {
    let size = features.size();
    if size.len() != 3 {
        return Err(shape_error("image features", "[C, h, w]", size));
    }
    let (c, hw) = (size[0], size[1] * size[2]);
    let n = grid.iter().product::<i64>();
    if view.gather.size() != [n] {
        return Err(shape_error(
            "view gather index",
            format!("[{n}]"),
            view.gather.size(),
        ));
    }
    let flat = Tensor::cat(
        &[
            features.reshape([c, hw]),
            Tensor::zeros([c, 1], (features.kind(), features.device())),
        ],
        1,
    );
    let index = view.gather.to_device(features.device());
    Ok(flat
        .index_select(1, &index)
        .view([c, grid[0], grid[1], grid[2]]))
}
