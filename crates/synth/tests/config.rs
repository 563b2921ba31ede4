//! Configuration checks name the field and the fix; progress is reported per frame; the
//! defaults are those of the CLI; `gt_every` thins the ground truth.

mod common;

use common::{layout, small};
use proood_synth::{SynthConfig, SynthError, generate};
use std::sync::Mutex;

#[test]
fn bad_configurations_are_refused_with_the_field_named() {
    let base = small(
        std::path::Path::new("/nonexistent/never-written"),
        [8, 8, 4],
        (32, 16),
        1,
        0,
    );
    let cases: Vec<(SynthConfig, &str)> = vec![
        (
            SynthConfig {
                sequences: vec![],
                ..base.clone()
            },
            "sequences",
        ),
        (
            SynthConfig {
                sequences: vec!["../x".into()],
                ood_sequences: vec![],
                ..base.clone()
            },
            "letters, digits",
        ),
        (
            SynthConfig {
                sequences: vec!["00".into(), "00".into()],
                ood_sequences: vec![],
                ..base.clone()
            },
            "listed twice",
        ),
        (
            SynthConfig {
                ood_sequences: vec!["09".into()],
                ..base.clone()
            },
            "ood_sequences = 09",
        ),
        (
            SynthConfig {
                frames: 0,
                ..base.clone()
            },
            "frames = 0",
        ),
        (
            SynthConfig {
                gt_every: 0,
                ..base.clone()
            },
            "gt_every = 0",
        ),
        (
            SynthConfig {
                grid: [64, 63, 8],
                ..base.clone()
            },
            "even",
        ),
        (
            SynthConfig {
                image: (0, 10),
                ..base.clone()
            },
            "image = 0x10",
        ),
    ];
    for (cfg, expected) in cases {
        match generate(&cfg, &|_, _, _| {}) {
            Err(e @ SynthError::Config { .. }) => assert!(
                e.to_string().contains(expected),
                "{e} should mention {expected:?}"
            ),
            other => {
                panic!("expected a configuration error mentioning {expected:?}, got {other:?}")
            }
        }
    }
    assert!(!std::path::Path::new("/nonexistent/never-written").exists());
    let d = SynthConfig::default();
    assert_eq!(
        (
            d.sequences.clone(),
            d.ood_sequences.clone(),
            d.frames,
            d.seed
        ),
        (
            vec!["00".to_string(), "01".into(), "07".into()],
            vec!["07".to_string()],
            10,
            0
        )
    );
    assert_eq!(
        (d.grid, d.image, d.gt_every),
        ([256, 256, 32], (1226, 370), 1)
    );
}

#[test]
fn progress_and_every_nth_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small(dir.path(), [16, 16, 4], (64, 24), 7, 1);
    cfg.gt_every = 5;
    let calls = Mutex::new(Vec::new());
    let summary = generate(&cfg, &|seq, done, total| {
        calls.lock().unwrap().push((seq.to_string(), done, total))
    })
    .unwrap();
    let calls = calls.into_inner().unwrap();
    for seq in ["00", "07"] {
        let mut done: Vec<usize> = calls.iter().filter(|c| c.0 == seq).map(|c| c.1).collect();
        done.sort_unstable();
        assert_eq!(done, (0..=7).collect::<Vec<_>>(), "progress of {seq}");
        assert!(calls.iter().filter(|c| c.0 == seq).all(|c| c.2 == 7));
    }
    let (_, l) = layout(dir.path());
    for t in 0..7u32 {
        assert!(l.image_path("00", t).is_file() && l.depth_path("00", t).is_file());
        let gt = t % 5 == 0;
        assert_eq!(l.voxels_path("00", t, "label").is_file(), gt, "frame {t}");
        assert_eq!(l.label_npy_path("00", t, "1_2").is_file(), gt, "frame {t}");
    }
    assert_eq!(summary.sequences[0].gt_frames, 2);

    // A shorter run into the same root leaves only its own frames behind.
    cfg.frames = 3;
    cfg.gt_every = 2;
    generate(&cfg, &|_, _, _| {}).unwrap();
    let listed = l.list_image_frames("07").unwrap();
    assert_eq!(listed, vec![0, 1, 2]);
    assert_eq!(l.list_gt_frames("07").unwrap(), vec![0, 2]);
    assert!(!l.voxels_path("07", 5, "label").exists() && !l.depth_path("07", 4).exists());
}
