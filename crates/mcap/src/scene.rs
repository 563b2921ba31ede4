//! The Foxglove messages of a recording, built from proood's calibration and voxel grids.
//!
//! Frames: point clouds, boxes and labels are in the `velodyne` frame (the voxel grid's
//! frame); the image and its calibration are in `camera`, the rectified camera-0 frame that
//! `Tr` maps velodyne points into (camera 2's offset is the fourth column of P2, which
//! `CameraCalibration.P` carries). `/tf` gives the pose of `camera` in `velodyne`: the inverse
//! of Tr, rotation R^T and translation -R^T t.
//!
//! Occupied voxels are those whose predicted class is not 0 (training id 0 = empty, as in
//! every SSC benchmark). Point layouts (little-endian, packed):
//! - occupancy: x, y, z float32 (0, 4, 8), red, green, blue, alpha uint8 (12..15), class
//!   uint8 (16); stride 17;
//! - OOD: x, y, z float32, score float32 (12); stride 16; the same occupied voxels, so the
//!   score can be coloured in Foxglove's colour-map mode ("score" field).

use foxglove::bytes::Bytes;
use foxglove::messages::{
    CameraCalibration, Color, CompressedImage, CubePrimitive, FrameTransform, PackedElementField,
    PointCloud, Pose, Quaternion, SceneEntity, SceneEntityDeletion, SceneUpdate, TextPrimitive,
    Timestamp, Vector3, packed_element_field::NumericType, scene_entity_deletion,
};
use proood_formats::calib::Calib;
use proood_formats::grid::GridSpec;

/// The voxel grid's frame.
pub const FRAME_VELODYNE: &str = "velodyne";
/// The rectified camera frame of the image.
pub const FRAME_CAMERA: &str = "camera";
/// Bytes per point of the occupancy cloud.
pub const OCCUPANCY_STRIDE: u32 = 17;
/// Bytes per point of the OOD cloud.
pub const OOD_STRIDE: u32 = 16;

/// A box to draw for one OOD candidate (velodyne frame, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateBox {
    /// The candidate's id in its frame.
    pub id: u32,
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
    /// The label drawn above the box (e.g. "#3 max 0.91, 54 voxels").
    pub label: String,
    /// The candidate's maximum score (colours the box, 0..1).
    pub score: f64,
}

/// A log time in nanoseconds as a protobuf timestamp.
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// The camera image: the PNG file's bytes, unchanged.
pub fn compressed_image(png: Vec<u8>, ns: u64) -> CompressedImage {
    CompressedImage {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME_CAMERA.into(),
        data: Bytes::from(png),
        format: "png".into(),
    }
}

/// The calibration of camera 2: K = P2's left 3x3, P = P2, R = identity (rectified), no
/// distortion.
pub fn camera_calibration(
    calib: &Calib,
    (width, height): (u32, u32),
    ns: u64,
) -> CameraCalibration {
    let p = calib.p[2];
    CameraCalibration {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME_CAMERA.into(),
        width,
        height,
        distortion_model: String::new(),
        d: Vec::new(),
        k: vec![p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: p.to_vec(),
    }
}

/// The pose of `camera` in `velodyne`: the inverse of Tr (rotation R^T, translation -R^T t).
pub fn velodyne_to_camera(calib: &Calib, ns: u64) -> FrameTransform {
    let t = &calib.tr;
    let r = [[t[0], t[1], t[2]], [t[4], t[5], t[6]], [t[8], t[9], t[10]]];
    let tv = [t[3], t[7], t[11]];
    let rt = [
        [r[0][0], r[1][0], r[2][0]],
        [r[0][1], r[1][1], r[2][1]],
        [r[0][2], r[1][2], r[2][2]],
    ];
    let tr = [0, 1, 2].map(|i| -(rt[i][0] * tv[0] + rt[i][1] * tv[1] + rt[i][2] * tv[2]));
    FrameTransform {
        timestamp: Some(timestamp(ns)),
        parent_frame_id: FRAME_VELODYNE.into(),
        child_frame_id: FRAME_CAMERA.into(),
        translation: Some(Vector3 {
            x: tr[0],
            y: tr[1],
            z: tr[2],
        }),
        rotation: Some(quaternion(rt)),
    }
}

/// The unit quaternion of a rotation matrix (Shepperd's method: the largest of the four
/// squared components first, so no division by a small number).
pub fn quaternion(m: [[f64; 3]; 3]) -> Quaternion {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let (x, y, z, w) = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        (
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
            0.25 * s,
        )
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        (
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[2][1] - m[1][2]) / s,
        )
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        (
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
            (m[0][2] - m[2][0]) / s,
        )
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        (
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
            (m[1][0] - m[0][1]) / s,
        )
    };
    let n = (x * x + y * y + z * z + w * w).sqrt().max(1e-300);
    Quaternion {
        x: x / n,
        y: y / n,
        z: z / n,
        w: w / n,
    }
}

fn field(name: &str, offset: u32, t: NumericType) -> PackedElementField {
    PackedElementField {
        name: name.into(),
        offset,
        r#type: t as i32,
    }
}

fn cloud(ns: u64, stride: u32, fields: Vec<PackedElementField>, data: Vec<u8>) -> PointCloud {
    PointCloud {
        timestamp: Some(timestamp(ns)),
        frame_id: FRAME_VELODYNE.into(),
        pose: Some(Pose {
            position: Some(Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        point_stride: stride,
        fields,
        data: Bytes::from(data),
    }
}

/// Indices of the occupied voxels (predicted class not 0), in grid order.
pub fn occupied(pred: &[u8]) -> impl Iterator<Item = usize> + '_ {
    pred.iter()
        .enumerate()
        .filter(|(_, c)| **c != 0)
        .map(|(i, _)| i)
}

/// The occupied voxel centres with their class colour (`colors[class]`, opaque) and class id.
pub fn occupancy_cloud(grid: &GridSpec, pred: &[u8], colors: &[[u8; 3]], ns: u64) -> PointCloud {
    let mut data = Vec::with_capacity(occupied(pred).count() * OCCUPANCY_STRIDE as usize);
    for i in occupied(pred) {
        let [x, y, z] = grid.coords(i);
        for v in grid.centre(x, y, z) {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let c = pred[i];
        let rgb = colors
            .get(usize::from(c))
            .copied()
            .unwrap_or([255, 255, 255]);
        data.extend_from_slice(&[rgb[0], rgb[1], rgb[2], 255, c]);
    }
    let fields = vec![
        field("x", 0, NumericType::Float32),
        field("y", 4, NumericType::Float32),
        field("z", 8, NumericType::Float32),
        field("red", 12, NumericType::Uint8),
        field("green", 13, NumericType::Uint8),
        field("blue", 14, NumericType::Uint8),
        field("alpha", 15, NumericType::Uint8),
        field("class", 16, NumericType::Uint8),
    ];
    cloud(ns, OCCUPANCY_STRIDE, fields, data)
}

/// The occupied voxel centres with their OOD score.
pub fn ood_cloud(grid: &GridSpec, pred: &[u8], scores: &[f32], ns: u64) -> PointCloud {
    let mut data = Vec::with_capacity(occupied(pred).count() * OOD_STRIDE as usize);
    for i in occupied(pred) {
        let [x, y, z] = grid.coords(i);
        for v in grid.centre(x, y, z) {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&scores.get(i).copied().unwrap_or(0.0).to_le_bytes());
    }
    let fields = vec![
        field("x", 0, NumericType::Float32),
        field("y", 4, NumericType::Float32),
        field("z", 8, NumericType::Float32),
        field("score", 12, NumericType::Float32),
    ];
    cloud(ns, OOD_STRIDE, fields, data)
}

/// The frame's candidates: deletes the previous frame's entities, then one entity per
/// candidate (`candidate-<id>`) with its box (red, more opaque for a higher score) and a
/// billboard label above it.
pub fn candidates_update(boxes: &[CandidateBox], ns: u64) -> SceneUpdate {
    let deletions = vec![SceneEntityDeletion {
        timestamp: Some(timestamp(ns)),
        r#type: scene_entity_deletion::Type::All as i32,
        id: String::new(),
    }];
    let identity = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };
    let entities = boxes
        .iter()
        .map(|b| {
            let c = [0, 1, 2].map(|k| 0.5 * (b.min[k] + b.max[k]));
            let s = [0, 1, 2].map(|k| (b.max[k] - b.min[k]).max(0.0));
            let cube = CubePrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 {
                        x: c[0],
                        y: c[1],
                        z: c[2],
                    }),
                    orientation: Some(identity),
                }),
                size: Some(Vector3 {
                    x: s[0],
                    y: s[1],
                    z: s[2],
                }),
                color: Some(Color {
                    r: 1.0,
                    g: 0.2,
                    b: 0.1,
                    a: 0.25 + 0.5 * b.score.clamp(0.0, 1.0),
                }),
            };
            let text = TextPrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 {
                        x: c[0],
                        y: c[1],
                        z: b.max[2] + 0.3,
                    }),
                    orientation: Some(identity),
                }),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(Color {
                    r: 1.0,
                    g: 1.0,
                    b: 1.0,
                    a: 1.0,
                }),
                text: b.label.clone(),
            };
            SceneEntity {
                timestamp: Some(timestamp(ns)),
                frame_id: FRAME_VELODYNE.into(),
                id: format!("candidate-{}", b.id),
                cubes: vec![cube],
                texts: vec![text],
                ..SceneEntity::default()
            }
        })
        .collect();
    SceneUpdate {
        deletions,
        entities,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_of_known_rotations() {
        let q = quaternion([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!((q.x, q.y, q.z, q.w), (0.0, 0.0, 0.0, 1.0));
        // 90 degrees about z: (0, 0, sin 45, cos 45).
        let q = quaternion([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (q.z - h).abs() < 1e-12 && (q.w - h).abs() < 1e-12 && q.x.abs() < 1e-12,
            "{q:?}"
        );
        // 180 degrees about x (trace -1): (1, 0, 0, 0).
        let q = quaternion([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]);
        assert!(
            (q.x.abs() - 1.0).abs() < 1e-12 && q.w.abs() < 1e-12,
            "{q:?}"
        );
    }

    #[test]
    fn camera_pose_inverts_tr() {
        // Tr: the KITTI axis change (x_cam = -y_velo, y_cam = -z_velo, z_cam = x_velo) and
        // t = (0.1, -0.2, 0.3). The camera centre in velodyne coordinates is -R^T t.
        let mut c = Calib::kitti_odometry_00();
        c.tr = [
            0.0, -1.0, 0.0, 0.1, 0.0, 0.0, -1.0, -0.2, 1.0, 0.0, 0.0, 0.3,
        ];
        let f = velodyne_to_camera(&c, 5);
        let t = f.translation.unwrap();
        // R^T t = (0.3, -0.1, 0.2) -> -(R^T t) = (-0.3, 0.1, -0.2).
        assert!(
            (t.x + 0.3).abs() < 1e-12 && (t.y - 0.1).abs() < 1e-12 && (t.z + 0.2).abs() < 1e-12,
            "{t:?}"
        );
        assert_eq!(
            (f.parent_frame_id.as_str(), f.child_frame_id.as_str()),
            ("velodyne", "camera")
        );
    }

    #[test]
    fn clouds_hold_occupied_voxels() {
        let grid = GridSpec {
            dims: [2, 2, 2],
            voxel_size: 0.5,
            origin: [0.0, -1.0, -2.0],
        };
        let mut pred = vec![0u8; 8];
        pred[7] = 3; // voxel (1, 1, 1): centre (0.75, -0.25, -1.25)
        pred[1] = 1; // voxel (0, 0, 1)
        let scores: Vec<f32> = (0..8).map(|i| i as f32 / 10.0).collect();
        let colors = vec![[0, 0, 0], [10, 20, 30], [0, 0, 0], [1, 2, 3]];
        let occ = occupancy_cloud(&grid, &pred, &colors, 0);
        assert_eq!(occ.data.len(), 2 * 17);
        let p = &occ.data[17..34];
        let f = |o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
        assert_eq!((f(0), f(4), f(8)), (0.75, -0.25, -1.25));
        assert_eq!(&p[12..17], &[1, 2, 3, 255, 3]);
        let ood = ood_cloud(&grid, &pred, &scores, 0);
        assert_eq!(ood.data.len(), 2 * 16);
        assert_eq!(
            f32::from_le_bytes(ood.data[28..32].try_into().unwrap()),
            0.7
        );
        assert_eq!(
            f32::from_le_bytes(ood.data[12..16].try_into().unwrap()),
            0.1
        );
    }
}
