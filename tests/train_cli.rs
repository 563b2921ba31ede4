//! `proood train` and `proood ablate` end to end on a small synthetic set (64x64x8 grid of
//! 0.8 m voxels, 3 frames a sequence): the checkpoint and its training record, every loss
//! term logged (the scene-class affinity terms included), config fields set by `--set` and
//! by a config file, bad keys and values refused by name, and the ablation's two tables with
//! the AuPRC_r radii the metrics really used at this grid.

mod common;

use common::{run_err, run_ok};
use proood_model::{Checkpoint, ImageFeatures, ModelConfig};
use std::path::Path;

fn synth(dir: &Path) -> String {
    let data = dir.join("data");
    run_ok(&[
        "synth",
        "--out",
        data.to_str().unwrap(),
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
    ]);
    data.to_str().unwrap().to_owned()
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn train_writes_a_checkpoint_and_a_record_of_every_loss_term() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = synth(dir);
    let out = dir.join("m.safetensors");
    let done = run_ok(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--val-sequences",
        "07",
        "--val-frames",
        "1",
        "--val-every",
        "3",
        "--steps",
        "6",
        "--seed",
        "1",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(out.is_file());
    // Without a terminal the progress bar is hidden; the validations are still told.
    let err = String::from_utf8_lossy(&done.stderr);
    for step in [3, 6] {
        assert!(
            err.contains(&format!("step {step}: validation IoU")),
            "no validation line for step {step}:\n{err}"
        );
    }
    let record = read_json(&dir.join("m.train.json"));
    assert_eq!(record["step"], 6, "{record}");
    let losses = record["losses"].as_array().expect("losses");
    assert!(!losses.is_empty());
    for l in losses {
        for term in ["ssc", "aux", "sem_scal", "geo_scal", "total"] {
            let v = l[term]
                .as_f64()
                .unwrap_or_else(|| panic!("{term} missing in {l}"));
            assert!(v.is_finite() && v > 0.0, "{term} = {v} in {l}");
        }
    }
    assert_eq!(
        record["validations"].as_array().map(Vec::len),
        Some(2),
        "{record}"
    );

    // Switched off, the terms are logged as 0 and the total is the rest. The checkpoint's
    // folder does not exist yet: training makes it.
    let off = dir.join("not-yet").join("off.safetensors");
    run_ok(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "2",
        "--threads",
        "1",
        "--set",
        "loss.sem_scal_weight=0",
        "--set",
        "loss.geo_scal_weight=0",
        "--set",
        "prototypes.min_quality=0.1",
        "--set",
        "lift.image_features=all",
        "--set",
        "backbone.head_depth_hits=true",
        "--out",
        off.to_str().unwrap(),
    ]);
    let record = read_json(&dir.join("not-yet").join("off.train.json"));
    for l in record["losses"].as_array().unwrap() {
        assert_eq!(l["sem_scal"].as_f64(), Some(0.0), "{l}");
        assert_eq!(l["geo_scal"].as_f64(), Some(0.0), "{l}");
    }
    // The gate's threshold and the proposal's features go into the checkpoint's config.
    let off_ckpt = Checkpoint::read(&off).unwrap();
    assert_eq!(off_ckpt.config().prototypes.min_quality, 0.1);
    assert_eq!(off_ckpt.config().lift.image_features, ImageFeatures::All);
    assert!(off_ckpt.config().backbone.head_depth_hits);
    let default_ckpt = Checkpoint::read(&out).unwrap();
    assert_eq!(
        default_ckpt.config().lift.image_features,
        ImageFeatures::Visible,
        "the presets' default"
    );
    assert_eq!(
        default_ckpt.config().backbone.head_depth_hits,
        ModelConfig::tiny().backbone.head_depth_hits,
        "the preset's"
    );

    // A config file gives the same network as its preset; --set names bad keys and values.
    let file = dir.join("tiny.toml");
    let printed = run_ok(&["model", "info", "--config", "tiny", "--toml"]);
    std::fs::write(&file, &printed.stdout).unwrap();
    let from_file = dir.join("from-file.safetensors");
    run_ok(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--threads",
        "1",
        "--config",
        file.to_str().unwrap(),
        "--out",
        from_file.to_str().unwrap(),
    ]);
    assert_eq!(
        Checkpoint::read(&from_file).unwrap().config().feat_channels,
        ModelConfig::tiny().feat_channels
    );
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--set",
        "loss.sem_scal_weight=-1",
        "--out",
        off.to_str().unwrap(),
    ]);
    assert!(
        err.contains("loss.sem_scal_weight") && err.contains(">= 0"),
        "{err}"
    );
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--set",
        "prototypes.min_quality=-0.5",
        "--out",
        off.to_str().unwrap(),
    ]);
    assert!(
        err.contains("prototypes.min_quality") && err.contains(">= 0"),
        "{err}"
    );
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--set",
        "lift.image_features=seeds",
        "--out",
        off.to_str().unwrap(),
    ]);
    assert!(
        err.contains("lift.image_features") && err.contains("seeds") && err.contains("visible"),
        "{err}"
    );
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--set",
        "backbone.head_dense_hits=5",
        "--out",
        off.to_str().unwrap(),
    ]);
    assert!(
        err.contains("no field `head_dense_hits` in `backbone`") && err.contains("head_depth_hits"),
        "{err}"
    );
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--set",
        "backbone",
        "--out",
        off.to_str().unwrap(),
    ]);
    assert!(err.contains("KEY=VALUE"), "{err}");
}

#[test]
fn erase_augmentation_changes_the_training_and_is_kept_on_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = synth(dir);
    let train = |name: &str, augment: &str, steps: &str| {
        let out = dir.join(format!("{name}.safetensors"));
        run_ok(&[
            "train",
            "--data",
            &data,
            "--sequences",
            "00",
            "--steps",
            steps,
            "--seed",
            "4",
            "--threads",
            "1",
            "--augment",
            augment,
            "--checkpoint-every",
            "0",
            "--out",
            out.to_str().unwrap(),
        ]);
        read_json(&dir.join(format!("{name}.train.json")))
    };
    let plain = train("plain", "none", "3");
    let erased = train("erased", "erase", "3");
    assert_eq!(plain["augment"], "none", "{plain}");
    assert_eq!(erased["augment"], "erase", "{erased}");
    // Same seed and frames; only the images differ, so the losses do (the first step's
    // image may be left alone: compare all steps).
    let totals = |r: &serde_json::Value| {
        r["losses"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["total"].as_f64().unwrap())
            .collect::<Vec<_>>()
    };
    assert_ne!(
        totals(&plain),
        totals(&erased),
        "erasing changed no step's loss"
    );
    // And it is deterministic for the seed.
    assert_eq!(
        totals(&train("erased-again", "erase", "3")),
        totals(&erased)
    );

    let ckpt = dir.join("erased.safetensors");
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "4",
        "--threads",
        "1",
        "--augment",
        "none",
        "--resume",
        ckpt.to_str().unwrap(),
        "--out",
        ckpt.to_str().unwrap(),
    ]);
    assert!(
        err.contains("--augment erase") && err.contains("resume with the same"),
        "{err}"
    );
    let err = run_err(&[
        "train",
        "--data",
        &data,
        "--sequences",
        "00",
        "--steps",
        "1",
        "--augment",
        "cutout",
    ]);
    assert!(
        err.contains("--augment \"cutout\"") && err.contains("none, erase, photometric"),
        "{err}"
    );
}

/// A small ablation: 2 steps a row on sequence 00, tested on 07, into `out_dir`.
fn ablate_args<'a>(data: &'a str, out_dir: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "ablate",
        "--data",
        data,
        "--sequences",
        "00",
        "--test-sequences",
        "07",
        "--steps",
        "2",
        "--threads",
        "1",
        "--out-dir",
        out_dir,
    ];
    args.extend_from_slice(extra);
    args
}

#[test]
fn ablate_prints_both_tables_with_the_radii_used() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = synth(dir);
    let out_dir = dir.join("ablation");
    let args = ablate_args(&data, out_dir.to_str().unwrap(), &[]);
    let first = run_ok(&args);
    let md = String::from_utf8_lossy(&first.stdout).into_owned();
    for row in [
        "| baseline |",
        "| +PBCL |",
        "| +PBCL +PGSI |",
        "| +PBCL +PGSI +PGTM (ProOOD) |",
    ] {
        assert!(md.contains(row), "missing {row}:\n{md}");
    }
    for score in [
        "| MSP (Postpro) |",
        "| Energy |",
        "| Entropy |",
        "| ASS (OccOoD) |",
        "| EchoOOD |",
        "| EchoOOD, paper's logit cue (class-mean) |",
        "| EchoOOD, paper's form (class-mean cue, scene normalisation) |",
        "| EchoOOD's global prototype cue alone |",
        "| EchoOOD's local prototype cue alone |",
        "| EchoOOD's local logit cue alone |",
    ] {
        assert_eq!(
            md.matches(score).count(),
            2,
            "{score} once per protocol:\n{md}"
        );
    }
    assert!(
        md.starts_with("Ablations: 2 training steps per row, 3 test frames, seed 0.\n"),
        "{md}"
    );
    assert!(
        !md.contains("## Seed") && !md.contains("Over the"),
        "one seed, no per-seed sections:\n{md}"
    );
    // At 0.8 m voxels 0.8 / 1.0 / 1.2 m round to 1, 1, 2 voxels; the metrics keep the radii
    // distinct (1, 2, 3 voxels) and name them by the radius used.
    let json = read_json(&out_dir.join("ablation.json"));
    let full = &json["rows"][3]["ood"][0][1]["auprc_r_standard"];
    let names: Vec<&String> = full
        .as_object()
        .unwrap_or_else(|| panic!("auprc_r_standard: {full}"))
        .keys()
        .collect();
    assert_eq!(names, ["0.8", "1.6", "2.4"], "{json}");
    assert!(
        md.contains("| score | AuPRC_r 0.8 m | AuPRC_r 1.6 m | AuPRC_r 2.4 m | AuROC |"),
        "{md}"
    );
    let written = std::fs::read_to_string(out_dir.join("ablation.md")).unwrap();
    assert!(
        md.starts_with(&written),
        "ablation.md is the printed tables:\n{written}"
    );

    // A second run reuses every complete row instead of training again.
    let second = run_ok(&args);
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(err.matches("reusing").count(), 4, "{err}");
    // Another seed in the same folder trains every row again, from the start.
    let third = run_ok(&ablate_args(
        &data,
        out_dir.to_str().unwrap(),
        &["--seed", "4"],
    ));
    let err = String::from_utf8_lossy(&third.stderr);
    assert_eq!(
        (
            err.matches("reusing").count(),
            err.matches("training 2 steps").count()
        ),
        (0, 4),
        "{err}"
    );
    let rec = read_json(&out_dir.join("baseline.train.json"));
    assert_eq!(
        (rec["seed"].as_u64(), rec["step"].as_u64()),
        (Some(4), Some(2)),
        "{rec}"
    );
}

#[test]
fn ablate_over_several_seeds_prints_each_seed_and_the_spread() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = synth(dir);
    let out_dir = dir.join("ablation");
    let args = ablate_args(&data, out_dir.to_str().unwrap(), &["--seeds", "3,5"]);
    let md = String::from_utf8_lossy(&run_ok(&args).stdout).into_owned();
    assert!(
        md.starts_with("Ablations: 2 training steps per row, 3 test frames, seeds 3, 5.\n"),
        "{md}"
    );
    for seed in [3u64, 5] {
        assert_eq!(md.matches(&format!("## Seed {seed}\n")).count(), 1, "{md}");
        let rec = read_json(&out_dir.join(format!("seed-{seed}/pbcl-pgsi-pgtm-proood.train.json")));
        assert_eq!(rec["seed"], seed, "{rec}");
    }
    // The two seeds' checkpoints differ (the seed reached the training).
    let a = std::fs::read(out_dir.join("seed-3/baseline.safetensors")).unwrap();
    let b = std::fs::read(out_dir.join("seed-5/baseline.safetensors")).unwrap();
    assert_ne!(a, b, "seeds 3 and 5 trained the same weights");
    let over = &md[md
        .find("## Over the 2 seeds: mean (min-max)")
        .unwrap_or_else(|| panic!("no summary:\n{md}"))..];
    for row in [
        "| baseline |",
        "| +PBCL +PGSI +PGTM (ProOOD) |",
        "| EchoOOD |",
        "| MSP (Postpro) |",
    ] {
        assert!(over.contains(row), "summary lacks {row}:\n{over}");
    }
    // Each seed has a best score at the smallest radius, so the win counts add up to at least 2.
    let wins: usize = over
        .lines()
        .filter_map(|l| l.strip_suffix(" of 2 seeds |"))
        .map(|l| {
            l.rsplit("| ")
                .next()
                .unwrap()
                .trim()
                .parse::<usize>()
                .unwrap()
        })
        .sum();
    assert!(wins >= 2, "win counts add up to {wins}:\n{over}");
    // The summary's mean lies within its range, and the range is the two seeds' values.
    let json = read_json(&out_dir.join("ablation.json"));
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 8, "{json}");
    let miou: Vec<f64> = [0, 4]
        .iter()
        .map(|&i| rows[i]["ssc"]["miou"].as_f64().unwrap())
        .collect();
    let (lo, hi) = (100.0 * miou[0].min(miou[1]), 100.0 * miou[0].max(miou[1]));
    let line = over
        .lines()
        .find(|l| l.starts_with("| baseline | "))
        .unwrap();
    let cell = line.split(" | ").nth(2).unwrap();
    assert_eq!(
        cell,
        format!(
            "{:.2} ({lo:.2}-{hi:.2})",
            100.0 * ((miou[0] + miou[1]) / 2.0)
        ),
        "{line}"
    );

    for (bad, says) in [
        ("0,0", "seed 0 is listed twice"),
        ("0,x", "\"x\" is not a seed"),
        (",", "--seeds is empty"),
    ] {
        let mut a = args.clone();
        let i = a.iter().position(|v| *v == "3,5").unwrap();
        a[i] = bad;
        let err = run_err(&a);
        assert!(err.contains(says), "--seeds {bad}: {err}");
    }
}
