//! The MCAP crate end to end on a tiny hand-made KITTI folder: packing and reading back
//! through the sequence reader gives the folder's values exactly (images, depth, both kinds
//! of ground truth, calibration, times); a recording read back with the mcap crate has every
//! channel with its schema, encoding and message count, and its protobuf messages decode to
//! the values that were recorded; damaged files give errors naming the file.

use std::collections::BTreeMap;
use std::path::Path;

use proood_formats::calib::Calib;
use proood_formats::dataset::Dataset;
use proood_formats::image::{RgbImage, write_png};
use proood_formats::layout::KittiLayout;
use proood_formats::npy::write_npy;
use proood_formats::sequence::SequenceReader;
use proood_formats::voxels::{write_bits, write_label};
use proood_mcap::foxglove::Decode;
use proood_mcap::foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransform, PointCloud, SceneUpdate,
};
use proood_mcap::{
    CandidateBox, FrameRecord, PackOptions, Recorder, RecordingInfo, channels, pack,
};

/// A 4x2x2 grid, 3 frames of 5x3 images (frames 0 and 1 with a right image, `image_3`);
/// frame 0 GT as `_1_1.npy`, frame 1 as `.label` + `.invalid`, frame 2 without GT; depth for
/// every frame; times.txt.
fn dataset() -> Dataset {
    let mut d = Dataset::builtin("synthetic").unwrap();
    d.grid.dims = [4, 2, 2];
    d
}

const DESCRIPTOR: &str = "extends = \"synthetic\"\nname = \"synthetic\"\n\n[grid]\ndims = [4, 2, 2]\nvoxel_size = 0.2\norigin = [0.0, -25.6, -2.0]\n";

fn make_folder(root: &Path, d: &Dataset) {
    let l = KittiLayout::new(root, d);
    std::fs::create_dir_all(l.sequence_dir("07")).unwrap();
    Calib::kitti_odometry_00()
        .write(&l.calib_path("07"))
        .unwrap();
    std::fs::write(
        l.sequence_dir("07").join("times.txt"),
        "0.0\n0.104\n0.2075\n",
    )
    .unwrap();
    std::fs::write(
        l.poses_path("07"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1 0 1 0 0 0 0 1 0\n1 0 0 2 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    for f in 0..3u32 {
        let mut img = RgbImage::new(5, 3);
        img.put(f, 1, [200, 10 * f as u8, 7]);
        write_png(&l.image_path("07", f), &img).unwrap();
        if f < 2 {
            img.put(f + 1, 1, [9, 90, 200]);
            write_png(&l.right_image_path("07", f), &img).unwrap();
        }
        let depth: Vec<f32> = (0..15).map(|i| i as f32 * 0.5 + f as f32).collect();
        write_npy(&l.depth_path("07", f), &[3, 5], &depth).unwrap();
    }
    let gt0: Vec<u8> = (0..16).map(|i| [0u8, 1, 2, 20, 255][i % 5]).collect();
    write_npy(&l.label_npy_path("07", 0, "1_1"), &[4, 2, 2], &gt0).unwrap();
    let raw: Vec<u16> = (0..16).map(|i| [0u16, 10, 40][i % 3]).collect();
    write_label(&l.voxels_path("07", 1, "label"), &raw).unwrap();
    let mut inv = vec![false; 16];
    inv[4] = true;
    write_bits(&l.voxels_path("07", 1, "invalid"), &inv).unwrap();
    std::fs::write(root.join("dataset.toml"), DESCRIPTOR).unwrap();
}

#[test]
fn packed_sequence_reads_like_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (root, file) = (dir.path().join("data"), dir.path().join("seq07.mcap"));
    let d = dataset();
    make_folder(&root, &d);
    let s = pack(&PackOptions {
        data: root.clone(),
        dataset: d.clone(),
        sequences: vec!["07".into()],
        frames: (None, None),
        out: file.clone(),
    })
    .unwrap();
    // calib + poses + times + 3 x (image + depth) + 2 right images + npy GT + label + invalid
    assert_eq!((s.messages, s.frames["07"]), (14, 3));
    let a = SequenceReader::open(&root, &d, "07").unwrap();
    let b = SequenceReader::open(&file, &d, "07").unwrap();
    assert!(b.layout().is_none() && b.packed().is_some());
    assert_eq!(a.frames(), b.frames());
    assert_eq!(a.calib(), b.calib());
    assert_eq!(b.times().unwrap(), Some(vec![0.0, 0.104, 0.2075]));
    for f in 0..3 {
        assert_eq!(a.image(f).unwrap(), b.image(f).unwrap());
        assert_eq!(
            a.image_png(f).unwrap(),
            b.image_png(f).unwrap(),
            "PNG bytes unchanged"
        );
        assert_eq!(a.depth(f, (5, 3)).unwrap(), b.depth(f, (5, 3)).unwrap());
        assert_eq!(a.gt_source(f), b.gt_source(f));
        assert_eq!(a.gt(f).unwrap(), b.gt(f).unwrap());
        assert!(b.has_depth(f));
        assert_eq!(a.has_image_right(f), b.has_image_right(f));
        if f < 2 {
            assert_eq!(a.image_right(f).unwrap(), b.image_right(f).unwrap());
            assert_ne!(b.image_right(f).unwrap(), b.image(f).unwrap());
        }
    }
    assert!(!b.has_image_right(2));
    let e = b.image_right(2).unwrap_err().to_string();
    assert!(
        e.contains("seq07.mcap#/kitti/07/image_3/000002") && e.contains("re-pack"),
        "{e}"
    );
    let e = a.image_right(2).unwrap_err().to_string();
    assert!(
        e.contains("image_3/000002.png") && e.contains("no right camera image"),
        "{e}"
    );
    assert!(
        b.gt(0).unwrap().is_some()
            && b.gt(1).unwrap().unwrap()[4] == 255
            && b.gt(2).unwrap().is_none()
    );
    // The attached descriptor.
    let packed_ds = Dataset::by_name_or_path(file.to_str().unwrap()).unwrap();
    assert_eq!(packed_ds.grid.dims, [4, 2, 2]);
    // Log times from times.txt; the frame table in the metadata.
    let p = b.packed().unwrap();
    assert_eq!(p.log_time("07", 2), Some(207_500_000));
    let info = proood_mcap::info(&file).unwrap();
    assert_eq!(info.profile, "proood.kitti");
    let depth = info
        .channels
        .iter()
        .find(|c| c.topic == "/kitti/07/depth")
        .unwrap();
    assert_eq!(
        (
            depth.schema.as_str(),
            depth.message_encoding.as_str(),
            depth.messages
        ),
        ("proood.Depth", "proood.file", 3)
    );
    let right = info
        .channels
        .iter()
        .find(|c| c.topic == "/kitti/07/image_3")
        .unwrap();
    assert_eq!((right.schema.as_str(), right.messages), ("proood.Png", 2));
    assert_eq!(
        info.attachments,
        vec![(
            "dataset.toml".to_owned(),
            "application/toml".to_owned(),
            DESCRIPTOR.len() as u64
        )]
    );
    // A sequence that is not in the file.
    let e = SequenceReader::open(&file, &d, "08")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("seq07.mcap") && e.contains("sequence 08 not found") && e.contains("07"),
        "{e}"
    );
}

#[test]
fn damaged_files_are_errors_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let (root, file) = (dir.path().join("data"), dir.path().join("seq07.mcap"));
    let d = dataset();
    make_folder(&root, &d);
    pack(&PackOptions {
        data: root,
        dataset: d.clone(),
        sequences: vec!["07".into()],
        frames: (None, None),
        out: file.clone(),
    })
    .unwrap();
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = SequenceReader::open(&cut, &d, "07")
        .unwrap_err()
        .to_string();
    assert!(e.contains("cut.mcap") && e.contains("truncated"), "{e}");
    let e = proood_mcap::info(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.mcap"), "{e}");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    assert!(
        SequenceReader::open(&junk, &d, "07")
            .unwrap_err()
            .to_string()
            .contains("junk.mcap")
    );
    // A damaged chunk: flip bytes in the middle of the data section. The index still reads;
    // the frame whose chunk is damaged is an error naming the file and the entry.
    let mut bad = bytes.clone();
    let mid = bytes.len() / 3;
    for b in &mut bad[mid..mid + 64] {
        *b ^= 0x5a;
    }
    let flipped = dir.path().join("flipped.mcap");
    std::fs::write(&flipped, &bad).unwrap();
    if let Ok(r) = SequenceReader::open(&flipped, &d, "07") {
        let errors: Vec<String> = (0..3)
            .flat_map(|f| [r.image(f).err(), r.depth(f, (5, 3)).err()])
            .flatten()
            .map(|e| e.to_string())
            .collect();
        assert!(!errors.is_empty(), "a damaged chunk went unnoticed");
        assert!(
            errors.iter().all(|e| e.contains("flipped.mcap")),
            "{errors:?}"
        );
    }
}

fn read_back(
    path: &Path,
) -> (
    BTreeMap<String, (String, String, String)>,
    BTreeMap<String, Vec<(u64, u32, Vec<u8>)>>,
) {
    let bytes = std::fs::read(path).unwrap();
    let mut channels = BTreeMap::new();
    let mut messages: BTreeMap<String, Vec<(u64, u32, Vec<u8>)>> = BTreeMap::new();
    for m in proood_mcap::mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let s = m.channel.schema.as_ref().unwrap();
        channels.insert(
            m.channel.topic.clone(),
            (
                s.name.clone(),
                s.encoding.clone(),
                m.channel.message_encoding.clone(),
            ),
        );
        messages.entry(m.channel.topic.clone()).or_default().push((
            m.log_time,
            m.sequence,
            m.data.into_owned(),
        ));
    }
    (channels, messages)
}

#[test]
fn recording_has_every_channel_and_decodes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out/mcap/07.mcap");
    let d = dataset();
    let mut calib = Calib::kitti_odometry_00();
    calib.p[2][3] = 44.0;
    let info = RecordingInfo {
        sequence: "07".into(),
        calib: calib.clone(),
        image_size: (5, 3),
        grid: d.grid.clone(),
        colors: (0..d.num_classes()).map(|c| d.class_rgb(c as u8)).collect(),
        times_s: Some(vec![0.0, 0.5]),
        attachments: vec![(
            "pipeline.toml".into(),
            "application/toml".into(),
            b"[run]\nout = \"x\"\n".to_vec(),
        )],
        metadata: BTreeMap::from([
            ("model_sha256".to_owned(), "ab".repeat(32)),
            ("tool_version".to_owned(), "0.1.0".to_owned()),
        ]),
    };
    let mut rec = Recorder::create(&path, info).unwrap();
    let png = proood_formats::image::encode_png(&RgbImage::new(5, 3)).unwrap();
    let mut pred = vec![0u8; 16];
    pred[3] = 1;
    pred[9] = 2;
    pred[15] = 1;
    let scores: Vec<f32> = (0..16).map(|i| i as f32 / 16.0).collect();
    let boxes = vec![CandidateBox {
        id: 4,
        min: [0.0, -1.0, 0.0],
        max: [0.4, 0.2, 0.6],
        label: "#4".into(),
        score: 0.9,
    }];
    // Frame 2's scores saw voxel 4 occupied too (the score's depth-conflict rule).
    let mut scored = pred.clone();
    scored[4] = 9;
    for frame in 0..3u32 {
        let n_boxes = if frame == 1 { 1 } else { 0 };
        let f = FrameRecord {
            frame,
            png: png.clone(),
            pred: pred.clone(),
            scored_pred: (frame == 2).then(|| scored.clone()),
            scores: scores.clone(),
            candidates: boxes[..n_boxes].to_vec(),
            metrics: serde_json::json!({"frame": frame}),
            gt: None,
        };
        rec.write_frame(&f).unwrap();
    }
    // A frame of the wrong grid is an error naming the file.
    let e = rec
        .write_frame(&FrameRecord {
            frame: 3,
            pred: vec![0; 5],
            scores: vec![0.0; 5],
            ..FrameRecord::default()
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("07.mcap") && e.contains("5 predictions"), "{e}");
    let short = FrameRecord {
        frame: 3,
        pred: pred.clone(),
        scored_pred: Some(vec![0; 5]),
        scores: scores.clone(),
        ..FrameRecord::default()
    };
    let e = rec.write_frame(&short).unwrap_err().to_string();
    assert!(e.contains("07.mcap") && e.contains("5 scored"), "{e}");
    assert!(
        !path.exists(),
        "written under a temporary name until finished"
    );
    rec.finish().unwrap();

    let (chans, msgs) = read_back(&path);
    let expected: BTreeMap<String, (String, String, String)> = channels::ALL
        .iter()
        .map(|(t, s, e)| {
            (
                t.to_string(),
                (
                    s.to_string(),
                    if *e == "json" {
                        "jsonschema".into()
                    } else {
                        "protobuf".into()
                    },
                    e.to_string(),
                ),
            )
        })
        .collect();
    assert_eq!(chans, expected);
    for (topic, m) in &msgs {
        assert_eq!(m.len(), 3, "{topic}");
        // Log time: times.txt for frames 0 and 1, frame x 0.1 s beyond it.
        assert_eq!(
            m.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(),
            vec![(0, 0), (500_000_000, 1), (200_000_000, 2)],
            "{topic}"
        );
    }
    let img = CompressedImage::decode(&msgs[channels::IMAGE][0].2[..]).unwrap();
    assert_eq!(
        (img.format.as_str(), &img.data[..], img.frame_id.as_str()),
        ("png", &png[..], "camera")
    );
    let cal = CameraCalibration::decode(&msgs[channels::CALIBRATION][0].2[..]).unwrap();
    assert_eq!(
        (cal.width, cal.height, cal.p[3], cal.k[0], cal.k[8]),
        (5, 3, 44.0, calib.p[2][0], 1.0)
    );
    let tf = FrameTransform::decode(&msgs[channels::TF][0].2[..]).unwrap();
    assert_eq!(
        (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
        ("velodyne", "camera")
    );
    let occ = PointCloud::decode(&msgs[channels::OCCUPANCY][0].2[..]).unwrap();
    assert_eq!(
        occ.data.len() / occ.point_stride as usize,
        3,
        "one point per occupied voxel"
    );
    assert_eq!(
        occ.fields
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>(),
        ["x", "y", "z", "red", "green", "blue", "alpha", "class"]
    );
    // Voxel 9 = (x 2, y 0, z 1): centre origin + 0.2 * (2.5, 0.5, 1.5), class 2 with its colour.
    let p = &occ.data[17..34];
    let f32_at = |o: usize| f32::from_le_bytes(p[o..o + 4].try_into().unwrap());
    let g = &d.grid;
    assert_eq!(
        (f32_at(0), f32_at(4), f32_at(8)),
        (
            g.origin[0] + g.voxel_size * 2.5,
            g.origin[1] + g.voxel_size * 0.5,
            g.origin[2] + g.voxel_size * 1.5
        )
    );
    let c = d.class_rgb(2);
    assert_eq!(&p[12..17], &[c[0], c[1], c[2], 255, 2]);
    let ood = PointCloud::decode(&msgs[channels::OOD][0].2[..]).unwrap();
    let scores_back: Vec<f32> = ood
        .data
        .chunks_exact(16)
        .map(|q| f32::from_le_bytes(q[12..16].try_into().unwrap()))
        .collect();
    assert_eq!(scores_back, vec![3.0 / 16.0, 9.0 / 16.0, 15.0 / 16.0]);
    // Frame 2: the OOD points are the voxels its scores saw occupied, the occupancy the network's.
    let ood2 = PointCloud::decode(&msgs[channels::OOD][2].2[..]).unwrap();
    let scores_back: Vec<f32> = ood2
        .data
        .chunks_exact(16)
        .map(|q| f32::from_le_bytes(q[12..16].try_into().unwrap()))
        .collect();
    assert_eq!(
        scores_back,
        vec![3.0 / 16.0, 4.0 / 16.0, 9.0 / 16.0, 15.0 / 16.0]
    );
    assert_eq!(
        PointCloud::decode(&msgs[channels::OCCUPANCY][2].2[..])
            .unwrap()
            .data
            .len(),
        3 * 17
    );
    let su = SceneUpdate::decode(&msgs[channels::CANDIDATES][1].2[..]).unwrap();
    assert_eq!(su.entities.len(), 1);
    let cube = &su.entities[0].cubes[0];
    let (pos, size) = (cube.pose.unwrap().position.unwrap(), cube.size.unwrap());
    assert!(
        (pos.x - 0.2).abs() < 1e-12 && (pos.y + 0.4).abs() < 1e-12 && (size.z - 0.6).abs() < 1e-12,
        "{pos:?} {size:?}"
    );
    assert_eq!(
        (
            su.entities[0].id.as_str(),
            su.entities[0].texts[0].text.as_str()
        ),
        ("candidate-4", "#4")
    );
    assert!(
        SceneUpdate::decode(&msgs[channels::CANDIDATES][0].2[..])
            .unwrap()
            .entities
            .is_empty()
    );
    let m: serde_json::Value = serde_json::from_slice(&msgs[channels::METRICS][2].2).unwrap();
    assert_eq!(m["frame"], 2);

    let info = proood_mcap::info(&path).unwrap();
    assert_eq!(info.messages, 21);
    assert_eq!(info.compression, vec!["zstd".to_owned()]);
    assert_eq!(info.metadata["proood.run"]["model_sha256"], "ab".repeat(32));
    assert_eq!(info.attachments[0].0, "pipeline.toml");
    let text = info.to_string();
    for (topic, schema, _) in channels::ALL {
        assert!(text.contains(topic) && text.contains(schema), "{text}");
    }
}

#[test]
fn frame_metrics_by_hand() {
    // 6 voxels: GT [0, 1, 1, 255, 20, 0], pred [0, 1, 0, 1, 1, 2]: tp 1 (voxel 1), fn 1
    // (voxel 2), fp 1 (voxel 5); voxel 3 ignored, voxel 4 a GT OOD voxel. IoU 1/3.
    let names: Vec<String> = ["empty", "car", "road"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let gt = [0u8, 1, 1, 255, 20, 0];
    let pred = [0u8, 1, 0, 1, 1, 2];
    let scores = [0.0f32, 0.5, 0.9, 0.25, 1.0, 0.25];
    let is_ood = |l: u8| (20..255).contains(&l);
    let m = proood_mcap::frame_metrics("07", 3, &names, &pred, &scores, 2, Some((&gt, &is_ood)));
    assert_eq!(m["occupied_voxels"], 4);
    assert_eq!(m["class_voxels"]["car"], 3);
    assert_eq!(m["class_voxels"]["road"], 1);
    assert_eq!(m["score_max"], 1.0);
    assert_eq!(m["score_mean_occupied"], (0.5 + 0.25 + 1.0 + 0.25) / 4.0);
    assert!((m["gt"]["completion_iou"].as_f64().unwrap() - 1.0 / 3.0).abs() < 1e-12);
    assert_eq!(m["gt"]["ood_voxels"], 1);
    assert_eq!(m["candidates"], 2);
}
