//! Helpers shared by the integration tests: small configurations, generation into a
//! temporary directory, reading the written files back with the formats crate, and running
//! the independent numpy checks.

#![allow(dead_code)]

use proood_formats::dataset::Dataset;
use proood_formats::layout::KittiLayout;
use proood_formats::npy::read_npy;
use proood_formats::voxels::{read_bits, read_label};
use proood_synth::{SynthConfig, SynthSummary, generate};
use std::path::{Path, PathBuf};

/// A small configuration: grid `grid`, image `image`, `frames` frames of "00" (training)
/// and "07" (OOD).
pub fn small(
    out: &Path,
    grid: [usize; 3],
    image: (u32, u32),
    frames: usize,
    seed: u64,
) -> SynthConfig {
    SynthConfig {
        out: out.to_owned(),
        sequences: vec!["00".into(), "07".into()],
        ood_sequences: vec!["07".into()],
        frames,
        seed,
        grid,
        image,
        gt_every: 1,
        right_camera: true,
    }
}

/// Generates `cfg`, failing the test with the error's message.
pub fn run(cfg: &SynthConfig) -> SynthSummary {
    match generate(cfg, &|_, _, _| {}) {
        Ok(s) => s,
        Err(e) => panic!("generate failed: {e}"),
    }
}

/// The synthetic descriptor and the layout of `root`.
pub fn layout(root: &Path) -> (Dataset, KittiLayout) {
    let d = Dataset::builtin("synthetic").expect("synthetic descriptor");
    let l = KittiLayout::new(root, &d);
    (d, l)
}

/// Ground truth of one frame as written.
pub struct Gt {
    pub raw: Vec<u16>,
    pub invalid: Vec<bool>,
    pub occluded: Vec<bool>,
    pub bin: Vec<bool>,
    pub l11: Vec<u8>,
    pub l12: Vec<u8>,
}

/// Reads frame `t` of `seq`.
pub fn read_gt(root: &Path, seq: &str, t: u32, grid: [usize; 3]) -> Gt {
    let (_, l) = layout(root);
    let n = grid.iter().product();
    let half: Vec<usize> = grid.iter().map(|d| d / 2).collect();
    Gt {
        raw: read_label(&l.voxels_path(seq, t, "label"), n).unwrap(),
        invalid: read_bits(&l.voxels_path(seq, t, "invalid"), n).unwrap(),
        occluded: read_bits(&l.voxels_path(seq, t, "occluded"), n).unwrap(),
        bin: read_bits(&l.voxels_path(seq, t, "bin"), n).unwrap(),
        l11: read_npy::<u8>(&l.label_npy_path(seq, t, "1_1"), Some(&grid)).unwrap(),
        l12: read_npy::<u8>(&l.label_npy_path(seq, t, "1_2"), Some(&half)).unwrap(),
    }
}

/// Every file under `dir`, relative path -> bytes, sorted.
pub fn all_files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<(PathBuf, Vec<u8>)>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.push((
                    p.strip_prefix(base).unwrap().to_owned(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out
}

/// The Python interpreter of the reference checks: $PROOOD_PYTHON, else `python3`.
pub fn python() -> String {
    std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Runs a Python script with arguments; fails the test with its output unless it exits 0.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let py = python();
    let out = std::process::Command::new(&py)
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run the Python interpreter {py:?} ({e}); set PROOOD_PYTHON (source scripts/env.sh) to a Python with numpy"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "python check failed (interpreter {py:?}; numpy needed, see scripts/env.sh):\n{text}"
    );
    text
}
