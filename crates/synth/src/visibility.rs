//! The visibility masks of a frame's voxel grid, by depth-buffer tests.
//!
//! Each observing camera has a depth map of the world (the first surface along each of its
//! pixel rays, ray cast through the 0.2 m world). A voxel is *observed* by a camera when
//! its centre projects into the image in front of the surface seen at that pixel; an
//! occupied voxel also when it borders observed free space (its exposed face is seen), and
//! observation reaches [`FOLIAGE_DEPTH`] into vegetation (LiDAR and stereo see into
//! foliage, as the accumulated SemanticKITTI scans do).
//!
//! - `.invalid`: voxels observed by none of the cameras of this frame and of nearby frames
//!   ([`OBSERVER_OFFSETS`]: 8, 6, 4 and 2 frames before, 2 and 4 after; earlier cameras see
//!   the near ground and roadsides this frame's camera misses, later ones what it sees
//!   only obliquely). SemanticKITTI marks voxels no scan of the sequence saw the same way.
//! - `.occluded`: voxels inside this frame's camera view behind the first surface.
//! - `.bin`: voxels hit first by a simulated 64-beam LiDAR at the velodyne origin
//!   (elevations +2 to -24.8 degrees, 0.2 degree azimuth steps, 80 m range): the frame's
//!   voxelised scan.

use crate::camera::Camera;
use crate::material::Material;
use crate::math::Pose2;
use crate::raycast::{Geom, first_hit};
use crate::voxelize::FrameGrid;
use rayon::prelude::*;

/// Frame offsets of the cameras whose views count as observations (0 = this frame).
pub const OBSERVER_OFFSETS: [i64; 7] = [0, -8, -6, -4, -2, 2, 4];
/// How far behind a vegetation surface voxels still count as observed, metres.
pub const FOLIAGE_DEPTH: f32 = 0.6;
/// LiDAR beams.
pub const LIDAR_BEAMS: usize = 64;
/// LiDAR range, metres.
pub const LIDAR_RANGE: f32 = 80.0;

/// One observing camera: a projection from the frame's velodyne coordinates into its
/// image and its depth map, sampled every `stride` pixels.
#[derive(Debug, Clone)]
pub struct Observer {
    m: [[f32; 4]; 3],
    depth: Vec<f32>,
    cols: usize,
    rows: usize,
    stride: usize,
    max_u: f32,
    max_v: f32,
}

/// What an observer sees of a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// Outside its view.
    Outside,
    /// In view, in front of (or on) the first surface.
    Visible,
    /// In view, behind the first surface.
    Behind,
}

impl Observer {
    /// The observer whose velodyne pose in the frame's velodyne coordinates is `rel`, with
    /// a depth map (`cols` x `rows`, every `stride`-th pixel; 0 = nothing hit).
    pub fn new(
        cam: &Camera,
        rel: &Pose2,
        depth: Vec<f32>,
        cols: usize,
        rows: usize,
        stride: usize,
    ) -> Observer {
        let f = |p: [f64; 3]| cam.image_from_velo(rel.inverse_apply(p));
        let o = f([0.0; 3]);
        let mut m = [[0f32; 4]; 3];
        for (a, e) in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            .iter()
            .enumerate()
        {
            let c = f(*e);
            for r in 0..3 {
                m[r][a] = (c[r] - o[r]) as f32;
            }
        }
        for r in 0..3 {
            m[r][3] = o[r] as f32;
        }
        Observer {
            m,
            depth,
            cols,
            rows,
            stride: stride.max(1),
            max_u: cam.width as f32 - 0.5,
            max_v: cam.height as f32 - 0.5,
        }
    }

    /// Whether the point `p` (frame velodyne coordinates) is seen, with `tol` metres of
    /// tolerance behind the surface.
    #[inline]
    pub fn sees(&self, p: [f32; 3], tol: f32) -> Seen {
        let m = &self.m;
        let z = m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3];
        if z < 0.1 {
            return Seen::Outside;
        }
        let u = (m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3]) / z;
        let v = (m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3]) / z;
        if !(u >= -0.5 && v >= -0.5 && u < self.max_u && v < self.max_v) {
            return Seen::Outside;
        }
        let s = self.stride as f32;
        let (pu, pv) = (((u / s) + 0.5) as usize, ((v / s) + 0.5) as usize);
        if pu >= self.cols || pv >= self.rows {
            return Seen::Outside;
        }
        let i = pv * self.cols + pu;
        let d = self.depth[i];
        if d <= 0.0 {
            return Seen::Visible;
        }
        if z <= d + tol {
            Seen::Visible
        } else {
            Seen::Behind
        }
    }
}

/// The stride (in pixels) of the other observers' depth maps for voxels of `voxel` metres
/// up to `range` metres away: samples at most ~1.6 voxels apart there (they decide only
/// what the nearby cameras add; this frame's camera uses every pixel).
pub fn ray_stride(cam: &Camera, voxel: f32, range: f32) -> usize {
    ((f64::from(voxel) * 1.6 * cam.fx() / f64::from(range.max(1.0))).floor() as usize).clamp(1, 8)
}

const OWN: u8 = 1;
const ANY: u8 = 2;
const BEHIND: u8 = 4;

/// (invalid, occluded) over the label grid `g` with material codes `codes`;
/// `observers[0]` is this frame's camera.
///
/// A free voxel is observed when its centre is seen in front of the surface. An occupied
/// voxel is observed when its centre is (the surface voxel straight on) or when a face
/// neighbour is observed free space (its exposed face is what the camera sees: at grazing
/// angles the centre of a ground voxel hides behind its neighbours' top faces even though
/// its own top face is in view); observation then reaches [`FOLIAGE_DEPTH`] into
/// vegetation. Occluded: behind this camera's first surface and not observed by it.
pub fn masks(g: &Geom, codes: &[u8], observers: &[Observer]) -> (Vec<bool>, Vec<bool>) {
    let n = g.len();
    let tol = g.voxel * 0.25;
    let slab = (g.dims[1] * g.dims[2]).max(1);
    let mut flags = vec![0u8; n];
    flags.par_chunks_mut(slab).enumerate().for_each(|(x, out)| {
        let px = g.origin[0] + (x as f32 + 0.5) * g.voxel;
        for y in 0..g.dims[1] {
            let py = g.origin[1] + (y as f32 + 0.5) * g.voxel;
            for z in 0..g.dims[2] {
                let p = [px, py, g.origin[2] + (z as f32 + 0.5) * g.voxel];
                let own = observers.first().map_or(Seen::Outside, |o| o.sees(p, tol));
                let mut f = match own {
                    Seen::Visible => OWN | ANY,
                    Seen::Behind => BEHIND,
                    Seen::Outside => 0,
                };
                if f & ANY == 0
                    && observers
                        .iter()
                        .skip(1)
                        .any(|o| o.sees(p, tol) == Seen::Visible)
                {
                    f |= ANY;
                }
                out[y * g.dims[2] + z] = f;
            }
        }
    });
    let occupied = |i: usize| codes[i] != Material::Empty as u8;
    let neighbours = |i: usize, out: &mut [usize; 6]| -> usize {
        let [x, y, z] = [i / slab, (i / g.dims[2]) % g.dims[1], i % g.dims[2]];
        let mut k = 0;
        let mut push = |c: [usize; 3]| {
            out[k] = g.index(c);
            k += 1;
        };
        if x > 0 {
            push([x - 1, y, z]);
        }
        if x + 1 < g.dims[0] {
            push([x + 1, y, z]);
        }
        if y > 0 {
            push([x, y - 1, z]);
        }
        if y + 1 < g.dims[1] {
            push([x, y + 1, z]);
        }
        if z > 0 {
            push([x, y, z - 1]);
        }
        if z + 1 < g.dims[2] {
            push([x, y, z + 1]);
        }
        k
    };
    // Exposed faces: occupied voxels next to observed free space.
    let mut observed: Vec<u8> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut f = flags[i] & (OWN | ANY);
            if occupied(i) && f != OWN | ANY {
                let mut nb = [0usize; 6];
                let k = neighbours(i, &mut nb);
                for &j in &nb[..k] {
                    if !occupied(j) {
                        f |= flags[j] & (OWN | ANY);
                    }
                }
            }
            f
        })
        .collect();
    // Into foliage.
    let passes = ((FOLIAGE_DEPTH / g.voxel - 1e-3).ceil() as usize).saturating_sub(1);
    let veg = Material::Vegetation as u8;
    for _ in 0..passes {
        observed = (0..n)
            .into_par_iter()
            .map(|i| {
                let mut f = observed[i];
                if codes[i] == veg && f != OWN | ANY {
                    let mut nb = [0usize; 6];
                    let k = neighbours(i, &mut nb);
                    for &j in &nb[..k] {
                        if codes[j] == veg {
                            f |= observed[j];
                        }
                    }
                }
                f
            })
            .collect();
    }
    let invalid = observed.iter().map(|f| f & ANY == 0).collect();
    let occluded = flags
        .iter()
        .zip(&observed)
        .map(|(f, o)| f & BEHIND != 0 && o & OWN == 0)
        .collect();
    (invalid, occluded)
}

/// The voxels hit first by a simulated LiDAR at the velodyne origin.
pub fn lidar_scan(grid: &FrameGrid) -> Vec<bool> {
    let n = grid.geom.len();
    let azimuths = 1800usize;
    let hits: Vec<Vec<usize>> = (0..LIDAR_BEAMS)
        .into_par_iter()
        .map(|beam| {
            let el = (2.0 - 26.8 * beam as f32 / (LIDAR_BEAMS - 1) as f32).to_radians();
            (0..azimuths)
                .filter_map(|a| {
                    let az = (a as f32 * 360.0 / azimuths as f32).to_radians();
                    let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                    first_hit(
                        &grid.geom,
                        &grid.blocks,
                        [0.0, 0.0, 0.0],
                        d,
                        LIDAR_RANGE,
                        |i| grid.occupied(i),
                    )
                    .map(|s| s.index)
                })
                .collect()
        })
        .collect();
    let mut scan = vec![false; n];
    for i in hits.into_iter().flatten() {
        scan[i] = true;
    }
    scan
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raycast::Blocks;

    #[test]
    fn a_wall_hides_what_is_behind_it() {
        // 40 x 20 x 10 voxels of 0.2 m; a wall at x = 4.0-4.2 m across the whole grid. The
        // observers' depth maps are those of that wall: depth = 4.0 - camera x.
        let geom = Geom {
            dims: [40, 20, 10],
            origin: [0.0, -2.0, -1.0],
            voxel: 0.2,
        };
        let mut codes = vec![0u8; geom.len()];
        for y in 0..20 {
            for z in 0..10 {
                codes[geom.index([20, y, z])] = Material::Building as u8;
            }
        }
        let blocks = Blocks::build(&geom, |i| codes[i] != 0);
        let grid = FrameGrid {
            geom,
            codes,
            blocks,
        };
        let c = proood_formats::calib::Calib::kitti_odometry_00().scaled_to((1226, 370), (200, 60));
        let cam = Camera::new(&c.p[2], &c.tr, 200, 60).unwrap();
        let observers: Vec<Observer> = [0i64, -4, 2]
            .iter()
            .map(|&k| {
                let rel = Pose2 {
                    x: k as f64 * 0.1,
                    y: 0.0,
                    yaw: 0.0,
                };
                let cx = rel.apply(cam.centre_velo())[0] as f32;
                Observer::new(&cam, &rel, vec![4.0 - cx; 200 * 60], 200, 60, 1)
            })
            .collect();
        let (invalid, occluded) = masks(&geom, &grid.codes, &observers);
        let lidar = lidar_scan(&grid);
        let i = |x, y, z| geom.index([x, y, z]);
        // In front of the wall, in view: observed; the wall's face: observed and scanned.
        assert!(!invalid[i(10, 10, 5)] && !occluded[i(10, 10, 5)]);
        assert!(!invalid[i(20, 10, 5)] && !occluded[i(20, 10, 5)] && lidar[i(20, 10, 5)]);
        // Behind the wall: never observed, occluded, never scanned.
        for x in 21..40 {
            assert!(
                invalid[i(x, 10, 5)] && occluded[i(x, 10, 5)] && !lidar[i(x, 10, 5)],
                "x {x}"
            );
        }
        // Beside the camera, outside its view: unobserved but not occluded.
        assert!(invalid[i(1, 0, 5)] && !occluded[i(1, 0, 5)]);
        // A hedge instead of the wall: observation reaches 0.6 m (three voxels) into it.
        let mut leaves = grid.codes.clone();
        for x in 20..30 {
            for y in 0..20 {
                for z in 0..10 {
                    leaves[geom.index([x, y, z])] = Material::Vegetation as u8;
                }
            }
        }
        let leafy = Observer::new(
            &cam,
            &Pose2::IDENTITY,
            vec![4.0 - 0.27; 200 * 60],
            200,
            60,
            1,
        );
        let (inv2, _) = masks(&geom, &leaves, &[leafy]);
        let col: Vec<bool> = (18..28).map(|x| inv2[i(x, 10, 5)]).collect();
        assert_eq!(
            col,
            [
                false, false, false, false, false, true, true, true, true, true
            ]
        );
    }
}
