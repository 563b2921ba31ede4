//! The written dataset: every file of the SemanticKITTI layout with the right size, shape
//! and type; labels consistent across `.label`, `.invalid`, `_1_1` and `_1_2`; anomalies
//! only in OOD sequences, raw id 2 and OOD id 20; the summary counts what the files hold;
//! and an independent numpy reading of the same files agrees.

mod common;

use common::{layout, read_gt, run, run_python, small};
use proood_formats::calib::Calib;
use proood_formats::grid::downsample_1_2;
use proood_formats::image::read_png;
use proood_formats::npy::NpyFile;
use proood_formats::poses::read_poses;

const GRID: [usize; 3] = [64, 64, 8];
const IMAGE: (u32, u32) = (320, 96);
const FRAMES: usize = 3;

#[test]
fn the_dataset_is_complete_consistent_and_readable_by_numpy() {
    let dir = tempfile::tempdir().unwrap();
    let summary = run(&small(dir.path(), GRID, IMAGE, FRAMES, 3));
    let (d, l) = layout(dir.path());
    let n: usize = GRID.iter().product();
    let ood_id = d.ood.as_ref().map(|o| o.id).unwrap();
    assert_eq!(ood_id, 20);
    assert_eq!(
        d.raw_to_train(2),
        20,
        "the synthetic descriptor maps raw 2 to OOD"
    );

    for (si, seq) in ["00", "07"].iter().enumerate() {
        // calib.txt: KITTI sequence 00 scaled to 320x96; poses.txt: one pose per frame.
        let calib = Calib::read(&l.calib_path(seq)).unwrap();
        let expected = Calib::kitti_odometry_00().scaled_to((1226, 370), IMAGE);
        for i in 0..12 {
            assert!(
                (calib.p[2][i] - expected.p[2][i]).abs() < 1e-6
                    && (calib.tr[i] - expected.tr[i]).abs() < 1e-12
            );
        }
        let poses = read_poses(&l.poses_path(seq)).unwrap();
        assert_eq!(poses.len(), FRAMES);
        let forward = poses[FRAMES - 1][11];
        assert!(
            forward > 0.7 * (FRAMES - 1) as f64 && forward < 1.3 * (FRAMES - 1) as f64,
            "about 1 m a frame along camera z: {forward}"
        );

        let mut ood_voxels = 0u64;
        let mut counts = [0u64; 20];
        for t in 0..FRAMES as u32 {
            let img = read_png(&l.image_path(seq, t)).unwrap();
            assert_eq!((img.width, img.height), IMAGE);
            let depth = NpyFile::open(&l.depth_path(seq, t)).unwrap();
            assert_eq!(depth.shape(), &[96, 320]);
            let depth = depth.to_f32().unwrap();
            assert!(
                depth
                    .iter()
                    .all(|z| z.is_finite() && *z >= 0.0 && *z <= 80.0)
            );
            let zeros = depth.iter().filter(|z| **z == 0.0).count();
            assert!(
                zeros > 0 && zeros < depth.len() / 2,
                "sky and holes are 0: {zeros} of {}",
                depth.len()
            );

            let gt = read_gt(dir.path(), seq, t, GRID);
            assert_eq!(
                std::fs::metadata(l.voxels_path(seq, t, "invalid"))
                    .unwrap()
                    .len(),
                (n / 8) as u64
            );
            for (i, &raw) in gt.raw.iter().enumerate() {
                let train = d.raw_to_train(raw);
                assert!(
                    train != d.ignore_id,
                    "raw id {raw} at voxel {i} has no training id"
                );
                let expected = if gt.invalid[i] { 255 } else { train };
                assert_eq!(
                    gt.l11[i], expected,
                    "{seq}/{t}: voxel {i}: raw {raw}, invalid {}",
                    gt.invalid[i]
                );
                if raw == 2 {
                    assert!(gt.l11[i] == 20 || gt.l11[i] == 255);
                }
                if gt.l11[i] == 20 {
                    assert_eq!(raw, 2);
                    ood_voxels += 1;
                } else if gt.l11[i] < 20 {
                    counts[usize::from(gt.l11[i])] += 1;
                }
                // The LiDAR only hits occupied voxels.
                if gt.bin[i] {
                    assert_ne!(raw, 0, "{seq}/{t}: .bin voxel {i} is empty");
                }
            }
            assert_eq!(
                gt.l12,
                downsample_1_2(&gt.l11, GRID),
                "{seq}/{t}: _1_2 is the 1:2 downsampling of _1_1"
            );
            assert!(
                gt.bin.iter().any(|b| *b)
                    && gt.occluded.iter().any(|b| *b)
                    && gt.invalid.iter().any(|b| *b)
            );
            assert!(gt.invalid.iter().any(|b| !*b));
        }
        let s = &summary.sequences[si];
        assert_eq!(
            (s.name.as_str(), s.frames, s.gt_frames),
            (*seq, FRAMES, FRAMES)
        );
        assert_eq!(s.ood_voxels, ood_voxels, "summary OOD count of {seq}");
        assert_eq!(
            &s.class_voxels[1..],
            &counts[1..],
            "summary class counts of {seq}"
        );
        if *seq == "00" {
            assert_eq!(
                (ood_voxels, s.anomalies, s.ood),
                (0, 0, false),
                "no anomaly in the training sequence"
            );
        } else {
            assert!(
                ood_voxels > 0 && s.anomalies > 0 && s.ood,
                "anomalies in the OOD sequence: {ood_voxels} voxels, {}",
                s.anomalies
            );
        }
    }
    let text = summary.to_string();
    assert!(
        text.contains("07*") && text.contains("vegetation") && text.contains("OOD voxels"),
        "{text}"
    );

    // The same files through numpy, with the learning map and the 1:2 rule of
    // REFERENCE.md written out independently.
    let out = run_python(
        NUMPY_CHECK,
        &[dir.path().to_str().unwrap(), "64,64,8", &FRAMES.to_string()],
    );
    assert!(out.contains("numpy checks passed"), "{out}");
}

const NUMPY_CHECK: &str = r#"
import sys, numpy as np
root, dims, frames = sys.argv[1], tuple(int(x) for x in sys.argv[2].split(",")), int(sys.argv[3])
n = dims[0] * dims[1] * dims[2]
lm = {0:0, 1:0, 10:1, 11:2, 13:5, 15:3, 16:5, 18:4, 20:5, 30:6, 31:7, 32:8, 40:9, 44:10, 48:11, 49:12,
      50:13, 51:14, 52:0, 60:9, 70:15, 71:16, 72:17, 80:18, 81:19, 99:0, 252:1, 253:7, 254:6, 255:8,
      256:5, 257:5, 258:4, 259:5}
lut = np.full(65536, 254, np.uint8)
for r, t in lm.items():
    lut[r] = 255 if (t == 0 and r != 0) else t
lut[2] = 20
def down(l):
    X, Y, Z = l.shape
    b = l.reshape(X // 2, 2, Y // 2, 2, Z // 2, 2).transpose(0, 2, 4, 1, 3, 5).reshape(X // 2, Y // 2, Z // 2, 8)
    out = np.zeros(b.shape[:3], np.uint8)
    for idx in np.ndindex(*b.shape[:3]):
        v = b[idx]
        zero, ign = np.sum(v == 0), np.sum(v == 255)
        if zero + ign > 0.95 * 8:
            out[idx] = 0 if zero > ign else 255
        else:
            c = np.bincount(v[(v > 0) & (v < 255)], minlength=256)
            out[idx] = int(np.argmax(c))
    return out
ood_seen = {}
for seq in ["00", "07"]:
    ood_seen[seq] = 0
    for t in range(frames):
        f = "%06d" % t
        l11 = np.load(f"{root}/labels/{seq}/{f}_1_1.npy")
        l12 = np.load(f"{root}/labels/{seq}/{f}_1_2.npy")
        assert l11.dtype == np.uint8 and l11.shape == dims, (l11.dtype, l11.shape)
        assert l12.dtype == np.uint8 and l12.shape == tuple(d // 2 for d in dims)
        raw = np.fromfile(f"{root}/sequences/{seq}/voxels/{f}.label", dtype="<u2")
        inv = np.unpackbits(np.fromfile(f"{root}/sequences/{seq}/voxels/{f}.invalid", dtype=np.uint8))[:n]
        occ = np.unpackbits(np.fromfile(f"{root}/sequences/{seq}/voxels/{f}.occluded", dtype=np.uint8))[:n]
        b = np.unpackbits(np.fromfile(f"{root}/sequences/{seq}/voxels/{f}.bin", dtype=np.uint8))[:n]
        assert raw.size == n and lut[raw].max() != 254, "raw ids outside the learning map"
        train = lut[raw]
        train[inv == 1] = 255
        assert np.array_equal(train.reshape(dims), l11), f"{seq}/{f}: _1_1 != learning_map(.label) with invalid -> 255"
        assert np.array_equal(down(l11), l12), f"{seq}/{f}: _1_2 != 1:2 downsampling"
        assert np.all(raw[b == 1] != 0), ".bin hits empty voxels"
        d = np.load(f"{root}/depth/sequences/{seq}/{f}.npy")
        assert d.dtype == np.float32 and d.ndim == 2
        ood_seen[seq] += int(np.sum(l11 == 20))
assert ood_seen["00"] == 0 and ood_seen["07"] > 0, ood_seen
print("numpy checks passed", ood_seen)
"#;
