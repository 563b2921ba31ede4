//! Shared fixture of the pipeline end-to-end tests (`tests/pipeline.rs`): a small synthetic
//! dataset (`proood synth`: 64x64x8 grid of 0.8 m voxels, at which the metrics' 0.8/1.0/1.2 m
//! radii become 1/2/3 voxels; 160x48 images; sequence 07 with planted anomalies, 00 without;
//! 09 and 10 are longer sequences made by repeating 07's frames), a `tiny` checkpoint at that
//! grid trained for a few steps (so PGSI and EchoOOD's global cue run with mature prototypes,
//! and outputs vary per voxel), and helpers to run `proood`, compare output trees and watch
//! processes.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard, OnceLock};

use proood_formats::dataset::Dataset;
use proood_model::{ModelConfig, ModuleSwitches, ProoodModel};
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor};

/// The binary under test.
pub const PROOOD: &str = env!("CARGO_BIN_EXE_proood");

/// Tests that run pipelines take turns (each run is seven processes on a 2-core machine).
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A scratch folder for one test, emptied first.
pub fn scratch(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("pipeline-e2e")
        .join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// The fixture: dataset root and checkpoint.
pub struct Fixture {
    pub data: PathBuf,
    pub model: PathBuf,
}

/// Runs `proood ARGS`, returning its output.
pub fn proood(args: &[&str]) -> Output {
    Command::new(PROOOD)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running {PROOOD}: {e}"))
}

/// Runs `proood ARGS` and panics with its output unless it succeeds.
pub fn proood_ok(args: &[&str]) -> Output {
    let out = proood(args);
    assert!(
        out.status.success(),
        "proood {} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The shared fixture, built once per test binary.
pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = scratch("fixture");
        let data = dir.join("data");
        proood_ok(&[
            "synth",
            "--out",
            data.to_str().unwrap(),
            "--sequences",
            "00,07",
            "--ood-sequences",
            "07",
            "--frames",
            "3",
            "--grid",
            "64,64,8",
            "--image",
            "160x48",
        ]);
        repeat_sequence(&data, "07", "09", 12);
        repeat_sequence(&data, "07", "10", 40);
        let model = dir.join("tiny-32.safetensors");
        make_checkpoint(&data, &model);
        Fixture { data, model }
    })
}

/// A `tiny` checkpoint at the dataset's grid, trained for a few steps on sequences 00 and 07
/// (OOD voxels ignored), with every prototype gate at 0 so the prototypes are used: its
/// predictions and OOD scores vary from voxel to voxel, so byte-identity is a strong check.
/// `proood infer --threads 1` of sequence `seq` of `data` with `model` into `out` (the
/// reference the pipeline's outputs are compared with).
pub fn infer_one_thread(data: &Path, model: &Path, seq: &str, out: &Path) {
    proood_ok(&[
        "infer",
        "--data",
        data.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--sequences",
        seq,
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "1",
    ]);
}

pub fn make_checkpoint(data: &Path, out: &Path) {
    make_checkpoint_with(data, out, |_| {});
}

/// [`make_checkpoint`] with the config changed by `configure` before the model is built.
pub fn make_checkpoint_with(data: &Path, out: &Path, configure: impl FnOnce(&mut ModelConfig)) {
    let dataset = Dataset::from_file(&data.join("dataset.toml")).unwrap();
    let label = dataset.grid.dims.map(|d| d as i64);
    let feature = label.map(|d| d / 2);
    let mut c = ModelConfig::tiny()
        .with_grids(label, feature)
        .with_modules(ModuleSwitches::ALL);
    c.num_classes = dataset.num_classes() as i64;
    c.tail_classes = dataset.tail_ids().into_iter().map(i64::from).collect();
    c.voxel_size = f64::from(dataset.grid.voxel_size);
    c.grid_origin = dataset.grid.origin.map(f64::from);
    c.prototypes.ema_start_step = 0;
    c.prototypes.warmup_steps = 0;
    c.prototypes.min_initialised_ratio = 0.0;
    c.prototypes.min_quality = 0.0;
    configure(&mut c);
    c.validate().unwrap();
    tch::manual_seed(7);
    tch::set_num_threads(2);
    let mut m = ProoodModel::new(&c, Device::Cpu).unwrap();
    let mut opt = tch::nn::AdamW::default()
        .build(m.var_store(), 5e-3)
        .unwrap();
    let readers: Vec<_> = ["00", "07"]
        .iter()
        .map(|s| proood_formats::sequence::SequenceReader::open(data, &dataset, s).unwrap())
        .collect();
    for step in 0..12 {
        let reader = &readers[step % 2];
        let frame =
            proood_train::frames::load_frame(reader, reader.frames()[step / 2 % 3], true).unwrap();
        let gt = frame.gt.clone().expect("every synthetic frame has GT");
        let labels = Tensor::from_slice(&gt).view(label);
        // OOD ids (>= K) are not training classes: ignore them.
        let labels = labels
            .where_scalarother(&labels.lt(c.num_classes), 255)
            .to_kind(Kind::Uint8);
        let batch = proood_model::TrainBatch {
            inputs: proood_train::frames::frame_inputs(&frame, Device::Cpu).unwrap(),
            labels,
        };
        let (_, losses) = m.forward_train(&batch).unwrap();
        opt.backward_step(&losses.total);
    }
    m.save(out).unwrap();
}

/// Every file under `root` (relative path -> bytes), skipping hidden files and folders.
pub fn tree(root: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                continue;
            }
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

/// The per-frame outputs (`sequences/...`) of a run folder.
pub fn frame_outputs(root: &Path) -> BTreeMap<String, Vec<u8>> {
    tree(&root.join("sequences"))
}

/// Asserts two output trees hold the same files with the same bytes.
pub fn assert_same_files(a: &BTreeMap<String, Vec<u8>>, b: &BTreeMap<String, Vec<u8>>, what: &str) {
    let ka: Vec<&String> = a.keys().collect();
    let kb: Vec<&String> = b.keys().collect();
    assert_eq!(ka, kb, "{what}: different file lists");
    for (k, v) in a {
        assert!(
            v == &b[k],
            "{what}: {k} differs ({} vs {} bytes)",
            v.len(),
            b[k].len()
        );
    }
}

/// report.json without its `run` section (timings and mode differ by design).
pub fn report_metrics(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json"))
        .unwrap_or_else(|e| panic!("{}/report.json: {e}", dir.display()));
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v.as_object_mut().unwrap().remove("run");
    v
}

/// report.json's `run` section.
pub fn report_run(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["run"].clone()
}

/// Makes a sequence `to` of `n` frames by repeating the frames of sequence `from`
/// (images, depth maps, ground truth), to get long runs without rendering.
pub fn repeat_sequence(data: &Path, from: &str, to: &str, n: u32) {
    let src_frames = 3;
    let copy = |a: PathBuf, b: PathBuf| {
        std::fs::create_dir_all(b.parent().unwrap()).unwrap();
        std::fs::copy(&a, &b).unwrap_or_else(|e| panic!("copy {}: {e}", a.display()));
    };
    let seq = |s: &str| data.join("sequences").join(s);
    std::fs::create_dir_all(seq(to)).unwrap();
    for f in ["calib.txt", "poses.txt"] {
        copy(seq(from).join(f), seq(to).join(f));
    }
    for i in 0..n {
        let (a, b) = (format!("{:06}", i % src_frames), format!("{i:06}"));
        copy(
            seq(from).join("image_2").join(format!("{a}.png")),
            seq(to).join("image_2").join(format!("{b}.png")),
        );
        copy(
            data.join("depth/sequences")
                .join(from)
                .join(format!("{a}.npy")),
            data.join("depth/sequences")
                .join(to)
                .join(format!("{b}.npy")),
        );
        copy(
            data.join("labels").join(from).join(format!("{a}_1_1.npy")),
            data.join("labels").join(to).join(format!("{b}_1_1.npy")),
        );
    }
}

/// Whether process `pid` still exists (a zombie counts as gone).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// The shared-memory files of a run id (none must be left after a run).
pub fn shm_files_of(run_id: &str) -> Vec<PathBuf> {
    let paths = proood_runtime::transport::shm::RunPaths::new(run_id).unwrap();
    let mut files = paths.shm_files();
    if paths.root_dir.exists() {
        files.push(paths.root_dir.clone());
    }
    files
}

/// Every file under `root`, hidden ones included, is whole: no temporary file left, every
/// `.label` of the `grid`'s size (u16 per voxel), every `.npy` parses with the grid's shape,
/// every JSON parses. `what` names the case in the failure messages.
pub fn assert_outputs_whole(root: &Path, grid: [usize; 3], what: &str) {
    fn walk(dir: &Path, files: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, files);
            } else {
                files.push(p);
            }
        }
    }
    let voxels: usize = grid.iter().product();
    let mut files = Vec::new();
    walk(root, &mut files);
    for p in files {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            !name.contains(".tmp"),
            "{what}: temporary file left behind: {}",
            p.display()
        );
        match p.extension().and_then(std::ffi::OsStr::to_str) {
            Some("label") => assert_eq!(
                std::fs::metadata(&p).unwrap().len() as usize,
                voxels * 2,
                "{what}: {} is partial",
                p.display()
            ),
            Some("npy") => {
                let f = proood_formats::npy::NpyFile::open(&p)
                    .unwrap_or_else(|e| panic!("{what}: {} is not a whole .npy: {e}", p.display()));
                assert_eq!(f.shape(), grid.as_slice(), "{what}: {}", p.display());
            }
            Some("json") => {
                let text = std::fs::read_to_string(&p).unwrap();
                serde_json::from_str::<serde_json::Value>(&text)
                    .unwrap_or_else(|e| panic!("{what}: {} is not whole JSON: {e}", p.display()));
            }
            _ => {}
        }
    }
}

/// Copies the folder `from` to `to`, recursively (to build broken variants of the fixture).
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}
