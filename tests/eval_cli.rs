//! `proood synth` + `proood eval` end to end: the metrics of a prediction folder agree with an
//! independent numpy / scipy / scikit-learn computation from the same files to 1e-6, shard
//! states merge to the same result, and bad inputs give named errors.

mod common;

use common::*;
use proood_formats::npy::write_npy;
use proood_formats::voxels::write_label;
use std::path::Path;

/// A small synthetic dataset with anomalies (sequence 07) and a sequence without (00).
fn dataset(dir: &Path) {
    run_ok(&[
        "synth",
        "--out",
        dir.to_str().unwrap(),
        "--sequences",
        "00,07",
        "--ood-sequences",
        "07",
        "--frames",
        "3",
        "--grid",
        "64,64,8",
        "--image",
        "160x48",
        "--seed",
        "3",
    ]);
}

/// Predictions derived from the GT with errors, and scores with ties: deterministic.
fn predictions(gt_dir: &Path, pred_dir: &Path) {
    let d = proood_formats::dataset::Dataset::from_file(&gt_dir.join("dataset.toml")).unwrap();
    let mut rng = 12345u64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    for seq in ["00", "07"] {
        for frame in 0..3u32 {
            let gt = proood_formats::npy::NpyFile::open(
                &gt_dir.join(format!("labels/{seq}/{frame:06}_1_1.npy")),
            )
            .unwrap()
            .to_labels_u8()
            .unwrap();
            let mut pred = Vec::with_capacity(gt.len());
            let mut score = Vec::with_capacity(gt.len());
            for &g in &gt {
                let r = next();
                let t = if g < 20 && r % 4 != 0 {
                    g
                } else {
                    (r % 20) as u8
                };
                pred.push(d.train_to_raw(t));
                // Coarse levels give many ties; OOD voxels score higher on average.
                let base = (r >> 8) % 16;
                let s = if g == 20 { base + 6 } else { base } as f32 / 4.0;
                score.push(s);
            }
            write_label(
                &pred_dir.join(format!("sequences/{seq}/predictions/{frame:06}.label")),
                &pred,
            )
            .unwrap();
            write_npy(
                &pred_dir.join(format!("sequences/{seq}/ood/{frame:06}.npy")),
                &d.grid.dims,
                &score,
            )
            .unwrap();
        }
    }
}

#[test]
fn eval_agrees_with_an_independent_computation() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = (tmp.path().join("gt"), tmp.path().join("pred"));
    dataset(&gt);
    predictions(&gt, &pred);
    let json = tmp.path().join("m.json");
    run_ok(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--pred",
        pred.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let ours: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let datasets = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets");
    let reference = run_reference(
        "eval_ref.py",
        &[&gt, &pred, &gt.join("dataset.toml"), &datasets],
    );
    assert_eq!(ours["frames"], 6);
    assert_eq!(reference["frames"], 6);
    for key in ["iou", "miou", "tail_miou"] {
        assert_close(key, &ours["ssc"][key], &reference["ssc"][key], 1e-6);
    }
    for (name, v) in reference["ssc"]["per_class"].as_object().unwrap() {
        assert_close(name, &ours["ssc"]["per_class"][name], v, 1e-6);
    }
    assert_close(
        "auroc",
        &ours["ood"]["auroc"],
        &reference["ood"]["auroc"],
        1e-6,
    );
    for proto in ["auprc_r_released", "auprc_r_standard"] {
        let r = reference["ood"][proto].as_object().unwrap();
        assert_eq!(r.len(), 3);
        for (name, v) in r {
            assert_close(
                &format!("{proto} {name}"),
                &ours["ood"][proto][name],
                v,
                1e-6,
            );
        }
    }
    assert!(
        ours["ood"]["positives"].as_u64().unwrap() > 0,
        "the OOD sequence has planted anomalies"
    );
}

#[test]
fn shard_states_merge_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = (tmp.path().join("gt"), tmp.path().join("pred"));
    dataset(&gt);
    predictions(&gt, &pred);
    let p = |n: &str| tmp.path().join(n).to_str().unwrap().to_owned();
    let (g, pr) = (gt.to_str().unwrap(), pred.to_str().unwrap());
    run_ok(&["eval", "--gt", g, "--pred", pr, "--json", &p("all.json")]);
    run_ok(&[
        "eval",
        "--gt",
        g,
        "--pred",
        pr,
        "--sequences",
        "00",
        "--save-state",
        &p("a.state"),
    ]);
    run_ok(&[
        "eval",
        "--gt",
        g,
        "--pred",
        pr,
        "--sequences",
        "07",
        "--save-state",
        &p("b.state"),
    ]);
    run_ok(&[
        "eval",
        "--merge",
        &p("a.state"),
        &p("b.state"),
        "--json",
        &p("merged.json"),
    ]);
    let all: serde_json::Value =
        serde_json::from_slice(&std::fs::read(p("all.json")).unwrap()).unwrap();
    let merged: serde_json::Value =
        serde_json::from_slice(&std::fs::read(p("merged.json")).unwrap()).unwrap();
    assert_eq!(
        all, merged,
        "merged shards must equal the single pass exactly"
    );
    let err = run_err(&["eval", "--merge", &p("a.state"), &p("a.state")]);
    assert!(
        err.contains("00/000000"),
        "a frame counted twice is named: {err}"
    );
}

#[test]
fn bad_predictions_give_named_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = (tmp.path().join("gt"), tmp.path().join("pred"));
    dataset(&gt);
    predictions(&gt, &pred);
    let (g, pr) = (gt.to_str().unwrap(), pred.to_str().unwrap());
    // A truncated prediction.
    let label = pred.join("sequences/07/predictions/000001.label");
    let bytes = std::fs::read(&label).unwrap();
    std::fs::write(&label, &bytes[..bytes.len() - 10]).unwrap();
    let err = run_err(&["eval", "--gt", g, "--pred", pr]);
    assert!(
        err.contains("000001.label") && err.contains("expected 65536 bytes"),
        "{err}"
    );
    std::fs::write(&label, &bytes).unwrap();
    // An OOD map of the wrong shape.
    write_npy(
        &pred.join("sequences/00/ood/000002.npy"),
        &[4, 4],
        &[0f32; 16],
    )
    .unwrap();
    let err = run_err(&["eval", "--gt", g, "--pred", pr]);
    assert!(
        err.contains("00/ood/000002.npy") && err.contains("[4, 4]"),
        "{err}"
    );
    // A prediction without ground truth.
    std::fs::remove_file(pred.join("sequences/00/ood/000002.npy")).unwrap();
    let err = run_err(&["eval", "--gt", g, "--pred", pr]);
    assert!(err.contains("5 of 6 frames have an OOD map"), "{err}");
}
