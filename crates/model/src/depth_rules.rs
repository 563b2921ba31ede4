//! What the product's score rules read from a frame's depth map, whichever network runs: the
//! points per label voxel (the depth-conflict rule, [`crate::score::DepthConflict`]) and the
//! seen space (`[score] unseen = "floor"`, [`crate::seen`]). Not a part of either network.

use tch::{Device, Kind, Tensor};

use crate::error::{Result, input_error, shape_error};
use crate::geometry::ImageFromVelo;
use crate::lift::proposal::{self, GridGeometry, PointFilter};
use crate::seen::{SeenGrid, seen_space};

/// The label grid the rules count in, and the pseudo-LiDAR filter of their points.
#[derive(Debug, Clone, Copy)]
pub struct DepthRules {
    grid: SeenGrid,
    filter: PointFilter,
    device: Device,
}

impl DepthRules {
    /// Rules over a label grid of `dims` voxels of `voxel` metres from `origin`, keeping the
    /// points with x >= 0 and height <= 80 m (the released network's presets; the project's
    /// models give their own filter).
    pub fn new(dims: [i64; 3], voxel: f64, origin: [f64; 3], device: Device) -> DepthRules {
        DepthRules::with_filter(
            SeenGrid {
                dims,
                voxel,
                origin,
            },
            PointFilter {
                min_x: 0.0,
                max_height: 80.0,
            },
            device,
        )
    }

    pub(crate) fn with_filter(grid: SeenGrid, filter: PointFilter, device: Device) -> DepthRules {
        DepthRules {
            grid,
            filter,
            device,
        }
    }

    /// The depth map [H, W] (metres, float) on the rules' device as float32.
    fn depth(&self, depth: &Tensor) -> Result<Tensor> {
        let s = depth.size();
        if s.len() != 2 {
            return Err(shape_error("depth", "[H, W]", s));
        }
        match depth.kind() {
            Kind::Float | Kind::Double | Kind::Half | Kind::BFloat16 => {
                Ok(depth.to_device(self.device).to_kind(Kind::Float))
            }
            k => Err(input_error(
                "depth",
                format!("dtype {k:?} unsupported; pass float32 metres"),
            )),
        }
    }

    /// The depth map's points per label voxel, uint8 [X, Y, Z] saturated at 255; `proj` is
    /// the frame's P2 @ [Tr; 0 0 0 1].
    pub fn hits(&self, depth: &Tensor, proj: &ImageFromVelo) -> Result<Tensor> {
        proj.validate()?;
        let depth = self.depth(depth)?;
        let g = GridGeometry {
            dims: self.grid.dims,
            voxel: [self.grid.voxel; 3],
            origin: self.grid.origin,
        };
        Ok(match proj.velo_from_pixel_depth() {
            Some((inv, p4)) => {
                proposal::hit_counts(&proposal::pseudo_lidar(&depth, inv, p4, self.filter), g)
            }
            None => Tensor::zeros(g.dims, (Kind::Uint8, self.device)),
        })
    }

    /// The points per label voxel of precomputed pseudo-LiDAR points (velodyne x, y, z,
    /// float [N, 3], e.g. the released point files), uint8 [X, Y, Z] saturated at 255, with the
    /// same point filter as [`DepthRules::hits`].
    pub fn hits_of_points(&self, points: &Tensor) -> Result<Tensor> {
        let s = points.size();
        if s.len() != 2 || s[1] != 3 {
            return Err(shape_error("points", "[N, 3] (velodyne x, y, z)", s));
        }
        if !matches!(points.kind(), Kind::Float | Kind::Double) {
            return Err(input_error(
                "points",
                format!("dtype {:?} unsupported; pass float32", points.kind()),
            ));
        }
        let pts = points.to_device(self.device).to_kind(Kind::Float);
        let keep = pts
            .select(1, 0)
            .ge(self.filter.min_x)
            .logical_and(&pts.select(1, 2).lt(self.filter.max_height));
        let kept = pts.index_select(0, &keep.nonzero().squeeze_dim(1));
        let g = GridGeometry {
            dims: self.grid.dims,
            voxel: [self.grid.voxel; 3],
            origin: self.grid.origin,
        };
        Ok(proposal::hit_counts(&kept, g))
    }

    /// The frame's seen space at the label grid, bool [X, Y, Z], `margin` metres deep.
    pub fn seen(&self, depth: &Tensor, proj: &ImageFromVelo, margin: f64) -> Result<Tensor> {
        proj.validate()?;
        seen_space(&self.depth(depth)?, proj, self.grid, margin)
    }
}
