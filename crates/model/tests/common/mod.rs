//! Helpers shared by the integration tests: the reference interpreter, temporary directories,
//! tensor comparisons and small model configs.
#![allow(dead_code)]

pub mod reference;
pub mod released;

#[allow(unused_imports)]
pub use reference::{python, reference_dir, run_reference};

use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use proood_model::ModelConfig;
use tch::{Kind, Tensor};

/// Writes a tensor as float32 .npy.
pub fn write_npy(t: &Tensor, path: &Path) {
    t.to_kind(Kind::Float).contiguous().write_npy(path).unwrap();
}

/// Reads a .npy as float64.
pub fn read_npy(path: &Path) -> Tensor {
    Tensor::read_npy(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
        .to_kind(Kind::Double)
}

/// Largest absolute difference.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size(), "shape mismatch");
    (a.to_kind(Kind::Double) - b.to_kind(Kind::Double))
        .abs()
        .max()
        .double_value(&[])
}

/// `tiny` on a small grid (label 32x32x4 of 0.8 m voxels in front of the camera, features
/// 16x16x2) with fast prototype maturity and permissive PGTM thresholds.
pub fn small_tiny() -> ModelConfig {
    let mut c = ModelConfig::tiny().with_grids([32, 32, 4], [16, 16, 2]);
    c.voxel_size = 0.8;
    c.grid_origin = [0.0, -12.8, -2.0];
    c.prototypes.min_initialised_ratio = 0.3;
    c.prototypes.ema_start_step = 0;
    c.prototypes.warmup_steps = 1;
    c.prototypes.min_voxels = 2;
    c.refine.topk_ratio = 0.2;
    c.refine.eta = -1.0;
    c.refine.delta = 0.0;
    c
}

static RNG: Mutex<()> = Mutex::new(());

/// Serialises the tests of one binary that draw from libtorch's global RNG (tests run on
/// parallel threads; `tch::manual_seed` is process-wide).
pub fn rng_lock() -> MutexGuard<'static, ()> {
    RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// Adds a variable with a dotted name (`a.b.c`) to a var store.
pub fn add_named(vs: &tch::nn::VarStore, name: &str, t: Tensor) {
    let parts: Vec<&str> = name.split('.').collect();
    let mut p = vs.root();
    for c in &parts[..parts.len() - 1] {
        p = p / *c;
    }
    let _ = p.add(parts[parts.len() - 1], t, false);
}
