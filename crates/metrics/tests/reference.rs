//! Reference tests: our accumulators against the independent numpy / scipy / scikit-learn
//! implementation in `scripts/reference/metrics_ref.py` (run through `$PROOOD_PYTHON`, else
//! `python3`; a missing interpreter or package fails the test), plus exactness of spilling,
//! sharding, saving and merging, and the errors on bad input.

mod common;

use common::*;
use proood_metrics::{
    EceAccumulator, EceConfig, EceFrame, EceInput, FrameInput, MetricsError, OodAccumulator,
    OodConfig, RunAccumulator, RunConfig, SpillConfig, SscConfig, render_markdown, state_file,
};

const TOL: f64 = 1e-6;

fn kitti(radii: Vec<u32>, ece: bool) -> RunConfig {
    RunConfig {
        ssc: dataset_ssc("semantic-kitti"),
        ood: OodConfig {
            radii,
            ..OodConfig::default()
        },
        ece,
    }
}

fn tiny_spill(dir: &std::path::Path) -> SpillConfig {
    SpillConfig {
        memory_budget_bytes: 1,
        dir: Some(dir.to_path_buf()),
        fan_in: 2,
        zstd_level: 1,
    }
}

fn reference_cases() -> Vec<Case> {
    let mut cases = vec![
        random_case(
            "random_13x11x9",
            1,
            [13, 11, 9],
            kitti(vec![1, 2, 3], true),
            3,
            &FrameSpec::default(),
        ),
        random_case(
            "odd_7x5x3",
            2,
            [7, 5, 3],
            kitti(vec![0, 1, 2], true),
            4,
            &FrameSpec {
                blobs: 1,
                ..FrameSpec::default()
            },
        ),
        random_case(
            "ties_few_levels",
            3,
            [10, 8, 6],
            kitti(vec![1, 2], true),
            4,
            &FrameSpec {
                score_levels: 4,
                ..FrameSpec::default()
            },
        ),
        random_case(
            "border_seeds",
            4,
            [9, 7, 5],
            kitti(vec![1, 2, 4], false),
            3,
            &FrameSpec {
                blobs: 4,
                border_blobs: true,
                ..FrameSpec::default()
            },
        ),
        random_case(
            "ignore_heavy",
            5,
            [12, 10, 6],
            kitti(vec![2, 3], false),
            3,
            &FrameSpec {
                ignore_permille: 500,
                blobs: 3,
                ..FrameSpec::default()
            },
        ),
        random_case(
            "empty_classes",
            6,
            [8, 6, 5],
            kitti(vec![1], true),
            2,
            &FrameSpec {
                used_classes: 3,
                ..FrameSpec::default()
            },
        ),
        random_case(
            "default_radii",
            7,
            [20, 18, 12],
            kitti(vec![4, 5, 6], true),
            2,
            &FrameSpec::default(),
        ),
        random_case(
            "kitti360",
            8,
            [11, 7, 5],
            RunConfig {
                ssc: dataset_ssc("kitti-360"),
                ood: OodConfig {
                    radii: vec![1, 2],
                    ..OodConfig::default()
                },
                ece: true,
            },
            2,
            &FrameSpec {
                used_classes: 18,
                ..FrameSpec::default()
            },
        ),
        random_case(
            "no_ood_at_all",
            9,
            [8, 8, 4],
            kitti(vec![1, 2], true),
            2,
            &FrameSpec {
                blobs: 0,
                other_ood_permille: 0,
                ..FrameSpec::default()
            },
        ),
    ];

    // All scores equal (one tie group for every curve).
    let mut all_equal = random_case(
        "all_equal",
        10,
        [9, 7, 5],
        kitti(vec![1, 3], false),
        2,
        &FrameSpec::default(),
    );
    for f in &mut all_equal.frames {
        f.scores.iter_mut().for_each(|s| *s = 0.25);
    }
    cases.push(all_equal);

    // Frames without any OOD voxel pooled with one that has some.
    let mut rng = Rng(11);
    let none = FrameSpec {
        blobs: 0,
        other_ood_permille: 0,
        ..FrameSpec::default()
    };
    let mut frames: Vec<Frame> = (0..3)
        .map(|_| random_frame(&mut rng, [11, 9, 7], 20, true, &none))
        .collect();
    frames.push(random_frame(
        &mut rng,
        [11, 9, 7],
        20,
        true,
        &FrameSpec::default(),
    ));
    cases.push(Case {
        name: "no_ood_in_most_frames".into(),
        dims: [11, 9, 7],
        config: kitti(vec![1, 2], true),
        frames,
    });

    // -0.0 and 0.0 must be one score: scores drawn from {-0.0, 0.0, 0.5}.
    let mut neg_zero = random_case(
        "neg_zero",
        12,
        [7, 6, 5],
        kitti(vec![1], false),
        2,
        &FrameSpec::default(),
    );
    let mut rng = Rng(13);
    for f in &mut neg_zero.frames {
        for s in &mut f.scores {
            *s = [-0.0f32, 0.0, 0.5][rng.below(3) as usize];
        }
    }
    cases.push(neg_zero);

    // Hand-made: GT 255 inside the dilation, GT 21 negative for AuPRC but positive for AuROC
    // (the same case is worked by hand in the unit tests of `ood`).
    cases.push(Case {
        name: "hand_1d".into(),
        dims: [1, 1, 6],
        config: kitti(vec![1], false),
        frames: vec![Frame {
            gt: vec![255, 20, 21, 0, 0, 255],
            pred: vec![0; 6],
            scores: vec![0.3, 0.8, 0.9, 0.3, 0.85, 0.95],
            probs: None,
        }],
    });
    cases
}

#[test]
fn reference_cases_match() {
    let dir = tempfile::tempdir().unwrap();
    let cases = reference_cases();
    write_cases(dir.path(), &cases);
    let reference = run_reference(dir.path());
    for case in &cases {
        let ours = compute(case, SpillConfig::default());
        assert_matches(&case.name, &ours, &reference[&case.name], TOL);
    }
    // The hand case, as worked in `ood`'s unit tests: AuROC 3/4, standard 11/30, released 4/15.
    let hand = &reference["hand_1d"]["ood"];
    assert!((hand["auroc"].as_f64().unwrap() - 0.75).abs() < 1e-12);
    assert!((hand["auprc_r_standard"]["0.2"].as_f64().unwrap() - 11.0 / 30.0).abs() < 1e-12);
    assert!((hand["auprc_r_released"]["0.2"].as_f64().unwrap() - 4.0 / 15.0).abs() < 1e-12);
    // Sanity of the no-OOD case: undefined OOD figures are null on both sides.
    assert!(reference["no_ood_at_all"]["ood"]["auroc"].is_null());
    // ECE: with GT OOD voxels (GT 20 blobs and 21..=254) the released protocol, which keeps
    // them, differs from ours in every variant; without any, sem and tail agree (same voxels,
    // no confidence outside (0, 1]) while geo still differs (P(occupied) binned as is).
    for name in ["random_13x11x9", "odd_7x5x3", "default_radii", "kitti360"] {
        let r = &reference[name];
        assert!(r["ood"]["positives"].as_u64().unwrap() > 0, "{name}");
        for variant in ["sem", "tail", "geo"] {
            let (a, b) = (
                r["ece"][variant].as_f64().unwrap(),
                r["ece_released"][variant].as_f64().unwrap(),
            );
            assert!(
                (a - b).abs() > 1e-4,
                "{name} {variant}: ours {a} vs released {b}"
            );
        }
    }
    let none = &reference["no_ood_at_all"];
    for variant in ["sem", "tail"] {
        assert_close(
            &format!("no_ood_at_all {variant}"),
            none["ece"][variant].as_f64().unwrap(),
            none["ece_released"][variant].as_f64().unwrap(),
            1e-12,
        );
    }
}

fn assert_close(what: &str, a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

#[test]
fn spilling_sharding_saving_and_merging_are_exact() {
    let dir = tempfile::tempdir().unwrap();
    let case = random_case(
        "many_frames",
        21,
        [13, 11, 9],
        kitti(vec![1, 2, 3], true),
        12,
        &FrameSpec {
            score_levels: 50,
            ..FrameSpec::default()
        },
    );
    let all = 0..case.frames.len();
    let single = compute(&case, SpillConfig::default());

    // A 1-byte budget spills every frame; fan-in 2 forces LSM merges of the spill files.
    let spilled_acc = accumulate(&case, all.clone(), tiny_spill(dir.path()));
    let stats = spilled_acc.ood().stats();
    assert_eq!(stats.spills, 12);
    assert!(stats.compactions >= 6, "{stats:?}");
    assert_eq!(stats.pending_runs, 0);
    assert!(stats.disk_levels.len() <= 4, "{stats:?}");
    assert_eq!(spilled_acc.finish().unwrap(), single);

    // Two shards (one spilling), saved, loaded, merged.
    let even = accumulate(
        &case,
        all.clone().filter(|i| i % 2 == 0),
        tiny_spill(dir.path()),
    );
    let odd = accumulate(
        &case,
        all.clone().filter(|i| i % 2 == 1),
        SpillConfig::default(),
    );
    let (p_even, p_odd) = (
        dir.path().join("even.pmstate"),
        dir.path().join("odd.pmstate"),
    );
    even.save(&p_even).unwrap();
    odd.save(&p_odd).unwrap();
    drop((even, odd));
    let mut merged = RunAccumulator::load(&p_even, tiny_spill(dir.path())).unwrap();
    merged
        .merge(RunAccumulator::load(&p_odd, SpillConfig::default()).unwrap())
        .unwrap();
    assert_eq!(merged.finish().unwrap(), single);
    let ids: Vec<String> = merged.frames().map(String::from).collect();
    assert_eq!(ids, all.clone().map(frame_id).collect::<Vec<_>>());

    // Save the merge over one of its inputs (atomic replace), reload, same numbers.
    merged.save(&p_even).unwrap();
    drop(merged);
    let reloaded = RunAccumulator::load(&p_even, SpillConfig::default()).unwrap();
    assert_eq!(reloaded.finish().unwrap(), single);

    // And against the reference.
    write_cases(dir.path(), std::slice::from_ref(&case));
    let reference = run_reference(dir.path());
    assert_matches(&case.name, &single, &reference[&case.name], TOL);
}

#[test]
fn ood_accumulator_saves_and_merges_alone() {
    let dir = tempfile::tempdir().unwrap();
    let case = random_case(
        "ood_only",
        31,
        [9, 8, 7],
        kitti(vec![1, 2], false),
        4,
        &FrameSpec::default(),
    );
    let add = |acc: &mut OodAccumulator, i: usize| {
        let f = &case.frames[i];
        acc.add_frame(&frame_id(i), case.dims, &f.gt, &f.scores)
            .unwrap();
    };
    let mut whole = OodAccumulator::new(case.config.ood.clone(), SpillConfig::default()).unwrap();
    (0..4).for_each(|i| add(&mut whole, i));
    let mut a = OodAccumulator::new(case.config.ood.clone(), tiny_spill(dir.path())).unwrap();
    let mut b = OodAccumulator::new(case.config.ood.clone(), SpillConfig::default()).unwrap();
    (0..3).for_each(|i| add(&mut a, i));
    add(&mut b, 3);
    let path = dir.path().join("b.pmstate");
    b.save(&path).unwrap();
    a.merge(OodAccumulator::load(&path, SpillConfig::default()).unwrap())
        .unwrap();
    assert_eq!(a.finish().unwrap(), whole.finish().unwrap());
    assert_eq!(a.totals(), whole.totals());
    // An OOD-only state file is not a run state.
    let err = RunAccumulator::load(&path, SpillConfig::default()).unwrap_err();
    assert!(matches!(err, MetricsError::Format { .. }), "{err}");
    // Different protocols do not merge.
    let other = OodAccumulator::new(
        OodConfig {
            radii: vec![1, 3],
            ..case.config.ood.clone()
        },
        SpillConfig::default(),
    )
    .unwrap();
    assert!(matches!(a.merge(other), Err(MetricsError::Mismatch { .. })));
}

#[test]
fn frames_counted_twice_are_errors() {
    let case = random_case(
        "dups",
        41,
        [5, 4, 3],
        kitti(vec![1], true),
        3,
        &FrameSpec::default(),
    );
    let mut a = accumulate(&case, [0, 1], SpillConfig::default());
    let b = accumulate(&case, [1, 2], SpillConfig::default());
    let err = a.merge(b).unwrap_err();
    assert!(
        matches!(&err, MetricsError::DuplicateFrame { frame, .. } if frame == "000001"),
        "{err}"
    );
    assert_eq!(a.frames().count(), 2);
    assert_eq!(a.ood().totals().frames, 2);
    let f = &case.frames[0];
    let input = FrameInput {
        dims: case.dims,
        gt: &f.gt,
        pred: &f.pred,
        scores: &f.scores,
        ece: f.probs.as_deref().map(EceInput::Probs),
    };
    assert!(matches!(
        a.add_frame("000000", input),
        Err(MetricsError::DuplicateFrame { .. })
    ));
}

#[test]
fn bad_frames_are_errors_and_add_nothing() {
    let case = random_case(
        "bad",
        51,
        [5, 4, 3],
        kitti(vec![1], true),
        1,
        &FrameSpec::default(),
    );
    let f = &case.frames[0];
    let mut acc = RunAccumulator::new(case.config.clone(), SpillConfig::default()).unwrap();
    let mut scores = f.scores.clone();
    scores[17] = f32::NAN;
    let input = FrameInput {
        dims: case.dims,
        gt: &f.gt,
        pred: &f.pred,
        scores: &scores,
        ece: f.probs.as_deref().map(EceInput::Probs),
    };
    let err = acc.add_frame("08/000123", input).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, MetricsError::NanScore { index: 17, .. }),
        "{msg}"
    );
    assert!(
        msg.contains("08/000123") && msg.contains("voxel 17"),
        "{msg}"
    );
    let no_probs = FrameInput {
        dims: case.dims,
        gt: &f.gt,
        pred: &f.pred,
        scores: &f.scores,
        ece: None,
    };
    assert!(matches!(
        acc.add_frame("x", no_probs),
        Err(MetricsError::Input { .. })
    ));
    let short = FrameInput {
        dims: [5, 4, 4],
        ..input
    };
    assert!(matches!(
        acc.add_frame("y", short),
        Err(MetricsError::Length { .. })
    ));
    assert_eq!(acc.frames().count(), 0);
    assert_eq!(acc.ssc().state().frames, 0);
    assert_eq!(acc.ood().totals().frames, 0);
    assert_eq!(acc.ece().unwrap().state().frames, 0);
    // The accumulator still works.
    let good = FrameInput {
        dims: case.dims,
        gt: &f.gt,
        pred: &f.pred,
        scores: &f.scores,
        ece: f.probs.as_deref().map(EceInput::Probs),
    };
    acc.add_frame("08/000123", good).unwrap();
    assert_eq!(acc.finish().unwrap().frames, 1);
}

/// ECE bins made where the probabilities are (the pipeline's score stage), sent as bytes and
/// added where the run is accumulated, give the state of adding the probabilities there.
#[test]
fn ece_frame_bins_through_bytes_add_exactly_as_the_probabilities() {
    let case = random_case(
        "bins",
        77,
        [9, 7, 5],
        kitti(vec![1], true),
        3,
        &FrameSpec::default(),
    );
    let mut direct = RunAccumulator::new(case.config.clone(), SpillConfig::default()).unwrap();
    let mut binned = RunAccumulator::new(case.config.clone(), SpillConfig::default()).unwrap();
    let maker = EceAccumulator::new(EceConfig::from_ssc(&case.config.ssc)).unwrap();
    for (i, f) in case.frames.iter().enumerate() {
        let id = format!("{i:06}");
        let probs = f.probs.as_deref().unwrap();
        let input = |ece| FrameInput {
            dims: case.dims,
            gt: &f.gt,
            pred: &f.pred,
            scores: &f.scores,
            ece: Some(ece),
        };
        direct
            .add_frame(&id, input(EceInput::Probs(probs)))
            .unwrap();
        let bytes = maker
            .frame_bins(&id, case.dims, probs, &f.gt)
            .unwrap()
            .to_bytes();
        assert_eq!(bytes.len(), EceFrame::BYTES);
        let bins = EceFrame::from_bytes(&bytes).unwrap();
        binned.add_frame(&id, input(EceInput::Bins(&bins))).unwrap();
    }
    assert_eq!(
        direct.ece().unwrap().state(),
        binned.ece().unwrap().state(),
        "the bins' state equals the probabilities'"
    );
    assert!(direct.ece().unwrap().state().sem.total > 0);
    assert!(EceFrame::from_bytes(&[0u8; 16]).is_none());
    let mut bad_flag = vec![0u8; EceFrame::BYTES];
    bad_flag[0] = 2;
    assert!(EceFrame::from_bytes(&bad_flag).is_none());
}

#[test]
fn state_file_is_self_describing_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let case = random_case(
        "file",
        61,
        [9, 7, 5],
        kitti(vec![1, 2], true),
        3,
        &FrameSpec::default(),
    );
    let acc = accumulate(&case, 0..3, SpillConfig::default());
    let expected = acc.finish().unwrap();
    let path = dir.path().join("s.pmstate");
    acc.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], state_file::MAGIC);
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()),
        state_file::VERSION
    );
    let len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[20..20 + len]).unwrap();
    assert_eq!(header["kind"], "run");
    assert_eq!(header["run"]["frames"].as_array().unwrap().len(), 3);
    assert_eq!(header["ood"]["config"]["radii"], serde_json::json!([1, 2]));
    // zstd magic right after the header.
    assert_eq!(&bytes[20 + len..24 + len], &[0x28, 0xB5, 0x2F, 0xFD]);
    // No temporary file is left next to it.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");

    let bad_magic = dir.path().join("bad_magic");
    let mut b = bytes.clone();
    b[0] = b'X';
    std::fs::write(&bad_magic, &b).unwrap();
    assert!(matches!(
        RunAccumulator::load(&bad_magic, SpillConfig::default()),
        Err(MetricsError::Format { .. })
    ));

    // A damaged score run loads (the header is fine) but cannot be finished.
    let damaged = dir.path().join("damaged");
    let mut b = bytes.clone();
    let mid = 20 + len + (bytes.len() - 20 - len) / 2;
    b[mid] ^= 0x55;
    std::fs::write(&damaged, &b).unwrap();
    let loaded = RunAccumulator::load(&damaged, SpillConfig::default()).unwrap();
    assert!(loaded.finish().is_err());

    let truncated = dir.path().join("truncated");
    std::fs::write(&truncated, &bytes[..bytes.len() - 7]).unwrap();
    let loaded = RunAccumulator::load(&truncated, SpillConfig::default()).unwrap();
    assert!(loaded.finish().is_err());

    let reloaded = RunAccumulator::load(&path, SpillConfig::default()).unwrap();
    assert_eq!(reloaded.finish().unwrap(), expected);
    let md = render_markdown(&expected);
    assert!(
        md.contains("| ECE sem | ECE tail | ECE geo |") && md.contains("| released |"),
        "{md}"
    );
    assert!(expected.ece.is_some() && expected.ece_released.is_some());

    // Format version 1 (before the released ECE protocol): the same file without the
    // `released` bins still loads; that protocol is unknown, everything else identical, and
    // it stays unknown through a merge with a version-2 shard.
    let v1 = dir.path().join("v1.pmstate");
    let mut old_header = header.clone();
    old_header["run"]["ece"]
        .as_object_mut()
        .unwrap()
        .remove("released")
        .expect("v2 writes the released bins");
    let old_json = serde_json::to_vec(&old_header).unwrap();
    let mut b = Vec::new();
    b.extend_from_slice(state_file::MAGIC);
    b.extend_from_slice(&1u32.to_le_bytes());
    b.extend_from_slice(&(old_json.len() as u64).to_le_bytes());
    b.extend_from_slice(&old_json);
    b.extend_from_slice(&bytes[20 + len..]);
    std::fs::write(&v1, &b).unwrap();
    let old = RunAccumulator::load(&v1, SpillConfig::default())
        .unwrap()
        .finish()
        .unwrap();
    assert_eq!(old.ece_released, None);
    assert_eq!(
        old,
        proood_metrics::RunMetrics {
            ece_released: None,
            ..expected.clone()
        }
    );
    assert!(render_markdown(&old).contains("predates"));
    let more = random_case(
        "more",
        63,
        [9, 7, 5],
        kitti(vec![1, 2], true),
        4,
        &FrameSpec::default(),
    );
    let mut newer = accumulate(&more, [3], SpillConfig::default());
    newer
        .merge(RunAccumulator::load(&v1, SpillConfig::default()).unwrap())
        .unwrap();
    let merged = newer.finish().unwrap();
    assert!(
        merged.ece.is_some() && merged.ece_released.is_none() && merged.frames == 4,
        "{merged:?}"
    );
    // A v2 file whose ECE state lacks the bins is damaged; a version from the future is refused.
    let v2_without = dir.path().join("v2-without.pmstate");
    b[8..12].copy_from_slice(&2u32.to_le_bytes());
    std::fs::write(&v2_without, &b).unwrap();
    let e = RunAccumulator::load(&v2_without, SpillConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("v2-without.pmstate") && e.contains("no `released` bins"),
        "{e}"
    );
    let future = dir.path().join("v3.pmstate");
    let mut b = bytes.clone();
    b[8..12].copy_from_slice(&3u32.to_le_bytes());
    std::fs::write(&future, &b).unwrap();
    let e = RunAccumulator::load(&future, SpillConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("format version 3, this build reads versions 1..=2"),
        "{e}"
    );
}

/// The SSC configuration of a built-in dataset descriptor.
fn dataset_ssc(name: &str) -> SscConfig {
    let d = proood_formats::dataset::Dataset::builtin(name).expect("built-in dataset");
    RunConfig::for_dataset(&d, &[0.8], false)
        .expect("dataset config")
        .ssc
}
