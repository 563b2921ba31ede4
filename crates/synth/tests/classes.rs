//! Every class of the descriptor appears in a training sequence of a few frames, the tail
//! classes at small shares, and the big classes dominate as in SemanticKITTI.

mod common;

use common::run;
use proood_formats::dataset::Dataset;
use proood_synth::SynthConfig;

#[test]
fn every_class_appears_with_tail_classes_rare() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        out: dir.path().to_owned(),
        sequences: vec!["00".into()],
        ood_sequences: vec![],
        frames: 12,
        seed: 0,
        grid: [64, 64, 8],
        image: (160, 48),
        gt_every: 1,
        right_camera: false,
    };
    let summary = run(&cfg);
    let d = Dataset::builtin("synthetic").unwrap();
    let s = &summary.sequences[0];
    for c in d.classes.iter().skip(1) {
        let share = s.share(usize::from(c.id));
        assert!(
            s.class_voxels[usize::from(c.id)] > 0,
            "class {} ({}) never appears:\n{summary}",
            c.id,
            c.name
        );
        if c.tail {
            assert!(
                share < 5.0,
                "tail class {} has {share:.2} %:\n{summary}",
                c.name
            );
        }
    }
    // The big classes of the real data are big here too.
    let big: f64 = ["road", "sidewalk", "building", "vegetation", "terrain"]
        .iter()
        .map(|n| s.share(usize::from(d.class_id(n).unwrap())))
        .sum();
    assert!(
        big > 50.0,
        "road + sidewalk + building + vegetation + terrain = {big:.1} %:\n{summary}"
    );
    assert_eq!(s.ood_voxels, 0);
}
