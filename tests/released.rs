//! The released ProOOD-SGN through the product, at the small test size
//! (`proood-sgn-small`: 64 x 64 x 32 label grid, 96 x 320 crop): a seeded mmcv-style
//! checkpoint with the released keys and layouts (`scripts/reference/released_sgn/`) is
//! imported with `proood model import`, then run by `proood infer` and the seven-process
//! pipeline on one frame, and compared with the plain-PyTorch reference of the released
//! forward on the same inputs. Also: what `proood model import` refuses.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use proood_formats::dataset::Dataset;
use proood_formats::npy::read_npy;

#[path = "../crates/model/tests/common/reference.rs"]
mod reference;
#[path = "../crates/model/tests/common/released.rs"]
mod released_fixture;

const PROOOD: &str = env!("CARGO_BIN_EXE_proood");

/// Predictions must agree on this share of voxels (seeds whose occupancy logit is within
/// float noise of 0 may flip, and with them the voxels near them).
const MIN_PRED_AGREEMENT: f64 = 0.999;
/// Largest difference of the OOD map (in [0, 1]; EchoOOD follows the released step in
/// float32, about 2e-6 apart here).
const OOD_TOL: f32 = 1e-4;

fn python() -> Command {
    Command::new(reference::python())
}

fn run_ok(mut cmd: Command, what: &str) -> Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn proood(args: &[&str]) -> Output {
    Command::new(PROOOD)
        .args(args)
        .output()
        .expect("spawn proood")
}

fn proood_ok(args: &[&str]) -> Output {
    let mut cmd = Command::new(PROOOD);
    cmd.args(args);
    run_ok(cmd, &format!("proood {}", args.join(" ")))
}

/// Runs `proood ARGS` expecting a clean failure; returns stderr.
fn proood_err(args: &[&str]) -> String {
    let out = proood(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "proood {} should have failed:\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
        "a panic instead of an error:\n{err}"
    );
    err
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The fixture: the reference's checkpoint, frame and dumps, a dataset root holding the frame
/// (sequence 00, frame 0, ground truth = the reference's prediction with a planted OOD block),
/// and the imported checkpoint.
struct Fixture {
    dir: PathBuf,
    pth: PathBuf,
    dump: PathBuf,
    data: PathBuf,
    model: PathBuf,
}

/// The small grid's descriptor: the synthetic benchmark's classes and OOD id, the
/// `proood-sgn-small` grid.
const DATASET_TOML: &str = "extends = \"synthetic\"\nname = \"released-small\"\n\n[grid]\ndims = [64, 64, 32]\nvoxel_size = 0.2\norigin = [0.0, -6.4, -2.0]\n\n[layout]\nimage_size = [330, 100]\n";

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("released-e2e");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let small = released_fixture::small();
        let (pth, dump) = (small.pth.clone(), small.dump.clone());
        let (png, depth, calib) = (&small.png, &small.depth, &small.calib);

        let data = dir.join("data");
        let seq = data.join("sequences/00");
        std::fs::create_dir_all(seq.join("image_2")).unwrap();
        std::fs::create_dir_all(data.join("depth/sequences/00")).unwrap();
        std::fs::create_dir_all(data.join("labels/00")).unwrap();
        std::fs::write(data.join("dataset.toml"), DATASET_TOML).unwrap();
        std::fs::copy(png, seq.join("image_2/000000.png")).unwrap();
        std::fs::copy(calib, seq.join("calib.txt")).unwrap();
        std::fs::write(seq.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        std::fs::copy(depth, data.join("depth/sequences/00/000000.npy")).unwrap();
        // Ground truth: the reference's prediction, with an OOD block (id 20) in front of
        // the camera, so that every metric has something to count.
        let mut gt: Vec<u8> = read_npy(&dump.join("pred.npy"), Some(&[64, 64, 32])).unwrap();
        for x in 20..26 {
            for y in 29..35 {
                for z in 8..14 {
                    gt[(x * 64 + y) * 32 + z] = 20;
                }
            }
        }
        proood_formats::npy::write_npy(&data.join("labels/00/000000_1_1.npy"), &[64, 64, 32], &gt)
            .unwrap();

        let model = dir.join("proood_sgn_small.safetensors");
        proood_ok(&[
            "model",
            "import",
            "--from",
            s(&pth),
            "--config",
            "proood-sgn-small",
            "--out",
            s(&model),
        ]);
        Fixture {
            dir,
            pth,
            dump,
            data,
            model,
        }
    })
}

/// A fresh folder under the fixture's.
fn scratch(f: &Fixture, name: &str) -> PathBuf {
    let d = f.dir.join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `proood infer` (or `run` with a transport) of sequence 00 with the imported model.
fn run_args<'a>(
    f: &'a Fixture,
    command: &'a str,
    out: &'a Path,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        command,
        "--data",
        s(&f.data),
        "--sequences",
        "00",
        "--model",
        s(&f.model),
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    args
}

fn read_file(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn imported_checkpoint_through_infer_equals_the_released_forward() {
    let f = fixture();
    let out = scratch(f, "infer");
    proood_ok(&run_args(f, "infer", &out, &["--threads", "1"]));
    let dataset = Dataset::from_file(&f.data.join("dataset.toml")).unwrap();

    let raw = read_file(&out.join("sequences/00/predictions/000000.label"));
    let pred: Vec<u8> = raw
        .chunks_exact(2)
        .map(|c| dataset.raw_to_train(u16::from_le_bytes([c[0], c[1]])))
        .collect();
    let want: Vec<u8> = read_npy(&f.dump.join("pred.npy"), Some(&[64, 64, 32])).unwrap();
    let agree = pred.iter().zip(&want).filter(|(a, b)| a == b).count() as f64 / want.len() as f64;
    assert!(
        agree >= MIN_PRED_AGREEMENT,
        "predictions agree on {:.4} % of voxels",
        100.0 * agree
    );

    let ood: Vec<f32> = read_npy(
        &out.join("sequences/00/ood/000000.npy"),
        Some(&[64, 64, 32]),
    )
    .unwrap();
    let want: Vec<f32> = read_npy(&f.dump.join("echo_ood.npy"), Some(&[64, 64, 32])).unwrap();
    let worst = ood
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!("EchoOOD: largest difference to the reference {worst:.2e}");
    assert!(worst <= OOD_TOL, "EchoOOD differs by up to {worst}");
    let spread = want.iter().cloned().fold(f32::MIN, f32::max)
        - want.iter().cloned().fold(f32::MAX, f32::min);
    assert!(
        spread > 0.1,
        "the reference's OOD map is flat ({spread}): the comparison would prove nothing"
    );

    let report: serde_json::Value =
        serde_json::from_slice(&read_file(&out.join("report.json"))).unwrap();
    assert_eq!(report["run"]["frames_written"], 1);
    assert!(
        report["ood"]["auroc"].as_f64().is_some(),
        "AuROC over the planted block: {}",
        report["ood"]
    );
}

#[test]
fn the_seven_processes_inproc_and_infer_give_the_same_bytes_with_candidates_previews_and_mcap() {
    let f = fixture();
    let infer = scratch(f, "same-infer");
    let mcap = infer.join("run.mcap");
    proood_ok(&run_args(
        f,
        "infer",
        &infer,
        &["--threads", "1", "--previews", "--mcap", s(&mcap)],
    ));
    for transport in ["shm", "inproc"] {
        let out = scratch(f, &format!("same-{transport}"));
        let mcap = out.join("run.mcap");
        proood_ok(&run_args(
            f,
            "run",
            &out,
            &["--transport", transport, "--previews", "--mcap", s(&mcap)],
        ));
        for file in [
            "predictions/000000.label",
            "ood/000000.npy",
            "candidates/000000.json",
        ] {
            let a = read_file(&infer.join("sequences/00").join(file));
            let b = read_file(&out.join("sequences/00").join(file));
            assert!(a == b, "{file}: {transport} differs from infer");
        }
        assert!(
            out.join("previews/00")
                .read_dir()
                .map(|mut d| d.next().is_some())
                .unwrap_or(false),
            "{transport}: no preview"
        );
        assert!(mcap.is_file(), "{transport}: no MCAP");
    }
    // The scores and the metrics of the run, again from the written files.
    let eval = proood_ok(&[
        "eval",
        "--gt",
        s(&f.data),
        "--sequences",
        "00",
        "--pred",
        s(&infer),
    ]);
    assert!(
        String::from_utf8_lossy(&eval.stdout).contains("mIoU"),
        "{}",
        String::from_utf8_lossy(&eval.stdout)
    );
}

#[test]
fn model_info_names_the_released_source_and_its_sha256() {
    let f = fixture();
    let info = proood_ok(&["model", "info", s(&f.model)]);
    let text = String::from_utf8_lossy(&info.stdout);
    let by_flag = proood_ok(&["model", "info", "--config", s(&f.model)]);
    assert_eq!(
        by_flag.stdout, info.stdout,
        "the positional and the flag differ"
    );
    let sha = python()
        .args([
            "-c",
            "import hashlib,sys; print(hashlib.sha256(open(sys.argv[1],'rb').read()).hexdigest())",
            s(&f.pth),
        ])
        .output()
        .expect("python sha256");
    let sha = String::from_utf8_lossy(&sha.stdout).trim().to_owned();
    assert_eq!(sha.len(), 64);
    assert!(
        text.contains("released ProOOD-SGN") && text.contains("proood-sgn-small"),
        "{text}"
    );
    assert!(
        text.contains(&*f.pth.file_name().unwrap().to_string_lossy()) && text.contains(&sha),
        "{text}"
    );
    assert!(text.contains("`pts_bbox_head.sgb`"), "{text}");
}

/// Imports `pth` into `dir` expecting a refusal that names every `needle`; nothing may be
/// written.
fn refused(dir: &Path, pth: &Path, config: Option<&str>, needles: &[&str]) {
    let out = dir.join(format!(
        "{}.safetensors",
        pth.file_stem().unwrap().to_string_lossy()
    ));
    let mut args = vec!["model", "import", "--from", s(pth), "--out", s(&out)];
    if let Some(c) = config {
        args.extend(["--config", c]);
    }
    let err = proood_err(&args);
    for n in needles {
        assert!(
            err.contains(n),
            "the refusal of {} does not name {n:?}:\n{err}",
            pth.display()
        );
    }
    assert!(
        !out.exists(),
        "{} was written although the import failed",
        out.display()
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

fn corrupt(f: &Fixture, dir: &Path, mode: &str) -> PathBuf {
    let dst = dir.join(format!("{mode}.pth"));
    reference::run_reference(
        "released_sgn/make_checkpoint.py",
        &["--corrupt", mode, s(&f.pth), s(&dst)],
    );
    dst
}

#[test]
fn import_refuses_truncated_foreign_and_mismatched_checkpoints_and_writes_nothing() {
    let f = fixture();
    let dir = scratch(f, "refusals");
    refused(
        &dir,
        &corrupt(f, &dir, "truncated-file"),
        Some("proood-sgn-small"),
        &["truncated-file.pth", "not a readable PyTorch checkpoint"],
    );
    refused(
        &dir,
        &corrupt(f, &dir, "no-state-dict"),
        Some("proood-sgn-small"),
        &["no 'state_dict'"],
    );
    refused(
        &dir,
        &corrupt(f, &dir, "drop-key"),
        Some("proood-sgn-small"),
        &["missing: pts_bbox_head.sdb.conv_in.weight"],
    );
    refused(
        &dir,
        &corrupt(f, &dir, "extra-key"),
        Some("proood-sgn-small"),
        &["unexpected: pts_bbox_head.unexpected.weight"],
    );
    refused(
        &dir,
        &corrupt(f, &dir, "wrong-shape"),
        Some("proood-sgn-small"),
        &["mis-shaped: pts_bbox_head.sdb.conv_in.weight"],
    );
    refused(
        &dir,
        &corrupt(f, &dir, "wrong-dtype"),
        Some("proood-sgn-small"),
        &["pts_bbox_head.sdb.conv_in.weight", "float64"],
    );
    refused(
        &dir,
        &corrupt(f, &dir, "wrong-classes"),
        None,
        &["21 classes"],
    );
    // The 20-class file under the 19-class config: the class count and the preset that fits.
    refused(
        &dir,
        &f.pth,
        Some("proood-sgn-kitti360-small"),
        &["20 classes", "--config proood-sgn"],
    );
    // Random bytes.
    let random = dir.join("random.pth");
    std::fs::write(
        &random,
        (0..4096u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    refused(
        &dir,
        &random,
        Some("proood-sgn-small"),
        &["random.pth", "not a readable PyTorch checkpoint"],
    );
    // Another network's checkpoint (an mmdet3d detector's keys).
    let foreign = dir.join("voxdet.pth");
    let mut cmd = python();
    cmd.args([
        "-c",
        "import sys, torch; torch.save({'meta': {'config': 'VoxDet'}, 'state_dict': {'backbone.conv1.weight': torch.zeros(64, 3, 7, 7), 'voxel_head.cls.weight': torch.zeros(10, 256), 'voxel_head.cls.bias': torch.zeros(10)}}, sys.argv[1])",
        s(&foreign),
    ]);
    run_ok(cmd, "write a foreign checkpoint");
    refused(
        &dir,
        &foreign,
        None,
        &["voxdet.pth", "not a released ProOOD-SGN checkpoint"],
    );
    refused(
        &dir,
        &foreign,
        Some("proood-sgn-small"),
        &[
            "not a released ProOOD-SGN checkpoint: 0 of the",
            "backbone.conv1.weight",
            "unexpected: voxel_head.cls.weight",
        ],
    );
}

/// Copies the fixture's data root, its image cut to `w` x `h` (dataset.toml's image size too).
fn data_with_image(f: &Fixture, dir: &Path, w: usize, h: usize) -> PathBuf {
    let data = dir.join("data");
    for sub in ["sequences/00/image_2", "depth/sequences/00", "labels/00"] {
        std::fs::create_dir_all(data.join(sub)).unwrap();
    }
    for file in [
        "sequences/00/calib.txt",
        "sequences/00/poses.txt",
        "depth/sequences/00/000000.npy",
        "labels/00/000000_1_1.npy",
    ] {
        std::fs::copy(f.data.join(file), data.join(file)).unwrap();
    }
    std::fs::write(
        data.join("dataset.toml"),
        DATASET_TOML.replace(
            "image_size = [330, 100]",
            &format!("image_size = [{w}, {h}]"),
        ),
    )
    .unwrap();
    let code = format!(
        "import sys; sys.path.insert(0, {:?}); import synthetic_frame as sf; sf.write_png({:?}, sf.read_png({:?})[:{h}, :{w}])",
        s(&reference::reference_dir().join("released_sgn")),
        s(&data.join("sequences/00/image_2/000000.png")),
        s(&f.data.join("sequences/00/image_2/000000.png")),
    );
    let mut cmd = python();
    cmd.args(["-c", &code]);
    run_ok(cmd, "cut the image");
    data
}

#[test]
fn images_smaller_than_the_released_crop_are_refused_before_any_process_starts() {
    let f = fixture();
    let dir = scratch(f, "small-image");
    let data = data_with_image(f, &dir, 300, 100);
    let out = dir.join("out");
    for command in ["run", "infer"] {
        let err = proood_err(&[
            command,
            "--data",
            s(&data),
            "--sequences",
            "00",
            "--model",
            s(&f.model),
            "--out",
            s(&out),
        ]);
        for needle in ["320 x 96", "300 x 100", "sequence 00", "proood-sgn-small"] {
            assert!(
                err.contains(needle),
                "{command}: the refusal does not name {needle:?}:\n{err}"
            );
        }
        assert!(
            !out.join("report.json").exists(),
            "{command}: a report was written"
        );
    }
}

fn as_strs(a: &[String]) -> Vec<&str> {
    a.iter().map(String::as_str).collect()
}

#[test]
fn released_point_files_give_the_maps_of_the_depth_they_were_made_from() {
    let f = fixture();
    let dir = scratch(f, "points");
    let data = data_with_image(f, &dir, 330, 100);
    // The reference's pseudo-LiDAR of the frame's depth map, as the released preprocessing
    // writes it (float32 x, y, z, 1), and no depth map beside it.
    let xyz: Vec<f32> = read_npy(&f.dump.join("points.npy"), None).unwrap();
    let bin: Vec<u8> = xyz
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 1.0])
        .flat_map(f32::to_le_bytes)
        .collect();
    let points_dir = data.join("sequences_msnet3d_lidar/sequences/00");
    std::fs::create_dir_all(&points_dir).unwrap();
    std::fs::write(points_dir.join("000000.bin"), &bin).unwrap();
    std::fs::remove_file(data.join("depth/sequences/00/000000.npy")).unwrap();
    let toml = dir.join("points.toml");
    std::fs::write(&toml, "[stages.depth]\nsource = \"points\"\n").unwrap();

    let with_depth = dir.join("depth-out");
    proood_ok(&run_args(f, "infer", &with_depth, &["--threads", "1"]));
    let args = |command: &'static str, out: &Path, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = [
            command,
            s(&toml),
            "--data",
            s(&data),
            "--sequences",
            "00",
            "--model",
            s(&f.model),
            "--out",
            s(out),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    let from_points = dir.join("points-infer");
    proood_ok(&as_strs(&args("infer", &from_points, &["--threads", "1"])));
    let from_points_run = dir.join("points-run");
    proood_ok(&as_strs(&args("run", &from_points_run, &[])));
    for file in [
        "predictions/000000.label",
        "ood/000000.npy",
        "candidates/000000.json",
    ] {
        let want = read_file(&with_depth.join("sequences/00").join(file));
        assert!(
            read_file(&from_points.join("sequences/00").join(file)) == want,
            "{file}: infer on the point file differs from infer on the depth map"
        );
        assert!(
            read_file(&from_points_run.join("sequences/00").join(file)) == want,
            "{file}: run on the point file differs from infer on the depth map"
        );
    }

    // The unseen floor traces the depth map's pixels: refused with points, before any work.
    let refused_out = dir.join("refused");
    let err = proood_err(&as_strs(&args("run", &refused_out, &["--unseen", "floor"])));
    assert!(
        err.contains("stages.depth.source") && err.contains("unseen"),
        "{err}"
    );
    // A frame without its point file: named, with the folder to fix.
    std::fs::remove_file(points_dir.join("000000.bin")).unwrap();
    let err = proood_err(&as_strs(&args("infer", &refused_out, &[])));
    assert!(
        err.contains("sequences_msnet3d_lidar/sequences/00/000000.bin")
            && err.contains("points_dir"),
        "{err}"
    );
    // A truncated one: the file and the byte count.
    std::fs::write(points_dir.join("000000.bin"), &bin[..bin.len() - 5]).unwrap();
    let err = proood_err(&as_strs(&args("infer", &refused_out, &[])));
    assert!(
        err.contains("000000.bin") && err.contains("whole number of points"),
        "{err}"
    );
    assert!(
        !refused_out.join("sequences/00/ood/000000.npy").exists(),
        "an output was written for a bad frame"
    );
}

/// `--precision bf16`: the lift, refine and backbone stages cast the released weights and
/// their activations to bf16 (float32 between stages). The seven processes give the bytes of
/// `infer --threads 1` at bf16 too, the profile names each stage's precision, the maps stay
/// near the float32 ones (the seeded image branch is ill-conditioned, so the whole chain
/// moves more than each part: `crates/model/tests/released_network.rs` bounds the parts),
/// and `--resume` refuses the other precision.
#[test]
fn bf16_runs_in_every_model_stage_and_stays_near_float32() {
    let f = fixture();
    let fp32 = scratch(f, "bf16-fp32");
    proood_ok(&run_args(f, "infer", &fp32, &["--threads", "1"]));
    let infer = scratch(f, "bf16-infer");
    proood_ok(&run_args(
        f,
        "infer",
        &infer,
        &["--threads", "1", "--precision", "bf16"],
    ));
    let shm = scratch(f, "bf16-shm");
    proood_ok(&run_args(
        f,
        "run",
        &shm,
        &["--precision", "bf16", "--profile"],
    ));
    for file in ["predictions/000000.label", "ood/000000.npy"] {
        let a = read_file(&infer.join("sequences/00").join(file));
        let b = read_file(&shm.join("sequences/00").join(file));
        assert!(a == b, "{file}: the bf16 run differs from infer at bf16");
    }
    let profile: serde_json::Value =
        serde_json::from_slice(&read_file(&shm.join("profile.json"))).unwrap();
    for stage in profile["stages"].as_array().unwrap() {
        let want = match stage["stage"].as_str().unwrap() {
            "lift" | "refine" | "backbone" => "bf16",
            _ => "fp32",
        };
        assert_eq!(stage["precision"], want, "{stage}");
    }

    let labels = |dir: &Path| read_file(&dir.join("sequences/00/predictions/000000.label"));
    let (a, b) = (labels(&fp32), labels(&infer));
    let same = a
        .chunks_exact(2)
        .zip(b.chunks_exact(2))
        .filter(|(x, y)| x == y)
        .count() as f64
        / (a.len() / 2) as f64;
    let ood = |dir: &Path| -> Vec<f32> {
        read_npy(
            &dir.join("sequences/00/ood/000000.npy"),
            Some(&[64, 64, 32]),
        )
        .unwrap()
    };
    let (o32, o16) = (ood(&fp32), ood(&infer));
    let mean = o32
        .iter()
        .zip(&o16)
        .map(|(x, y)| (x - y).abs() as f64)
        .sum::<f64>()
        / o32.len() as f64;
    eprintln!(
        "bf16 vs fp32 through infer: predictions agree on {:.2} %, OOD mean |diff| {mean:.2e}",
        100.0 * same
    );
    assert!(
        o32 != o16,
        "the bf16 OOD map is the float32 one: nothing ran in bf16"
    );
    assert!(
        same >= 0.85,
        "bf16 predictions agree on only {:.2} %",
        100.0 * same
    );
    assert!(
        mean <= 0.05,
        "the bf16 OOD map moved by {mean:.3e} on average"
    );

    let err = proood_err(&run_args(
        f,
        "infer",
        &fp32,
        &["--threads", "1", "--precision", "bf16", "--resume"],
    ));
    assert!(
        err.contains("--resume") && err.contains("precision") && err.contains("lift fp32"),
        "{err}"
    );
}
