//! FLoSP view transform (MonoScene's Features Line of Sight Projection, used by ProOOD+SGN,
//! supplement "View Transformation"): the centre of every 3D feature-grid voxel is projected
//! through the frame's P2 @ [Tr; 0 0 0 1] and the 2D feature map is sampled there bilinearly;
//! voxels that project outside the image or lie behind the camera get zero features.
//!
//! Pixel convention: KITTI pixel centres at integer (u, v). A stride-s encoder output j is
//! centred on image pixel s*j, so feature coordinate = u / s, sampled with `grid_sample`
//! (`align_corners = true`, zero padding). Single scale: MonoScene sums several scales; here
//! the neck has already fused them.

use tch::{Device, Kind, Tensor};

use crate::geometry::ImageFromVelo;

/// Precomputed homogeneous voxel centres of the feature grid.
#[derive(Debug)]
pub(crate) struct Flosp {
    centres_h: Tensor,
    grid: [i64; 3],
    stride: i64,
}

impl Flosp {
    /// `centres` [N, 3] velodyne-frame voxel centres (C order over x, y, z).
    pub(crate) fn new(centres: &Tensor, grid: [i64; 3], stride: i64, device: Device) -> Flosp {
        let n = centres.size()[0];
        let ones = Tensor::ones([n, 1], (Kind::Float, device));
        Flosp {
            centres_h: Tensor::cat(&[centres.to_device(device), ones], 1),
            grid,
            stride,
        }
    }

    /// Pixel coordinates (u, v) [N, 2] and the in-image mask [N] of every voxel centre.
    pub(crate) fn project(&self, proj: &ImageFromVelo, image_hw: [i64; 2]) -> (Tensor, Tensor) {
        let p = proj.tensor(self.centres_h.device());
        let h = self.centres_h.matmul(&p.tr()); // [N, 3] = (u w, v w, w)
        let w = h.select(1, 2);
        let safe_w = w.clamp_min(1e-6);
        let u = h.select(1, 0) / &safe_w;
        let v = h.select(1, 1) / &safe_w;
        let (hh, ww) = (image_hw[0] as f64, image_hw[1] as f64);
        let inside = w
            .gt(1e-6)
            .logical_and(&u.ge(0.0))
            .logical_and(&u.lt(ww))
            .logical_and(&v.ge(0.0))
            .logical_and(&v.lt(hh));
        (Tensor::stack(&[u, v], 1), inside)
    }

    /// feat2d [1, C2, h, w] -> F^3D [C2, x, y, z].
    pub(crate) fn forward(
        &self,
        feat2d: &Tensor,
        proj: &ImageFromVelo,
        image_hw: [i64; 2],
    ) -> Tensor {
        let (uv, inside) = self.project(proj, image_hw);
        let size = feat2d.size();
        let (c, fh, fw) = (size[1], size[2], size[3]);
        let s = self.stride as f64;
        let norm = |coord: Tensor, extent: i64| {
            if extent > 1 {
                coord / s * (2.0 / (extent - 1) as f64) - 1.0
            } else {
                coord * 0.0
            }
        };
        let gx = norm(uv.select(1, 0), fw);
        let gy = norm(uv.select(1, 1), fh);
        let n = gx.size()[0];
        // Non-finite coordinates (behind the camera) are masked below; keep them finite here.
        let grid = Tensor::stack(&[gx, gy], 1)
            .nan_to_num(0.0, 0.0, 0.0)
            .clamp(-2.0, 2.0)
            .view([1, 1, n, 2]);
        let sampled = feat2d.grid_sampler(&grid, 0, 0, true); // [1, C2, 1, N]
        let mask = inside.to_kind(Kind::Float).view([1, 1, 1, n]);
        (sampled * mask).view([c, self.grid[0], self.grid[1], self.grid[2]])
    }
}
