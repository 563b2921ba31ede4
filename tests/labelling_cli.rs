//! `proood candidates`, `proood calibrate` and `proood preview` end to end on a small
//! synthetic dataset (`proood synth`, 64x64x8 grid): candidate sizes against scipy's
//! 26-connected labelling, object-level recall, the calibrated threshold, the preview PNGs
//! and contact sheet decoded back, and bad inputs (a missing folder, a wrong grid) giving
//! errors that name the file, with a non-zero exit and no panic.

mod common;

use common::*;
use proood_formats::npy::write_npy;
use proood_formats::voxels::write_label;
use std::path::Path;

const SEQ: &str = "07";

fn dataset(dir: &Path) {
    run_ok(&[
        "synth",
        "--out",
        dir.to_str().unwrap(),
        "--sequences",
        SEQ,
        "--ood-sequences",
        SEQ,
        "--frames",
        "3",
        "--grid",
        "64,64,8",
        "--image",
        "160x48",
        "--seed",
        "5",
    ]);
}

/// Predictions = the GT classes (OOD voxels predicted as car); scores 1 on GT OOD voxels,
/// 0.25 on a planted 2x2x2 false-positive cube at the grid's far corner, 0 elsewhere.
fn predictions(gt_dir: &Path, pred_dir: &Path) {
    let d = proood_formats::dataset::Dataset::from_file(&gt_dir.join("dataset.toml")).unwrap();
    let g = d.grid;
    for frame in 0..3u32 {
        let gt = proood_formats::npy::NpyFile::open(
            &gt_dir.join(format!("labels/{SEQ}/{frame:06}_1_1.npy")),
        )
        .unwrap()
        .to_labels_u8()
        .unwrap();
        let pred: Vec<u16> = gt
            .iter()
            .map(|&t| {
                d.train_to_raw(if t < 20 {
                    t
                } else if t == 255 {
                    0
                } else {
                    1
                })
            })
            .collect();
        let mut score: Vec<f32> = gt
            .iter()
            .map(|&t| if (20..255).contains(&t) { 1.0 } else { 0.0 })
            .collect();
        for (x, y, z) in [
            (62, 62, 6),
            (62, 62, 7),
            (62, 63, 6),
            (62, 63, 7),
            (63, 62, 6),
            (63, 62, 7),
            (63, 63, 6),
            (63, 63, 7),
        ] {
            if !(20..255).contains(&gt[g.index(x, y, z)]) {
                score[g.index(x, y, z)] = 0.25;
            }
        }
        write_label(
            &pred_dir.join(format!("sequences/{SEQ}/predictions/{frame:06}.label")),
            &pred,
        )
        .unwrap();
        write_npy(
            &pred_dir.join(format!("sequences/{SEQ}/ood/{frame:06}.npy")),
            &g.dims,
            &score,
        )
        .unwrap();
    }
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

fn scipy_sizes(npy: &Path, threshold: &str, min: &str) -> Vec<u64> {
    let out = python()
        .arg(reference_script("labelling_ref.py"))
        .args([
            "components",
            npy.to_str().unwrap(),
            "64",
            "64",
            "8",
            threshold,
            min,
        ])
        .output()
        .expect("spawn the reference python (set PROOOD_PYTHON)");
    assert!(
        out.status.success(),
        "labelling_ref.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect()
}

#[test]
fn candidates_calibrate_and_preview_on_a_synthetic_run() {
    let dir = tempfile::tempdir().unwrap();
    let (data, pred) = (dir.path().join("data"), dir.path().join("pred"));
    dataset(&data);
    predictions(&data, &pred);
    let (d, p) = (data.to_str().unwrap(), pred.to_str().unwrap());

    // Low threshold: the anomalies and the false-positive cube.
    let out = run_ok(&[
        "candidates",
        "--data",
        d,
        "--pred",
        p,
        "--threshold",
        "0.1",
        "--min-voxels",
        "1",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("recall 1.000"), "{stdout}");
    let mut gt_objects_seen = 0;
    for frame in 0..3 {
        let file = json(&pred.join(format!("sequences/{SEQ}/candidates/{frame:06}.json")));
        assert_eq!(file["frame"], format!("{frame:06}"));
        assert_eq!(file["image_size"], serde_json::json!([160, 48]));
        let cands = file["candidates"].as_array().unwrap();
        let mut sizes: Vec<u64> = cands
            .iter()
            .map(|c| c["voxels"].as_u64().unwrap())
            .collect();
        sizes.sort_unstable_by(|a, b| b.cmp(a));
        let npy = pred.join(format!("sequences/{SEQ}/ood/{frame:06}.npy"));
        assert_eq!(sizes, scipy_sizes(&npy, "0.1", "1"), "frame {frame}");
        // Sorted by max score: the anomalies (1.0) before the false positive (0.25) at the
        // far corner.
        let last = cands.last().unwrap();
        assert_eq!(last["max_score"], 0.25);
        assert_eq!(last["box_voxels"]["max"], serde_json::json!([63, 63, 7]));
        for w in cands.windows(2) {
            assert!(w[0]["max_score"].as_f64() >= w[1]["max_score"].as_f64());
        }
        gt_objects_seen += cands.len() - 1;
    }
    assert!(gt_objects_seen > 0, "the synthetic frames have anomalies");
    assert!(
        stdout.contains("1.000 false positives per frame"),
        "one false positive per frame: {stdout}"
    );

    // Default threshold 0.7 drops the false positives; min size too large drops everything.
    let out = run_ok(&["candidates", "--data", d, "--pred", p]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("0.000 false positives per frame"));
    let file = json(&pred.join(format!("sequences/{SEQ}/candidates/000001.json")));
    assert_eq!(file["threshold"], 0.7);

    // Calibrate: recall 0.9 needs the 1.0 group only.
    let cal = dir.path().join("cal.json");
    let out = run_ok(&[
        "calibrate",
        "--gt",
        d,
        "--pred",
        p,
        "--target-recall",
        "0.9",
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("threshold"),
        "{out:?}"
    );
    let c = json(&cal);
    assert_eq!(c["operating_score"], 1.0);
    assert_eq!(c["precision"], 1.0);
    assert_eq!(c["recall"], 1.0);
    let t = c["threshold"].as_f64().unwrap();
    assert!(t < 1.0 && t > 0.9999, "{t}");
    // Precision 1.0 reached at the 1.0 group too; an unreachable target is an error.
    run_ok(&[
        "calibrate",
        "--gt",
        d,
        "--pred",
        p,
        "--target-precision",
        "1.0",
    ]);
    assert!(pred.join("calibration.json").is_file());
    let err = run_err(&[
        "calibrate",
        "--gt",
        d,
        "--pred",
        p,
        "--target-recall",
        "1.5",
    ]);
    assert!(err.contains("target recall must be in (0, 1]"), "{err}");

    // Previews and the contact sheet.
    run_ok(&["preview", "--data", d, "--pred", p]);
    let layout = proood_labelling::preview::PreviewLayout::new([64, 64, 8], (160, 48), true);
    for frame in 0..3 {
        let img =
            proood_formats::image::read_png(&pred.join(format!("previews/{SEQ}/{frame:06}.png")))
                .unwrap();
        assert_eq!((img.width, img.height), layout.size);
    }
    let sheet =
        proood_formats::image::read_png(&pred.join(format!("previews/{SEQ}/contact-sheet.png")))
            .unwrap();
    assert!(sheet.width > 0 && sheet.height > 0);
}

#[test]
fn bad_inputs_give_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (data, pred) = (dir.path().join("data"), dir.path().join("pred"));
    dataset(&data);
    predictions(&data, &pred);
    let (d, p) = (data.to_str().unwrap(), pred.to_str().unwrap());
    let missing = dir.path().join("nowhere");
    let err = run_err(&[
        "candidates",
        "--data",
        d,
        "--pred",
        missing.to_str().unwrap(),
    ]);
    assert!(err.contains("nowhere"), "{err}");
    let err = run_err(&["preview", "--data", missing.to_str().unwrap(), "--pred", p]);
    assert!(err.contains("nowhere"), "{err}");
    // An OOD map of another grid.
    let bad = pred.join(format!("sequences/{SEQ}/ood/000001.npy"));
    write_npy(&bad, &[32, 32, 8], &vec![0f32; 32 * 32 * 8]).unwrap();
    for cmd in ["candidates", "preview"] {
        let err = run_err(&[cmd, "--data", d, "--pred", p]);
        assert!(err.contains("000001.npy"), "{cmd}: {err}");
    }
    let err = run_err(&[
        "calibrate",
        "--gt",
        d,
        "--pred",
        p,
        "--target-recall",
        "0.5",
    ]);
    assert!(err.contains("000001.npy"), "{err}");
}
