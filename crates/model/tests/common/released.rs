//! The released network's small reference fixture, shared by the tests that compare the
//! released parts with the plain-PyTorch reference (`scripts/reference/released_sgn/`): a
//! seeded stand-in checkpoint (`make_checkpoint.py --calib-variant small`), one synthetic
//! frame at the small size (`synthetic_frame.py`), the reference's forward on it with one
//! thread (`run_reference.py --heads aux`, every stage dumped as `.npy`), and the checkpoint
//! as `read_pth.py` (the reader `proood model import` runs) writes it.
//!
//! It is made once (about a minute) under the test target's temporary directory, in a folder
//! named by a hash of the reference scripts and the reader (a changed script makes a new
//! fixture; older ones are removed). The `.pth` is kept: the import tests read it. Included by
//! path from the product's tests too (with `reference.rs` beside it as `reference`).
#![allow(dead_code)]

use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proood_model::released::{Calibration, READ_PTH_PY};
use tch::Tensor;

pub use super::reference::run_python;
use super::reference::{reference_dir, run_reference};

/// The files of a fixture.
#[derive(Debug)]
pub struct Fixture {
    /// The seeded checkpoint in the released (mmcv) format.
    pub pth: PathBuf,
    /// The same tensors as `read_pth.py` writes them (plain safetensors, released names).
    pub raw: PathBuf,
    /// The frame's camera-2 image (PNG) and the same pixels as uint8 [H, W, 3] `.npy`.
    pub png: PathBuf,
    /// See `png`.
    pub image: PathBuf,
    /// The frame's depth map, float32 [H, W] `.npy`.
    pub depth: PathBuf,
    /// The frame's KITTI `calib.txt`.
    pub calib: PathBuf,
    /// The reference forward's dump (`<name>.npy` per stage, `manifest.json`).
    pub dump: PathBuf,
}

/// The small fixture (the reference run with one thread), made on first use.
pub fn small() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| make("small", &["--threads", "1"]))
}

/// The fixture of the reference's `size` (`small`, `full`) in `released-<size>-<hash>`, made
/// unless it is there; `reference_args` go to `run_reference.py` as well.
pub fn make(size: &str, reference_args: &[&str]) -> Fixture {
    let dir = cached_dir(&format!("released-{size}"), "");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let fx = Fixture {
        pth: dir.join("ckpt.pth"),
        raw: dir.join("ckpt.raw.safetensors"),
        png: dir.join("frame/image_2/000000.png"),
        image: dir.join("image.npy"),
        depth: dir.join("frame/depth/000000.npy"),
        calib: dir.join("frame/calib.txt"),
        dump: dir.join("dump"),
    };
    if dir.join("fixture.done").exists() {
        return fx;
    }
    let t0 = std::time::Instant::now();
    let part = dir.join("ckpt.part.pth");
    run_reference(
        "released_sgn/make_checkpoint.py",
        &[&s(&part), "--calib-variant", "small"],
    );
    std::fs::rename(&part, &fx.pth).unwrap();
    run_reference(
        "released_sgn/synthetic_frame.py",
        &[&s(&dir.join("frame")), "--size", size],
    );
    let (pth, png, depth, calib, dump) = (
        s(&fx.pth),
        s(&fx.png),
        s(&fx.depth),
        s(&fx.calib),
        s(&fx.dump),
    );
    let mut args = vec![
        "--checkpoint",
        &pth,
        "--image",
        &png,
        "--depth",
        &depth,
        "--calib",
        &calib,
        "--variant",
        size,
        "--out",
        &dump,
    ];
    args.extend_from_slice(reference_args);
    run_reference("released_sgn/run_reference.py", &args);
    let reader = dir.join("read_pth.py");
    std::fs::write(&reader, READ_PTH_PY).unwrap();
    run_python(&[&s(&reader), &s(&fx.pth), &s(&fx.raw)]);
    // The PNG as uint8 [H, W, 3], decoded by the reference's own codec.
    let code = format!(
        "import sys, numpy as np; sys.path.insert(0, {:?}); import synthetic_frame as sf; np.save({:?}, sf.read_image({:?}))",
        s(&reference_dir().join("released_sgn")),
        s(&fx.image),
        s(&fx.png)
    );
    run_python(&["-c", &code]);
    std::fs::write(dir.join("fixture.done"), "").unwrap();
    eprintln!(
        "released {size} fixture made in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    fx
}

/// A folder under the test target's temporary directory named `<prefix>-<hash>`, the hash
/// over the released reference scripts, the reader and `extra` (what else the fixture is
/// made with); folders of other hashes are removed. `PROOOD_RELEASED_FIXTURE` names another
/// parent folder.
pub fn cached_dir(prefix: &str, extra: &str) -> PathBuf {
    let scripts = reference_dir().join("released_sgn");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&scripts)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "py"))
        .collect();
    names.sort();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for n in &names {
        std::fs::read(n).unwrap().hash(&mut h);
    }
    READ_PTH_PY.hash(&mut h);
    extra.hash(&mut h);
    let name = format!("{prefix}-{:016x}", h.finish());
    let root = std::env::var_os("PROOOD_RELEASED_FIXTURE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_TARGET_TMPDIR")));
    std::fs::create_dir_all(&root).unwrap();
    for e in std::fs::read_dir(&root).into_iter().flatten().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with(&format!("{prefix}-")) && n != name {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// P0, P2 and Tr of a KITTI calib.txt.
pub fn read_calib(path: &Path) -> Calibration {
    let text = std::fs::read_to_string(path).unwrap();
    let get = |key: &str| -> [[f64; 4]; 3] {
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("{key}:")))
            .unwrap_or_else(|| panic!("{}: {key} missing", path.display()));
        let v: Vec<f64> = line
            .split_once(':')
            .unwrap()
            .1
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        assert_eq!(v.len(), 12, "{key}");
        std::array::from_fn(|r| std::array::from_fn(|c| v[4 * r + c]))
    };
    Calibration {
        p0: get("P0"),
        p2: get("P2"),
        tr: get("Tr"),
    }
}

/// `<dir>/<name>.npy`.
pub fn npy(dir: &Path, name: &str) -> Tensor {
    let p = dir.join(format!("{name}.npy"));
    Tensor::read_npy(&p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()))
}
