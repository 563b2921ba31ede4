//! The released network's sparse parts (`proood_model::released::{PointStage, Sgb}`) against
//! the plain-PyTorch reference `scripts/reference/released_sgn/network.py`: a seeded stand-in
//! checkpoint with the released keys (`make_checkpoint.py`), a synthetic small frame
//! (`synthetic_frame.py`) and the reference's per-stage dumps (`run_reference.py`), made once
//! per test binary; the checkpoint converted to safetensors by the importer's `read_pth.py`
//! and loaded by name, strictly. The point stage is compared with `pts_soft_occ` (inputs
//! `pts_voxels`, `pts_voxel_feats`), SGB with `sgb_out` (inputs: `x3d_bottleneck` at the
//! voxels of `seed_mask`), both with one libtorch thread, to 1e-5 of the largest magnitude;
//! SGB also on a dense seed set through the reference's own `sgb` function.
//! Also: the variables are exactly the released keys (less the stored-but-unused ones),
//! bad inputs are refused by name, empty inputs give empty outputs, and (ignored by default)
//! the full-size variant and timings at full-size site counts.

mod common;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Instant;

use common::{python, reference_dir};
use proood_model::ModelError;
use proood_model::released::unused_keys::UNUSED;
use proood_model::released::{PointStage, ReleasedConfig, Sgb};
use tch::{Device, Kind, Tensor, nn};

const TOL: f64 = 1e-5;
const POINT_STAGE: &str = "pts_bbox_head.pts_header.voxelize.soft_model";
const SGB: &str = "pts_bbox_head.sgb";

/// Paths of a made fixture: the converted checkpoint and the reference's dump folder.
struct Fixture {
    pth: PathBuf,
    weights: PathBuf,
    dump: PathBuf,
}

fn run(cmd: &mut Command) {
    let what = format!("{cmd:?}");
    let out = cmd.output().unwrap_or_else(|e| {
        panic!("cannot run {what} ({e}); set PROOOD_PYTHON to the project's venv (source scripts/env.sh)")
    });
    assert!(
        out.status.success(),
        "{what} failed with {}:\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Makes checkpoint, frame, dump and converted checkpoint of a variant (`small` / `full`).
fn make_fixture(variant: &str) -> Fixture {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("released-sparse")
        .join(variant);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the fixture folder");
    let py = python();
    let scripts = reference_dir().join("released_sgn");
    let pth = dir.join("ckpt.pth");
    let frame = dir.join("frame");
    let dump = dir.join("dump");
    let weights = dir.join("ckpt.raw.safetensors");
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_owned();
    run(Command::new(&py)
        .arg(scripts.join("make_checkpoint.py"))
        .args([s(&pth).as_str(), "--calib-variant", variant]));
    run(Command::new(&py)
        .arg(scripts.join("synthetic_frame.py"))
        .args([s(&frame).as_str(), "--size", variant]));
    run(Command::new(&py)
        .arg(scripts.join("run_reference.py"))
        .args([
            "--checkpoint",
            &s(&pth),
            "--image",
            &s(&frame.join("image_2/000000.png")),
            "--depth",
            &s(&frame.join("depth/000000.npy")),
            "--calib",
            &s(&frame.join("calib.txt")),
            "--variant",
            variant,
            "--out",
            &s(&dump),
            "--threads",
            "1",
            "--skip-large",
        ]));
    let read_pth = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/released/read_pth.py");
    run(Command::new(&py).arg(read_pth).args([s(&pth), s(&weights)]));
    Fixture { pth, weights, dump }
}

fn small() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| make_fixture("small"))
}

fn config(variant: &str) -> ReleasedConfig {
    let name = if variant == "full" {
        "proood-sgn"
    } else {
        "proood-sgn-small"
    };
    ReleasedConfig::preset(name).unwrap()
}

fn point_stage_path(vs: &nn::VarStore) -> nn::Path<'_> {
    vs.root() / "pts_bbox_head" / "pts_header" / "voxelize" / "soft_model"
}

fn sgb_path(vs: &nn::VarStore) -> nn::Path<'_> {
    vs.root() / "pts_bbox_head" / "sgb"
}

/// Copies every variable of `vs` from the checkpoint by name; each must be there with its
/// kind and shape.
fn load_strict(vs: &nn::VarStore, weights: &Path) {
    let stored: HashMap<String, Tensor> = Tensor::read_safetensors(weights)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", weights.display()))
        .into_iter()
        .collect();
    tch::no_grad(|| {
        for (name, var) in vs.variables() {
            let src = stored
                .get(&name)
                .unwrap_or_else(|| panic!("variable `{name}` is not in the checkpoint"));
            assert_eq!(
                (src.kind(), src.size()),
                (var.kind(), var.size()),
                "`{name}`: checkpoint vs variable"
            );
            let mut dst = var.shallow_clone();
            dst.copy_(src);
        }
    });
}

/// Largest absolute difference over the largest magnitude of `reference`.
fn relative_difference(ours: &Tensor, reference: &Tensor) -> f64 {
    assert_eq!(ours.size(), reference.size(), "shape");
    let ours = ours.to_device(Device::Cpu).to_kind(Kind::Double);
    let reference = reference.to_kind(Kind::Double);
    let diff = (&ours - &reference).abs().max().double_value(&[]);
    let scale = reference.abs().max().double_value(&[]);
    assert!(scale > 0.0, "the reference is all zero");
    diff / scale
}

fn read(dump: &Path, name: &str) -> Tensor {
    let p = dump.join(format!("{name}.npy"));
    Tensor::read_npy(&p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()))
}

/// The SGB inputs of a dump: lifted features at the seeds `[S, 128]` and their (x, y, z)
/// `[S, 3]`, seeds in ascending flat order.
fn seed_inputs(dump: &Path) -> (Tensor, Tensor) {
    let mask = read(dump, "seed_mask");
    assert_eq!(mask.kind(), Kind::Bool);
    let xyz = mask.nonzero();
    let x3d = read(dump, "x3d_bottleneck");
    let c = x3d.size()[0];
    let flat = mask.reshape([-1]).nonzero().reshape([-1]);
    let feats = x3d
        .reshape([c, -1])
        .index_select(1, &flat)
        .tr()
        .contiguous();
    (feats, xyz)
}

fn point_inputs(dump: &Path) -> (Tensor, Tensor) {
    let coords = read(dump, "pts_voxels").to_kind(Kind::Int64);
    let feats = read(dump, "pts_voxel_feats");
    (coords, feats)
}

fn check_point_stage(fx: &Fixture, variant: &str, device: Device) -> f64 {
    let vs = nn::VarStore::new(device);
    let stage = PointStage::new(&point_stage_path(&vs), &config(variant)).unwrap();
    load_strict(&vs, &fx.weights);
    let (coords, feats) = point_inputs(&fx.dump);
    let occ = tch::no_grad(|| stage.forward(&coords, &feats.to_device(device))).unwrap();
    let reference = read(&fx.dump, "pts_soft_occ");
    assert_eq!(occ.kind(), Kind::Float);
    assert_eq!(occ.device(), device);
    assert!(occ.is_contiguous());
    // exactly 0 off the sites
    let off = reference.eq(0.0).to_device(device);
    assert_eq!(occ.masked_select(&off).abs().max().double_value(&[]), 0.0);
    let rel = relative_difference(&occ, &reference);
    eprintln!(
        "point stage ({variant}, {device:?}): {} voxels, max |diff| / max |ref| = {rel:.3e}",
        coords.size()[0]
    );
    rel
}

fn check_sgb(fx: &Fixture, variant: &str, device: Device) -> f64 {
    let vs = nn::VarStore::new(device);
    let sgb = Sgb::new(&sgb_path(&vs), &config(variant)).unwrap();
    load_strict(&vs, &fx.weights);
    let (feats, xyz) = seed_inputs(&fx.dump);
    let out = tch::no_grad(|| sgb.forward(&feats.to_device(device), &xyz)).unwrap();
    let reference = read(&fx.dump, "sgb_out");
    assert_eq!(out.kind(), Kind::Float);
    let rel = relative_difference(&out, &reference);
    eprintln!(
        "SGB ({variant}, {device:?}): {} seeds, max |diff| / max |ref| = {rel:.3e}",
        xyz.size()[0]
    );
    rel
}

#[test]
fn point_stage_matches_the_reference() {
    tch::set_num_threads(1);
    let rel = check_point_stage(small(), "small", Device::Cpu);
    assert!(
        rel <= TOL,
        "point stage differs by {rel:.3e} of the largest magnitude"
    );
}

#[test]
fn sgb_matches_the_reference() {
    tch::set_num_threads(1);
    let rel = check_sgb(small(), "small", Device::Cpu);
    assert!(
        rel <= TOL,
        "SGB differs by {rel:.3e} of the largest magnitude"
    );
}

/// SGB's output rows follow the seeds: the reference's refined grid holds row i at seed i.
#[test]
fn sgb_rows_land_on_their_seeds() {
    tch::set_num_threads(1);
    let fx = small();
    let vs = nn::VarStore::new(Device::Cpu);
    let sgb = Sgb::new(&sgb_path(&vs), &config("small")).unwrap();
    load_strict(&vs, &fx.weights);
    let (feats, xyz) = seed_inputs(&fx.dump);
    let out = tch::no_grad(|| sgb.forward(&feats, &xyz)).unwrap();
    let grid = read(&fx.dump, "vox_after_sgb");
    let c = grid.size()[0];
    let flat = read(&fx.dump, "seed_mask")
        .reshape([-1])
        .nonzero()
        .reshape([-1]);
    let at_seeds = grid.reshape([c, -1]).index_select(1, &flat).tr();
    let rel = relative_difference(&out, &at_seeds);
    assert!(
        rel <= TOL,
        "SGB rows vs the refined grid at the seeds: {rel:.3e}"
    );
}

/// The reference's SGB (`network.sgb`) on a dense seed set: the quarter of the half grid with
/// the highest occupancy logits (4096 seeds at the small size, most 2x2x2 cells holding
/// several), so every kernel offset and the cell maximum see real neighbours.
const DENSE_SGB: &str = r#"
import sys, numpy as np, torch
sys.path.insert(0, sys.argv[1])
import network as net
pth, dump, out = sys.argv[2], sys.argv[3], sys.argv[4]
torch.set_num_threads(1)
sd = torch.load(pth, map_location="cpu", weights_only=True)["state_dict"]
cfg = net.variant("small-semkitti")
logit = np.load(dump + "/occ_logit.npy")
mask = logit > np.quantile(logit, 0.75)
x3d = torch.from_numpy(np.load(dump + "/x3d_bottleneck.npy"))
flat = torch.from_numpy(np.flatnonzero(mask))
Xh, Yh, Zh = cfg.half_grid
xyz = torch.stack([flat // (Yh * Zh), (flat // Zh) % Yh, flat % Zh], dim=1)
with torch.no_grad():
    y = net.sgb(net.StateDict(sd), cfg, x3d.reshape(x3d.shape[0], -1)[:, flat].t().contiguous(), xyz)
np.save(out + "/dense_seed_mask.npy", mask)
np.save(out + "/dense_sgb_out.npy", y.numpy())
"#;

#[test]
fn sgb_matches_the_reference_on_dense_seeds() {
    tch::set_num_threads(1);
    let fx = small();
    let out = fx.dump.parent().unwrap().join("dense-seeds");
    std::fs::create_dir_all(&out).unwrap();
    let scripts = reference_dir().join("released_sgn");
    run(Command::new(python())
        .args(["-c", DENSE_SGB])
        .arg(&scripts)
        .arg(&fx.pth)
        .arg(&fx.dump)
        .arg(&out));
    let mask = read(&out, "dense_seed_mask");
    let xyz = mask.nonzero();
    let x3d = read(&fx.dump, "x3d_bottleneck");
    let flat = mask.reshape([-1]).nonzero().reshape([-1]);
    let feats = x3d
        .reshape([x3d.size()[0], -1])
        .index_select(1, &flat)
        .tr()
        .contiguous();
    let vs = nn::VarStore::new(Device::Cpu);
    let sgb = Sgb::new(&sgb_path(&vs), &config("small")).unwrap();
    load_strict(&vs, &fx.weights);
    let y = tch::no_grad(|| sgb.forward(&feats, &xyz)).unwrap();
    let rel = relative_difference(&y, &read(&out, "dense_sgb_out"));
    eprintln!(
        "SGB (small, dense): {} seeds, max |diff| / max |ref| = {rel:.3e}",
        xyz.size()[0]
    );
    assert!(xyz.size()[0] >= 4000);
    assert!(
        rel <= TOL,
        "SGB on dense seeds differs by {rel:.3e} of the largest magnitude"
    );
}

#[test]
fn on_cuda_too_when_present() {
    if !tch::Cuda::is_available() {
        eprintln!("no CUDA device: skipped");
        return;
    }
    let fx = small();
    // TF32 may round the GEMMs on CUDA: a looser bound than the CPU's.
    let p = check_point_stage(fx, "small", Device::Cuda(0));
    let s = check_sgb(fx, "small", Device::Cuda(0));
    assert!(
        p <= 1e-4 && s <= 1e-4,
        "CUDA: point stage {p:.3e}, SGB {s:.3e}"
    );
}

/// Names and shapes of the variables built on a fresh store.
fn built(build: impl FnOnce(&nn::VarStore)) -> BTreeMap<String, Vec<i64>> {
    let vs = nn::VarStore::new(Device::Cpu);
    build(&vs);
    vs.variables()
        .into_iter()
        .map(|(n, t)| (n, t.size()))
        .collect()
}

#[test]
fn variables_are_exactly_the_released_keys_in_use() {
    let fx = small();
    let cfg = config("small");
    let stored: BTreeMap<String, Vec<i64>> = Tensor::read_safetensors(&fx.weights)
        .unwrap()
        .into_iter()
        .map(|(n, t)| (n, t.size()))
        .collect();
    let unused: Vec<&str> = UNUSED.iter().map(|(k, _)| *k).collect();
    let expected = |prefix: &str| -> BTreeMap<String, Vec<i64>> {
        stored
            .iter()
            .filter(|(n, _)| n.starts_with(&format!("{prefix}.")))
            .filter(|(n, _)| !n.ends_with(".num_batches_tracked") && !unused.contains(&n.as_str()))
            .map(|(n, s)| (n.clone(), s.clone()))
            .collect()
    };
    let point = built(|vs| {
        PointStage::new(&point_stage_path(vs), &cfg).unwrap();
    });
    let sgb = built(|vs| {
        Sgb::new(&sgb_path(vs), &cfg).unwrap();
    });
    assert_eq!(point, expected(POINT_STAGE));
    assert_eq!(sgb, expected(SGB));
    assert_eq!(point.len(), 53);
    assert_eq!(sgb.len(), 78);
    for k in point.keys().chain(sgb.keys()) {
        assert!(!k.contains("scale_selection"), "{k} is stored but unused");
    }
}

fn expect_err<T: std::fmt::Debug>(r: Result<T, ModelError>, needles: &[&str]) {
    let e = r.expect_err("must be refused").to_string();
    for n in needles {
        assert!(e.contains(n), "error `{e}` does not mention `{n}`");
    }
}

fn coords(rows: &[[i64; 3]]) -> Tensor {
    let flat: Vec<i64> = rows.iter().flatten().copied().collect();
    Tensor::from_slice(&flat).view([rows.len() as i64, 3])
}

fn zeros(rows: i64, c: i64, kind: Kind) -> Tensor {
    Tensor::zeros([rows, c], (kind, Device::Cpu))
}

#[test]
fn bad_point_stage_inputs_are_refused_by_name() {
    let vs = nn::VarStore::new(Device::Cpu);
    let stage = PointStage::new(&point_stage_path(&vs), &config("small")).unwrap();
    let good = coords(&[[0, 0, 0], [0, 0, 5], [3, 1, 2], [63, 63, 31]]);
    let f = zeros(4, 16, Kind::Float);
    assert_eq!(stage.forward(&good, &f).unwrap().size(), [64, 64, 32]);
    expect_err(
        stage.forward(&good, &zeros(4, 8, Kind::Float)),
        &["voxel_feats", "[4, 16]", "[4, 8]"],
    );
    expect_err(
        stage.forward(&good, &zeros(3, 16, Kind::Float)),
        &["voxel_feats", "[4, 16]"],
    );
    expect_err(
        stage.forward(&good, &zeros(4, 16, Kind::Double)),
        &["voxel_feats", "float32", "Double"],
    );
    expect_err(
        stage.forward(&good.to_kind(Kind::Float), &f),
        &["voxel_coords", "int64", "Float"],
    );
    expect_err(
        stage.forward(&good.view([4, 3, 1]), &f),
        &["voxel_coords", "[N, 3]"],
    );
    expect_err(
        stage.forward(
            &coords(&[[0, 0, 0], [3, 1, 2], [0, 0, 5], [63, 63, 31]]),
            &f,
        ),
        &["voxel_coords", "rows 1 [3, 1, 2] and 2 [0, 0, 5]", "sorted"],
    );
    expect_err(
        stage.forward(
            &coords(&[[0, 0, 0], [3, 1, 2], [3, 1, 2], [63, 63, 31]]),
            &f,
        ),
        &["voxel_coords", "duplicate voxel [3, 1, 2] at rows 1 and 2"],
    );
    expect_err(
        stage.forward(
            &coords(&[[0, 0, 0], [0, 0, 5], [3, 1, 2], [63, 64, 31]]),
            &f,
        ),
        &["voxel_coords", "y ranges over 0..=64", "64 x 64 x 32"],
    );
    expect_err(
        stage.forward(
            &coords(&[[0, 0, -1], [0, 0, 5], [3, 1, 2], [63, 63, 31]]),
            &f,
        ),
        &["voxel_coords", "z ranges over -1..=31"],
    );
}

#[test]
fn bad_sgb_inputs_are_refused_by_name() {
    let vs = nn::VarStore::new(Device::Cpu);
    let sgb = Sgb::new(&sgb_path(&vs), &config("small")).unwrap();
    let good = coords(&[[0, 0, 0], [0, 0, 1], [1, 0, 0], [31, 31, 15]]);
    let f = zeros(4, 128, Kind::Float);
    assert_eq!(sgb.forward(&f, &good).unwrap().size(), [4, 128]);
    expect_err(
        sgb.forward(&zeros(4, 64, Kind::Float), &good),
        &["seed_feats", "[4, 128]", "[4, 64]"],
    );
    expect_err(
        sgb.forward(&f.to_kind(Kind::Half), &good),
        &["seed_feats", "float32"],
    );
    expect_err(
        sgb.forward(&f, &good.to_kind(Kind::Double)),
        &["seed_xyz", "int64", "Double"],
    );
    expect_err(
        sgb.forward(&f, &good.to_kind(Kind::Int)),
        &["seed_xyz", "int64", "Int"],
    );
    // (z, y, x) instead of (x, y, z): the last seed's "z" is beyond the half grid's 16 ...
    expect_err(
        sgb.forward(
            &f,
            &coords(&[[0, 0, 0], [1, 0, 0], [0, 0, 1], [15, 31, 31]]),
        ),
        &["seed_xyz", "z ranges over 0..=31"],
    );
    // ... and inside it the flat order breaks
    expect_err(
        sgb.forward(
            &f,
            &coords(&[[0, 0, 0], [1, 0, 0], [0, 0, 1], [15, 15, 15]]),
        ),
        &[
            "seed_xyz",
            "rows 1 [1, 0, 0] and 2 [0, 0, 1] are out of order",
        ],
    );
    expect_err(
        sgb.forward(
            &f,
            &coords(&[[0, 0, 0], [0, 0, 1], [1, 0, 0], [31, 31, 16]]),
        ),
        &["seed_xyz", "z ranges over 0..=16", "32 x 32 x 16"],
    );
    expect_err(
        sgb.forward(
            &f,
            &coords(&[[0, 0, 0], [0, 0, 0], [1, 0, 0], [31, 31, 15]]),
        ),
        &["seed_xyz", "duplicate seed [0, 0, 0]"],
    );
}

#[test]
fn empty_inputs_give_empty_outputs() {
    let cfg = config("small");
    let vs = nn::VarStore::new(Device::Cpu);
    let stage = PointStage::new(&point_stage_path(&vs), &cfg).unwrap();
    let sgb = Sgb::new(&sgb_path(&vs), &cfg).unwrap();
    let none = Tensor::zeros([0, 3], (Kind::Int64, Device::Cpu));
    let occ = stage.forward(&none, &zeros(0, 16, Kind::Float)).unwrap();
    assert_eq!(occ.size(), [64, 64, 32]);
    assert_eq!(occ.abs().sum(Kind::Double).double_value(&[]), 0.0);
    assert_eq!(
        sgb.forward(&zeros(0, 128, Kind::Float), &none)
            .unwrap()
            .size(),
        [0, 128]
    );
    // one site: every neighbour missing, every cell a singleton
    let one = coords(&[[5, 6, 7]]);
    let occ = stage
        .forward(&one, &Tensor::ones([1, 16], (Kind::Float, Device::Cpu)))
        .unwrap();
    let v = occ.double_value(&[5, 6, 7]);
    assert!(v > 0.0 && v < 1.0 && occ.ne(0.0).sum(Kind::Int64).int64_value(&[]) == 1);
    assert_eq!(
        sgb.forward(&zeros(1, 128, Kind::Float), &coords(&[[3, 2, 1]]))
            .unwrap()
            .size(),
        [1, 128]
    );
}

/// The full-size variant against its reference (slow: a full-size reference forward).
#[test]
#[ignore]
fn full_size_matches_the_reference() {
    tch::set_num_threads(1);
    let fx = make_fixture("full");
    let p = check_point_stage(&fx, "full", Device::Cpu);
    let s = check_sgb(&fx, "full", Device::Cpu);
    assert!(
        p <= TOL && s <= TOL,
        "full size: point stage {p:.3e}, SGB {s:.3e}"
    );
}

/// User + system CPU seconds of this process so far (Linux `/proc/self/stat`, 100 ticks/s).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn timed<T>(what: &str, reps: usize, mut f: impl FnMut() -> T) {
    let _ = f();
    let (w0, c0) = (Instant::now(), cpu_seconds());
    for _ in 0..reps {
        let _ = f();
    }
    let wall = w0.elapsed().as_secs_f64() / reps as f64;
    let cpu = (cpu_seconds() - c0) / reps as f64;
    eprintln!(
        "{what}: {:.1} ms wall, {:.1} ms CPU per call",
        wall * 1e3,
        cpu * 1e3
    );
}

/// Surface-like synthetic sites: a ground height field over the whole (x, y) plane plus
/// vertical walls, the first `n` in flat order (a dense slab of the scene), sorted and
/// unique (x, y, z) on `grid`.
fn surface_sites(grid: [i64; 3], walls_every: i64, n: usize) -> Tensor {
    let [gx, gy, gz] = grid;
    let mut keys = Vec::new();
    for x in 0..gx {
        for y in 0..gy {
            let h = (gz / 4 + ((x / 7 + y / 11) % 3)).min(gz - 1);
            keys.push((x * gy + y) * gz + h);
            if x % walls_every == 0 && y % 2 == 0 {
                for z in h + 1..(h + gz / 3).min(gz) {
                    keys.push((x * gy + y) * gz + z);
                }
            }
        }
    }
    keys.sort_unstable();
    keys.dedup();
    keys.truncate(n);
    let k = Tensor::from_slice(&keys);
    Tensor::stack(
        &[
            k.divide_scalar_mode(gy * gz, "floor"),
            k.divide_scalar_mode(gz, "floor").remainder(gy),
            k.remainder(gz),
        ],
        1,
    )
}

/// CPU timings at the small fixture's sizes and at full-size site counts (random weights;
/// printed, never asserted). `cargo test --release -p proood-model --test released_sparse
/// -- --ignored --nocapture timings`.
#[test]
#[ignore]
fn timings() {
    let threads: i32 = std::env::var("PROOOD_TIMING_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    tch::set_num_threads(threads);
    eprintln!("libtorch threads: {threads}");
    for (variant, label) in [("small", [64, 64, 32]), ("full", [256, 256, 32])] {
        let cfg = config(variant);
        let vs = nn::VarStore::new(Device::Cpu);
        let stage = PointStage::new(&point_stage_path(&vs), &cfg).unwrap();
        let sgb = Sgb::new(&sgb_path(&vs), &cfg).unwrap();
        let half = cfg.feature_grid();
        let cases: Vec<(usize, usize)> = if variant == "small" {
            vec![(1858, 111)]
        } else {
            vec![(100_000, 5_000), (100_000, 20_000)]
        };
        for (v, s) in cases {
            let vc = surface_sites(label, 3, v);
            let vf = Tensor::randn([vc.size()[0], 16], (Kind::Float, Device::Cpu));
            let sc = surface_sites(half, 2, s);
            let sf = Tensor::randn([sc.size()[0], 128], (Kind::Float, Device::Cpu));
            let reps = if variant == "small" { 10 } else { 3 };
            tch::no_grad(|| {
                timed(
                    &format!("point stage {variant}, {} voxels", vc.size()[0]),
                    reps,
                    || stage.forward(&vc, &vf).unwrap(),
                );
                timed(
                    &format!("SGB {variant}, {} seeds", sc.size()[0]),
                    reps,
                    || sgb.forward(&sf, &sc).unwrap(),
                );
            });
        }
    }
}
