//! End-to-end tests of MCAP in and out with the real binary:
//! `proood mcap pack` of the fixture's sequence 07; `proood run` and `proood infer` from the
//! `.mcap` give byte-identical outputs to the runs from the folder; the run's recording
//! (`[outputs] mcap = true`, `--mcap FILE`) read back with the mcap crate has every channel,
//! schema, encoding and message count, its point clouds hold exactly the predicted occupied
//! voxels and their scores, its boxes the frame's candidates; `proood eval --gt` of the
//! `.mcap` equals that of the folder; `proood mcap info`; truncated
//! and corrupt files are errors naming the file (non-zero exit, no panic).

mod pipeline_support;

use std::collections::BTreeMap;
use std::path::Path;

use pipeline_support::*;
use proood_formats::dataset::Dataset;
use proood_mcap::channels;
use proood_mcap::foxglove::Decode;
use proood_mcap::foxglove::messages::{
    CameraCalibration, CompressedImage, PointCloud, SceneUpdate,
};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Messages of an MCAP file by topic: (log time, frame, bytes), and the channels' (schema,
/// schema encoding, message encoding).
type Topics = BTreeMap<String, Vec<(u64, u32, Vec<u8>)>>;
fn read_back(path: &Path) -> (BTreeMap<String, (String, String, String)>, Topics) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (mut chans, mut msgs) = (BTreeMap::new(), Topics::new());
    for m in proood_mcap::mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let sc = m.channel.schema.as_ref().unwrap();
        chans.insert(
            m.channel.topic.clone(),
            (
                sc.name.clone(),
                sc.encoding.clone(),
                m.channel.message_encoding.clone(),
            ),
        );
        msgs.entry(m.channel.topic.clone()).or_default().push((
            m.log_time,
            m.sequence,
            m.data.into_owned(),
        ));
    }
    (chans, msgs)
}

fn run_args<'a>(f: &'a Fixture, data: &'a str, out: &'a str, transport: &'a str) -> Vec<&'a str> {
    vec![
        "run",
        "--data",
        data,
        "--model",
        s(&f.model),
        "--sequences",
        "07",
        "--out",
        out,
        "--transport",
        transport,
        "--threads",
        "1",
    ]
}

#[test]
fn packed_input_equals_folder_input_and_the_recording_reads_back() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("mcap");
    let packed = dir.join("seq07.mcap");
    let out = proood_ok(&[
        "mcap",
        "pack",
        "--data",
        s(&f.data),
        "--sequence",
        "07",
        "--out",
        s(&packed),
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("07 (3 frames)"));
    let info =
        String::from_utf8_lossy(&proood_ok(&["mcap", "info", s(&packed)]).stdout).into_owned();
    for want in [
        "/kitti/07/image",
        "proood.Png",
        "/kitti/07/depth",
        "proood.Depth",
        "/kitti/07/labels_1_1",
        "dataset.toml",
        "proood.pack.07",
        "zstd",
    ] {
        assert!(info.contains(want), "{want} missing from:\n{info}");
    }

    // From the folder (threads) with a recording given by --mcap; from the .mcap (processes)
    // with [outputs] mcap = true in a pipeline.toml; the reference from the .mcap.
    let (from_dir, from_mcap, reference) = (dir.join("dir"), dir.join("packed"), dir.join("infer"));
    let single = dir.join("rec07.mcap");
    proood_ok(
        &[
            run_args(f, s(&f.data), s(&from_dir), "inproc"),
            vec!["--mcap", s(&single)],
        ]
        .concat(),
    );
    let toml = dir.join("pipeline.toml");
    std::fs::write(&toml, "# recording test\n[outputs]\nmcap = true\n").unwrap();
    proood_ok(
        &[
            vec!["run", s(&toml)],
            run_args(f, s(&packed), s(&from_mcap), "shm")[1..].to_vec(),
        ]
        .concat(),
    );
    proood_ok(&[
        "infer",
        "--data",
        s(&packed),
        "--model",
        s(&f.model),
        "--sequences",
        "07",
        "--out",
        s(&reference),
        "--threads",
        "1",
    ]);
    let expected = frame_outputs(&from_dir);
    assert!(
        expected
            .keys()
            .filter(|k| k.contains("predictions/"))
            .count()
            == 3,
        "{:?}",
        expected.keys()
    );
    assert_same_files(
        &expected,
        &frame_outputs(&from_mcap),
        "run from .mcap vs run from the folder",
    );
    let infer_files = frame_outputs(&reference);
    let maps: Vec<&String> = expected
        .keys()
        .filter(|k| k.contains("/predictions/") || k.contains("/ood/"))
        .collect();
    assert_eq!(maps.len(), 6, "3 predictions + 3 OOD maps");
    for k in maps {
        assert!(
            infer_files.get(k) == Some(&expected[k]),
            "infer from .mcap: {k} differs or is missing"
        );
    }
    assert_eq!(report_metrics(&from_mcap), report_metrics(&from_dir));
    // `proood eval` reads the ground truth from the .mcap as from the folder.
    let (eval_dir, eval_mcap) = (dir.join("eval-dir.json"), dir.join("eval-mcap.json"));
    proood_ok(&[
        "eval",
        "--gt",
        s(&f.data),
        "--pred",
        s(&reference),
        "--json",
        s(&eval_dir),
    ]);
    proood_ok(&[
        "eval",
        "--gt",
        s(&packed),
        "--pred",
        s(&reference),
        "--json",
        s(&eval_mcap),
    ]);
    let read = |p: &Path| {
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (by_dir, by_mcap) = (read(&eval_dir), read(&eval_mcap));
    assert!(
        by_dir["ssc"]["iou"].as_f64().is_some() && by_dir["ood"]["auroc"].as_f64().is_some(),
        "{by_dir}"
    );
    assert_eq!(by_mcap, by_dir, "eval --gt seq07.mcap vs --gt the folder");

    // Both recordings: every channel, schema, encoding; 3 messages each.
    let per_seq = from_mcap.join("mcap/07.mcap");
    let dataset = Dataset::from_file(&f.data.join("dataset.toml")).unwrap();
    let want: BTreeMap<String, (String, String, String)> = channels::ALL
        .iter()
        .map(|(t, sc, e)| {
            (
                t.to_string(),
                (
                    sc.to_string(),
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
    let mut decoded = Vec::new();
    for rec in [&single, &per_seq] {
        let (chans, msgs) = read_back(rec);
        assert_eq!(chans, want, "{}", rec.display());
        for (topic, m) in &msgs {
            assert_eq!(
                m.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(),
                vec![(0, 0), (100_000_000, 1), (200_000_000, 2)],
                "{topic}"
            );
        }
        decoded.push(msgs);
    }
    assert_eq!(
        decoded[0], decoded[1],
        "the recordings of the two runs hold the same messages"
    );
    // A second, independent reader: Foxglove's own `mcap` package for Python.
    let py = std::process::Command::new(std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".into()))
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/reference/mcap_read.py"))
        .arg(&single)
        .output()
        .expect("spawn the reference python (set PROOOD_PYTHON; scripts/env.sh installs the `mcap` package)");
    assert!(
        py.status.success(),
        "the Python mcap reader failed on {}: {}",
        single.display(),
        String::from_utf8_lossy(&py.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    for (topic, (schema, schema_encoding, encoding)) in &want {
        assert_eq!(
            seen["channels"][topic],
            serde_json::json!([schema, schema_encoding, encoding]),
            "Python reader: channel {topic}"
        );
        assert_eq!(
            seen["counts"][topic], 3,
            "Python reader: messages on {topic}"
        );
    }
    assert_eq!(
        seen["channels"].as_object().unwrap().len(),
        want.len(),
        "Python reader: channels {}",
        seen["channels"]
    );
    assert!(
        seen["attachments"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a == "pipeline.toml"),
        "Python reader: attachments {}",
        seen["attachments"]
    );
    assert!(
        !seen["metadata"].as_array().unwrap().is_empty(),
        "Python reader: no metadata"
    );
    let msgs = &decoded[0];
    for (i, frame) in ["000000", "000001", "000002"].iter().enumerate() {
        let raw = std::fs::read(from_dir.join(format!("sequences/07/predictions/{frame}.label")))
            .unwrap();
        let pred: Vec<u8> = raw
            .chunks_exact(2)
            .map(|c| dataset.raw_to_train(u16::from_le_bytes([c[0], c[1]])))
            .collect();
        let occupied: Vec<usize> = (0..pred.len()).filter(|&v| pred[v] != 0).collect();
        let occ = PointCloud::decode(&msgs[channels::OCCUPANCY][i].2[..]).unwrap();
        assert_eq!(
            occ.data.len(),
            occupied.len() * occ.point_stride as usize,
            "frame {frame}: one point per occupied voxel"
        );
        assert_eq!(
            occ.data.chunks_exact(17).map(|p| p[16]).collect::<Vec<_>>(),
            occupied.iter().map(|&v| pred[v]).collect::<Vec<_>>()
        );
        let scores = proood_formats::npy::read_npy::<f32>(
            &from_dir.join(format!("sequences/07/ood/{frame}.npy")),
            None,
        )
        .unwrap();
        let ood = PointCloud::decode(&msgs[channels::OOD][i].2[..]).unwrap();
        let back: Vec<f32> = ood
            .data
            .chunks_exact(16)
            .map(|p| f32::from_le_bytes(p[12..16].try_into().unwrap()))
            .collect();
        assert_eq!(
            back,
            occupied.iter().map(|&v| scores[v]).collect::<Vec<_>>(),
            "frame {frame}: scores"
        );
        let img = CompressedImage::decode(&msgs[channels::IMAGE][i].2[..]).unwrap();
        assert_eq!(
            &img.data[..],
            &std::fs::read(f.data.join(format!("sequences/07/image_2/{frame}.png"))).unwrap()[..],
            "PNG bytes unchanged"
        );
        let cal = CameraCalibration::decode(&msgs[channels::CALIBRATION][i].2[..]).unwrap();
        assert_eq!((cal.width, cal.height), (160, 48));
        let boxes = SceneUpdate::decode(&msgs[channels::CANDIDATES][i].2[..]).unwrap();
        let cand_path = from_dir.join(format!("sequences/07/candidates/{frame}.json"));
        if let Ok(text) = std::fs::read_to_string(&cand_path) {
            let c: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(
                boxes.entities.len(),
                c["candidates"].as_array().map_or(0, Vec::len),
                "frame {frame}: a box per candidate"
            );
        }
        let m: serde_json::Value = serde_json::from_slice(&msgs[channels::METRICS][i].2).unwrap();
        assert_eq!(m["occupied_voxels"], occupied.len());
        assert_eq!(m["candidates"], boxes.entities.len());
    }
    let info = proood_mcap::info(&per_seq).unwrap();
    assert_eq!(
        info.attachments
            .iter()
            .map(|a| a.0.as_str())
            .collect::<Vec<_>>(),
        ["pipeline.toml", "pipeline.resolved.json"]
    );
    let run = &info.metadata["proood.run"];
    assert_eq!(
        run["model_sha256"],
        proood_mcap::hash::sha256_file(&f.model).unwrap()
    );
    assert_eq!(run["tool_version"], env!("CARGO_PKG_VERSION"));
    // The score's settings that shaped the OOD maps (this run's defaults).
    assert_eq!(
        (
            &run["logit_cue"],
            &run["cue_norm"],
            &run["unseen"],
            &run["unseen_margin_m"]
        ),
        (
            &"voxel".into(),
            &"released".into(),
            &"keep".into(),
            &"1.2".into()
        )
    );
    // The --mcap run had no file argument: `proood run` used ./pipeline.toml when present.
    assert!(
        proood_mcap::info(&single)
            .unwrap()
            .attachments
            .iter()
            .any(|a| a.0 == "pipeline.resolved.json")
    );
    let text =
        String::from_utf8_lossy(&proood_ok(&["mcap", "info", s(&per_seq)]).stdout).into_owned();
    for (topic, schema, _) in channels::ALL {
        assert!(text.contains(topic) && text.contains(schema), "{text}");
    }
}

#[test]
fn damaged_mcap_files_are_clear_errors() {
    let f = fixture();
    let dir = scratch("mcap-damaged");
    let packed = dir.join("seq07.mcap");
    proood_ok(&[
        "mcap",
        "pack",
        "--data",
        s(&f.data),
        "--sequence",
        "07",
        "--out",
        s(&packed),
    ]);
    let bytes = std::fs::read(&packed).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    for args in [
        vec!["mcap", "info", s(&cut)],
        vec![
            "run",
            "--data",
            s(&cut),
            "--model",
            s(&f.model),
            "--sequences",
            "07",
            "--out",
            s(&dir.join("o")),
            "--transport",
            "inproc",
        ],
        vec![
            "infer",
            "--data",
            s(&cut),
            "--model",
            s(&f.model),
            "--sequences",
            "07",
            "--out",
            s(&dir.join("i")),
        ],
    ] {
        let out = proood(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(
            err.contains("cut.mcap") && !err.contains("panicked"),
            "{args:?}:\n{err}"
        );
    }
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"\x89MCAP0\r\n garbage").unwrap();
    let out = proood(&["mcap", "info", s(&junk)]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("junk.mcap"));
    let out = proood(&[
        "mcap",
        "pack",
        "--data",
        s(&f.data),
        "--sequence",
        "99",
        "--out",
        s(&dir.join("x.mcap")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("99") && !err.contains("panicked"),
        "{err}"
    );
    assert!(!dir.join("x.mcap").exists(), "no file left behind");
}
