//! The same configuration gives byte-identical files, whatever the number of threads;
//! another seed gives other files.

mod common;

use common::{all_files, run, small};

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    run(&small(&a, [64, 64, 8], (320, 96), 2, 5));
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    single.install(|| run(&small(&b, [64, 64, 8], (320, 96), 2, 5)));
    run(&small(&c, [64, 64, 8], (320, 96), 2, 6));
    let (fa, fb, fc) = (all_files(&a), all_files(&b), all_files(&c));
    assert!(fa.len() >= 2 * (2 + 2 * 8), "{} files", fa.len());
    assert_eq!(
        fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
        fb.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((pa, da), (_, db)) in fa.iter().zip(&fb) {
        assert!(
            da == db,
            "{} differs between two runs with the same seed (one of them single-threaded)",
            pa.display()
        );
    }
    // Another seed: the same files, different content (the calibration is the same).
    assert_eq!(
        fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
        fc.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    let differing = fa.iter().zip(&fc).filter(|((_, x), (_, y))| x != y).count();
    let calibs = fa.iter().filter(|f| f.0.ends_with("calib.txt")).count();
    assert_eq!(
        differing,
        fa.len() - calibs,
        "every file but calib.txt depends on the seed"
    );
}
