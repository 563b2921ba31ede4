//! `proood score` end to end on saved tensors: the max-softmax score against a hand
//! computation, `--seen` flooring exactly the voxels outside the mask to the grid's minimum,
//! `--hits` / `--depth-conflict` occupying exactly the voxels of the rule, and a mask or hits
//! file of the wrong shape or dtype refused by name.

mod common;

use common::*;
use proood_formats::npy::{read_npy, write_npy};

/// Logits [3, 2, 2, 2] with a distinct top probability in every voxel.
fn logits() -> Vec<f32> {
    let mut l = vec![0f32; 3 * 8];
    for v in 0..8 {
        l[v] = v as f32 * 0.3; // class 0
        l[8 + v] = 1.0 - v as f32 * 0.1; // class 1
        l[16 + v] = 0.5; // class 2
    }
    l
}

/// 1 - max softmax probability per voxel, in f64.
fn msp_by_hand(l: &[f32]) -> Vec<f64> {
    (0..8)
        .map(|v| {
            let x: Vec<f64> = (0..3).map(|k| f64::from(l[k * 8 + v])).collect();
            let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = x.iter().map(|a| (a - m).exp()).sum();
            1.0 - 1.0 / z
        })
        .collect()
}

#[test]
fn score_floors_the_voxels_outside_the_seen_mask_and_refuses_a_bad_mask() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    write_npy(&p("logits.npy"), &[3, 2, 2, 2], &logits()).unwrap();
    let seen: Vec<u8> = vec![1, 0, 1, 1, 0, 1, 0, 1];
    write_npy(&p("seen.npy"), &[2, 2, 2], &seen).unwrap();
    let s = |out: &str| p(out).to_str().unwrap().to_owned();
    let base = ["score", "--method", "msp", "--logits"];
    run_ok(&[&base[..], &[&s("logits.npy"), "--out", &s("all.npy")]].concat());
    run_ok(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("floored.npy"),
                "--seen",
                &s("seen.npy"),
            ],
        ]
        .concat(),
    );
    let all = read_npy::<f32>(&p("all.npy"), Some(&[2, 2, 2])).unwrap();
    let floored = read_npy::<f32>(&p("floored.npy"), Some(&[2, 2, 2])).unwrap();
    for (a, b) in all.iter().zip(msp_by_hand(&logits())) {
        assert!((f64::from(*a) - b).abs() < 1e-6, "{a} vs {b}");
    }
    let min = all.iter().copied().fold(f32::INFINITY, f32::min);
    // The minimum is a seen voxel's here, so flooring moves every unseen voxel.
    assert!(seen.iter().zip(&all).any(|(m, a)| *m == 1 && *a == min));
    for v in 0..8 {
        let want = if seen[v] == 1 { all[v] } else { min };
        assert_eq!(floored[v], want, "voxel {v}");
    }
    assert!(all.iter().zip(&floored).filter(|(a, b)| a != b).count() == 3);

    // A mask of another grid, or of floats, is refused naming the file and the problem.
    write_npy(&p("small.npy"), &[2, 2, 1], &[1u8, 1, 1, 1]).unwrap();
    let e = run_err(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("x.npy"),
                "--seen",
                &s("small.npy"),
            ],
        ]
        .concat(),
    );
    assert!(
        e.contains("small.npy")
            && e.contains("--seen")
            && e.contains("[2, 2, 1]")
            && e.contains("[2, 2, 2]"),
        "{e}"
    );
    write_npy(&p("float.npy"), &[2, 2, 2], &[1f32; 8]).unwrap();
    let e = run_err(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("x.npy"),
                "--seen",
                &s("float.npy"),
            ],
        ]
        .concat(),
    );
    assert!(
        e.contains("float.npy") && e.contains("bool or uint8"),
        "{e}"
    );
    assert!(!p("x.npy").exists(), "no output after a refused mask");
}

#[test]
fn score_occupies_the_depth_conflicts_of_the_hits_file_and_refuses_a_bad_one() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    let s = |out: &str| p(out).to_str().unwrap().to_owned();
    // One column of 4 voxels, K = 20: road (id 9) at z 0, empty above it with a car (id 1)
    // logit of 2 against empty's 5.
    let k = 20;
    let mut l = vec![0f32; k * 4];
    l[9 * 4] = 5.0;
    for z in 1..4 {
        l[z] = 5.0;
        l[4 + z] = 2.0;
    }
    write_npy(&p("logits.npy"), &[k, 1, 1, 4], &l).unwrap();
    write_npy(&p("hits.npy"), &[1, 1, 4], &[0u8, 6, 6, 2]).unwrap();
    let base = ["score", "--method", "msp", "--logits"];
    run_ok(&[&base[..], &[&s("logits.npy"), "--out", &s("plain.npy")]].concat());
    // 5 points, up to 0.4 m above the ground at 0.2 m voxels: z 1 and 2 are taken, z 3 holds
    // too few points.
    let rule = [
        "--hits",
        &s("hits.npy"),
        "--depth-conflict",
        "5",
        "--depth-conflict-height",
        "0.4",
        "--voxel-size",
        "0.2",
    ];
    run_ok(
        &[
            &base[..],
            &[&s("logits.npy"), "--out", &s("rule.npy")],
            &rule[..],
        ]
        .concat(),
    );
    let plain = read_npy::<f32>(&p("plain.npy"), Some(&[1, 1, 4])).unwrap();
    let ruled = read_npy::<f32>(&p("rule.npy"), Some(&[1, 1, 4])).unwrap();
    let msp = |logits: &[f64]| {
        let m = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        1.0 - 1.0 / logits.iter().map(|a| (a - m).exp()).sum::<f64>()
    };
    for z in 0..4 {
        let mut v: Vec<f64> = (0..k).map(|c| f64::from(l[c * 4 + z])).collect();
        assert!(
            (f64::from(plain[z]) - msp(&v)).abs() < 1e-6,
            "voxel {z} without the rule"
        );
        if z == 1 || z == 2 {
            v[0] = 2.0 - 1e-3; // the empty logit just below the best occupied one
        }
        assert!(
            (f64::from(ruled[z]) - msp(&v)).abs() < 1e-6,
            "voxel {z} with the rule: {} vs {}",
            ruled[z],
            msp(&v)
        );
    }
    assert_eq!((plain[0], plain[3]), (ruled[0], ruled[3]));
    assert!(plain[1] != ruled[1] && plain[2] != ruled[2]);

    // Hits of another grid or dtype, or one flag without the other, are refused by name.
    write_npy(&p("short.npy"), &[1, 1, 3], &[0u8, 6, 6]).unwrap();
    let e = run_err(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("x.npy"),
                "--hits",
                &s("short.npy"),
                "--depth-conflict",
                "5",
            ],
        ]
        .concat(),
    );
    assert!(
        e.contains("short.npy") && e.contains("--hits") && e.contains("[1, 1, 3]"),
        "{e}"
    );
    write_npy(&p("float.npy"), &[1, 1, 4], &[6f32; 4]).unwrap();
    let e = run_err(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("x.npy"),
                "--hits",
                &s("float.npy"),
                "--depth-conflict",
                "5",
            ],
        ]
        .concat(),
    );
    assert!(e.contains("float.npy") && e.contains("uint8"), "{e}");
    let e = run_err(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("x.npy"),
                "--depth-conflict",
                "5",
            ],
        ]
        .concat(),
    );
    assert!(
        e.contains("--depth-conflict") && e.contains("--hits"),
        "{e}"
    );
    let e = run_err(
        &[
            &base[..],
            &[
                &s("logits.npy"),
                "--out",
                &s("x.npy"),
                "--hits",
                &s("hits.npy"),
            ],
        ]
        .concat(),
    );
    assert!(
        e.contains("--hits") && e.contains("--depth-conflict"),
        "{e}"
    );
    assert!(!p("x.npy").exists(), "no output after refused hits");
}
