//! The camera-2 image and its exact depth, by ray casting: one ray per pixel through P2's
//! intrinsics, from the optical centre into the world (velodyne frame, then the vehicle
//! pose), DDA traversal of the voxelised world window to the first occupied voxel; the hit
//! face's normal gives Lambertian shading (sky light + sun, with a shadow ray towards the
//! sun), the material gives colour and texture at the exact hit point; haze with distance;
//! rays leaving the window see the ground plane, a distant skyline or the sky. Then
//! vignetting and sensor noise. Rows are rendered in parallel; noise is hashed per pixel.

use crate::appearance::albedo;
use crate::camera::Camera;
use crate::material::{Cell, EMPTY, Material, code_of};
use crate::math::{Pose2, V3};
use crate::raycast::{Geom, first_hit};
use crate::rng::{gauss, key};
use crate::sky::Environment;
use crate::voxelize::WorldWindow;
use crate::world::StreetLayout;
use rayon::prelude::*;

/// Rays are followed at most this far (camera-z metres).
pub const MAX_RANGE: f32 = 400.0;
/// Shadow rays are followed this far towards the sun.
const SHADOW_RANGE: f32 = 30.0;
/// Standard deviation of the additive sensor noise (fraction of full scale).
const SENSOR_NOISE: f32 = 0.012;

/// A rendered frame.
#[derive(Debug, Clone)]
pub struct Render {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Exact camera-frame depth z of the first surface, metres; 0 where the ray sees sky
    /// or the skyline.
    pub depth: Vec<f32>,
    /// The material code first hit by each pixel's ray (0 = background).
    pub hit: Vec<u8>,
}

/// Renders the view of `cam` at vehicle pose `pose`.
pub fn render(
    window: &WorldWindow,
    layout: &StreetLayout,
    env: &Environment,
    cam: &Camera,
    pose: &Pose2,
    frame_key: u64,
) -> Render {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0f32; w * h];
    let mut hit = vec![0u8; w * h];
    let oc = pose.apply(cam.centre_velo());
    // Work relative to the camera centre so that f32 stays precise along long streets.
    let geom = window.geom(oc);
    let cx = (w as f32 - 1.0) / 2.0;
    let cy = (h as f32 - 1.0) / 2.0;
    let rmax2 = cx * cx + cy * cy;
    let (yaw_sin, yaw_cos) = pose.yaw.sin_cos();
    rgb.par_chunks_mut(w * 3)
        .zip(depth.par_chunks_mut(w))
        .zip(hit.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, ((row, drow), hrow))| {
            for u in 0..w {
                let dv = cam.ray_velo(u as f64, v as f64);
                let d = [
                    (yaw_cos * dv[0] - yaw_sin * dv[1]) as f32,
                    (yaw_sin * dv[0] + yaw_cos * dv[1]) as f32,
                    dv[2] as f32,
                ];
                let cells = &window.cells;
                let found = first_hit(&geom, &window.blocks, [0.0; 3], d, MAX_RANGE, |i| {
                    cells[i] != EMPTY
                });
                let (colour, z, code) = match found {
                    Some(s) => {
                        let c: Cell = cells[s.index];
                        let n = face_normal(s.axis, d);
                        let p_rel = V3::from_array(d) * s.t0;
                        let p_world = V3::new(
                            (oc[0] + f64::from(p_rel.x)) as f32,
                            (oc[1] + f64::from(p_rel.y)) as f32,
                            (oc[2] + f64::from(p_rel.z)) as f32,
                        );
                        let lit = shade(window, &geom, env, c, p_rel, p_world, n);
                        let dist = s.t0 * V3::from_array(d).len();
                        (env.haze(lit, dist), s.t0, code_of(c))
                    }
                    None => {
                        let o = V3::new(oc[0] as f32, oc[1] as f32, oc[2] as f32);
                        let (c, z) =
                            env.background(layout, o, V3::from_array(d), exit_distance(&geom, d));
                        (c, z.unwrap_or(0.0), 0)
                    }
                };
                drow[u] = z;
                hrow[u] = code;
                let (du, dv) = (u as f32 - cx, v as f32 - cy);
                let vignette = 1.0 - 0.22 * (du * du + dv * dv) / rmax2;
                let pix = key(&[frame_key, (v * w + u) as u64]);
                for ch in 0..3 {
                    let x = colour[ch] * env.exposure * vignette
                        + SENSOR_NOISE * gauss(pix.wrapping_add(ch as u64 * 0x9E37_79B9));
                    row[u * 3 + ch] = (x.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                }
            }
        });
    Render {
        width: w,
        height: h,
        rgb,
        depth,
        hit,
    }
}

/// The ray parameter where a ray from the origin leaves the box of `g`.
fn exit_distance(g: &Geom, d: [f32; 3]) -> f32 {
    let mut t = MAX_RANGE;
    for (a, &da) in d.iter().enumerate() {
        let hi = g.origin[a] + g.dims[a] as f32 * g.voxel;
        if da > 0.0 {
            t = t.min(hi / da);
        } else if da < 0.0 {
            t = t.min(g.origin[a] / da);
        }
    }
    t.max(0.0)
}

/// Depth-only rendering: the camera-z depth of the first surface for every `stride`-th
/// pixel (rows and columns), 0 where nothing is hit within the window. Returns (depth,
/// columns, rows).
pub fn render_depth(
    window: &WorldWindow,
    cam: &Camera,
    pose: &Pose2,
    stride: usize,
) -> (Vec<f32>, usize, usize) {
    let s = stride.max(1);
    let (w, h) = (
        (cam.width as usize).div_ceil(s),
        (cam.height as usize).div_ceil(s),
    );
    let oc = pose.apply(cam.centre_velo());
    let geom = window.geom(oc);
    let mut depth = vec![0f32; w * h];
    let (s_sin, s_cos) = pose.yaw.sin_cos();
    depth.par_chunks_mut(w).enumerate().for_each(|(v, drow)| {
        for (u, out) in drow.iter_mut().enumerate() {
            let dv = cam.ray_velo((u * s) as f64, (v * s) as f64);
            let d = [
                (s_cos * dv[0] - s_sin * dv[1]) as f32,
                (s_sin * dv[0] + s_cos * dv[1]) as f32,
                dv[2] as f32,
            ];
            if let Some(st) = first_hit(&geom, &window.blocks, [0.0; 3], d, MAX_RANGE, |i| {
                window.cells[i] != EMPTY
            }) {
                *out = st.t0;
            }
        }
    });
    (depth, w, h)
}

/// The outward normal of the face a ray with direction `d` entered through `axis`.
#[inline]
pub fn face_normal(axis: u8, d: [f32; 3]) -> V3 {
    match axis {
        0 => V3::new(-d[0].signum(), 0.0, 0.0),
        1 => V3::new(0.0, -d[1].signum(), 0.0),
        2 => V3::new(0.0, 0.0, -d[2].signum()),
        _ => (-V3::from_array(d)).normalized(),
    }
}

/// Lambertian shading of a surface point: sky light weighted by how much sky the face
/// sees, plus sunlight when the sun is above the face and not blocked.
fn shade(
    window: &WorldWindow,
    geom: &Geom,
    env: &Environment,
    c: Cell,
    p_rel: V3,
    p_world: V3,
    n: V3,
) -> [f32; 3] {
    let a = albedo(c, p_world, n);
    let ndl = n.dot(env.sun);
    let mut sun = 0.0;
    if ndl > 0.0 {
        let start = p_rel + n * 0.01;
        let s = env.sun;
        let blocked = first_hit(
            geom,
            &window.blocks,
            start.to_array(),
            s.to_array(),
            SHADOW_RANGE,
            |i| window.cells[i] != EMPTY,
        )
        .is_some();
        if !blocked {
            sun = ndl;
        }
    }
    let sky = 0.78 + 0.22 * n.z;
    if code_of(c) == Material::Anomaly as u8 {
        // Anomalies keep their saturated colours under any light.
        let k = 0.75 + 0.35 * sun;
        return [a[0] * k, a[1] * k, a[2] * k];
    }
    let mut out = [0.0; 3];
    for i in 0..3 {
        out[i] = a[i] * (env.ambient[i] * sky + env.sun_colour[i] * sun) * 1.25;
    }
    out
}
