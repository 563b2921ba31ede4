//! Helpers of the reference tests: a small PRNG, synthetic frames, case files for
//! `scripts/reference/metrics_ref.py`, running it, and comparing its JSON with ours.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use proood_metrics::{EceInput, FrameInput, RunAccumulator, RunConfig, RunMetrics, SpillConfig};
use serde_json::{Value, json};

/// splitmix64.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// One frame's inputs.
#[derive(Clone, Debug)]
pub struct Frame {
    pub gt: Vec<u8>,
    pub pred: Vec<u8>,
    pub scores: Vec<f32>,
    pub probs: Option<Vec<f32>>,
}

/// A named case: configuration, grid and frames.
#[derive(Clone, Debug)]
pub struct Case {
    pub name: String,
    pub dims: [usize; 3],
    pub config: RunConfig,
    pub frames: Vec<Frame>,
}

/// How a synthetic frame is drawn.
#[derive(Clone, Debug)]
pub struct FrameSpec {
    /// Number of OOD blobs (boxes of GT 20) per frame.
    pub blobs: usize,
    /// Share (per mille) of GT 255 voxels.
    pub ignore_permille: u64,
    /// Share (per mille) of GT 21..=254 voxels.
    pub other_ood_permille: u64,
    /// Distinct score levels (0 = continuous f32).
    pub score_levels: u32,
    /// Classes used by GT and prediction (ids 1..=this); the rest stay absent.
    pub used_classes: u8,
    /// Put blobs at the grid borders.
    pub border_blobs: bool,
}

impl Default for FrameSpec {
    fn default() -> Self {
        FrameSpec {
            blobs: 2,
            ignore_permille: 100,
            other_ood_permille: 10,
            score_levels: 0,
            used_classes: 19,
            border_blobs: false,
        }
    }
}

pub fn random_frame(
    rng: &mut Rng,
    dims: [usize; 3],
    k: usize,
    ece: bool,
    spec: &FrameSpec,
) -> Frame {
    let [nx, ny, nz] = dims;
    let n = nx * ny * nz;
    let used = spec.used_classes.min(k as u8 - 1).max(1);
    let mut gt: Vec<u8> = (0..n)
        .map(|_| {
            let r = rng.below(1000);
            if r < spec.ignore_permille {
                255
            } else if r < spec.ignore_permille + spec.other_ood_permille {
                21 + rng.below(234) as u8
            } else if r < 550 {
                0
            } else {
                1 + rng.below(used as u64) as u8
            }
        })
        .collect();
    for _ in 0..spec.blobs {
        let size = [
            1 + rng.below(3) as usize,
            1 + rng.below(3) as usize,
            1 + rng.below(2) as usize,
        ];
        let start: Vec<usize> = (0..3)
            .map(|a| {
                let max = dims[a].saturating_sub(size[a]);
                if spec.border_blobs {
                    if rng.below(2) == 0 { 0 } else { max }
                } else {
                    rng.below(max as u64 + 1) as usize
                }
            })
            .collect();
        for x in start[0]..(start[0] + size[0]).min(nx) {
            for y in start[1]..(start[1] + size[1]).min(ny) {
                for z in start[2]..(start[2] + size[2]).min(nz) {
                    gt[(x * ny + y) * nz + z] = 20;
                }
            }
        }
    }
    let pred: Vec<u8> = gt
        .iter()
        .map(|&g| {
            if (g as usize) < k && rng.below(3) != 0 {
                g
            } else if rng.below(2) == 0 {
                0
            } else {
                1 + rng.below(used as u64) as u8
            }
        })
        .collect();
    let scores: Vec<f32> = gt
        .iter()
        .map(|&g| {
            let boost = if (20..=254).contains(&g) { 0.35 } else { 0.0 };
            let v = (rng.unit() * 0.65 + boost).min(0.999_999);
            if spec.score_levels > 0 {
                (v * spec.score_levels as f32).floor() / spec.score_levels as f32
            } else {
                v
            }
        })
        .collect();
    let probs = ece.then(|| {
        let mut p = vec![0f32; k * n];
        for i in 0..n {
            let logits: Vec<f32> = (0..k)
                .map(|c| rng.unit() * 4.0 + if c as u8 == pred[i] { 2.0 } else { 0.0 })
                .collect();
            let max = logits.iter().cloned().fold(f32::MIN, f32::max);
            let exps: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
            let sum: f32 = exps.iter().sum();
            for c in 0..k {
                p[c * n + i] = exps[c] / sum;
            }
        }
        p
    });
    Frame {
        gt,
        pred,
        scores,
        probs,
    }
}

pub fn random_case(
    name: &str,
    seed: u64,
    dims: [usize; 3],
    config: RunConfig,
    frames: usize,
    spec: &FrameSpec,
) -> Case {
    let mut rng = Rng(seed);
    let k = config.ssc.num_classes();
    let frames = (0..frames)
        .map(|_| random_frame(&mut rng, dims, k, config.ece, spec))
        .collect();
    Case {
        name: name.to_string(),
        dims,
        config,
        frames,
    }
}

pub fn frame_id(i: usize) -> String {
    format!("{i:06}")
}

fn write_raw(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes the raw frames and `cases.json`.
pub fn write_cases(dir: &Path, cases: &[Case]) {
    let mut manifest = Vec::new();
    for case in cases {
        let mut frames = Vec::new();
        for (i, f) in case.frames.iter().enumerate() {
            let stem = format!("{}_{i}", case.name);
            write_raw(&dir.join(format!("{stem}_gt.bin")), &f.gt);
            write_raw(&dir.join(format!("{stem}_pred.bin")), &f.pred);
            write_raw(
                &dir.join(format!("{stem}_scores.bin")),
                &f32_bytes(&f.scores),
            );
            let probs = f.probs.as_ref().map(|p| {
                write_raw(&dir.join(format!("{stem}_probs.bin")), &f32_bytes(p));
                format!("{stem}_probs.bin")
            });
            frames.push(json!({
                "gt": format!("{stem}_gt.bin"),
                "pred": format!("{stem}_pred.bin"),
                "scores": format!("{stem}_scores.bin"),
                "probs": probs,
            }));
        }
        let c = &case.config;
        manifest.push(json!({
            "name": case.name,
            "dims": case.dims,
            "class_names": c.ssc.class_names,
            "tail": c.ssc.tail_classes,
            "ood_id": c.ood.labels.ood_id,
            "ood_range": c.ood.labels.ood_range,
            "radii": c.ood.radii,
            "voxel_size": c.ood.voxel_size,
            "ece": c.ece,
            "frames": frames,
        }));
    }
    let text = serde_json::to_string_pretty(&json!({ "cases": manifest })).unwrap();
    write_raw(&dir.join("cases.json"), text.as_bytes());
}

pub fn script_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/reference/metrics_ref.py")
}

/// Runs the reference script on `dir`. A missing interpreter or package is a failure.
pub fn run_reference(dir: &Path) -> Value {
    let python = std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let script = script_path();
    let out = Command::new(&python).arg(&script).arg(dir).output().unwrap_or_else(|e| {
        panic!(
            "cannot run the reference interpreter {python:?}: {e}; set PROOOD_PYTHON to a Python with numpy, \
             scipy and scikit-learn (`source scripts/env.sh`)"
        )
    });
    assert!(
        out.status.success(),
        "{python} {} failed ({}):\n{}",
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("reference output is not JSON: {e}"))
}

/// Adds the frames `indices` (ids = their indices) to a fresh accumulator.
pub fn accumulate(
    case: &Case,
    indices: impl IntoIterator<Item = usize>,
    spill: SpillConfig,
) -> RunAccumulator {
    let mut acc = RunAccumulator::new(case.config.clone(), spill).expect("config");
    for i in indices {
        let f = &case.frames[i];
        let input = FrameInput {
            dims: case.dims,
            gt: &f.gt,
            pred: &f.pred,
            scores: &f.scores,
            ece: f.probs.as_deref().map(EceInput::Probs),
        };
        acc.add_frame(&frame_id(i), input)
            .unwrap_or_else(|e| panic!("{}: frame {i}: {e}", case.name));
    }
    acc
}

pub fn compute(case: &Case, spill: SpillConfig) -> RunMetrics {
    accumulate(case, 0..case.frames.len(), spill)
        .finish()
        .unwrap_or_else(|e| panic!("{}: {e}", case.name))
}

/// Compares our metrics with the reference JSON: numbers to `tol`, nulls and integers
/// exactly, every key of either side (a key we leave out must be null there).
pub fn assert_matches(name: &str, ours: &RunMetrics, reference: &Value, tol: f64) {
    let ours = serde_json::to_value(ours).unwrap();
    compare(name, &ours, reference, tol);
}

fn compare(path: &str, a: &Value, b: &Value, tol: f64) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, vb) in y {
                let va = x.get(k).unwrap_or(&Value::Null);
                compare(&format!("{path}.{k}"), va, vb, tol);
            }
            for k in x.keys() {
                assert!(y.contains_key(k), "{path}.{k}: missing in the reference");
            }
        }
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= tol,
                "{path}: ours {x}, reference {y} (|diff| {:e} > {tol:e})",
                (x - y).abs()
            );
        }
        _ => assert_eq!(a, b, "{path}: ours {a}, reference {b}"),
    }
}
