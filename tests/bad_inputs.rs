//! Broken datasets through the real `proood` binary: each case
//! copies the fixture's sequence 07 (3 frames, 64x64x8 grid, 160x48 images), breaks one
//! file, and runs `proood infer`, `proood run` (shm) and, where the broken file is ground
//! truth, `proood eval`. Every run must fail with a non-zero exit and an error naming the
//! broken file and its problem, without a panic, leaving only complete output files; a
//! per-frame problem with `--on-frame-error skip` must instead finish the run with that frame
//! recorded as skipped in report.json and its outputs absent. Small inputs that read better
//! as files are checked in under `tests/corpus/`.

mod pipeline_support;

use std::ffi::OsStr;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use pipeline_support::*;
use proood_formats::npy::{NpyFile, write_npy};
use proood_runtime::message::MAX_REASON_LEN;

/// Voxels of the fixture's grid.
const GRID: [usize; 3] = [64, 64, 8];
const VOXELS: usize = 64 * 64 * 8;

fn corpus(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/corpus")
        .join(name)
}

/// A copy of the fixture's sequence 07 (images, voxels, calib, poses, depth, labels).
fn copy_of_07(dir: &Path) -> PathBuf {
    let f = fixture();
    let data = dir.join("data");
    for sub in ["sequences/07", "depth/sequences/07", "labels/07"] {
        copy_dir(&f.data.join(sub), &data.join(sub));
    }
    std::fs::copy(f.data.join("dataset.toml"), data.join("dataset.toml")).unwrap();
    data
}

/// What a failed command printed; asserts it failed without a panic.
fn failed(out: &std::process::Output, what: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "{what} should have failed:\n{}\n{stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("RUST_BACKTRACE"),
        "{what}: a panic instead of an error:\n{stderr}"
    );
    stderr
}

/// Predictions of the unbroken sequence 07 (for `proood eval` against broken ground truth).
fn good_predictions() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let f = fixture();
        let out = scratch("bad-inputs-predictions");
        infer_one_thread(&f.data, &f.model, "07", &out);
        out
    })
}

/// One broken dataset and what its error must say.
struct Case {
    name: &'static str,
    /// Breaks the copy of the dataset.
    edit: fn(&Path),
    /// Substrings of every error: the file (relative to the data root) and the problem.
    file: &'static str,
    problem: &'static str,
    /// The problem is in frame 000001 only (so `on_frame_error = "skip"` skips it); else
    /// it is found before any frame runs.
    per_frame: bool,
    /// The broken file is ground truth, which `proood eval` reads too.
    gt: bool,
}

fn check(case: &Case) {
    let _turn = serial();
    let dir = scratch(&format!("bad-{}", case.name));
    let data = copy_of_07(&dir);
    (case.edit)(&data);
    check_at(case, &dir, &data);
}

/// The checks of [`check`] on a dataset already broken: `data` is a folder or a packed `.mcap`.
fn check_at(case: &Case, dir: &Path, data: &Path) {
    let f = fixture();
    let model = f.model.to_str().unwrap();
    let common = |out: &Path| -> Vec<String> {
        [
            "--data",
            data.to_str().unwrap(),
            "--model",
            model,
            "--sequences",
            "07",
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
        ]
        .map(String::from)
        .to_vec()
    };
    let has = |stderr: &str, what: &str| {
        let file = case.file;
        assert!(
            stderr.contains(file) && stderr.contains(case.problem),
            "{}: {what} must name `{file}` and say `{}`:\n{stderr}",
            case.name,
            case.problem
        );
    };

    // proood infer
    let out = dir.join("infer");
    let o = proood(
        &[vec!["infer".to_owned()], common(&out)]
            .concat()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    has(&failed(&o, "infer"), "infer");
    assert_outputs_whole(&out, GRID, "bad input");
    assert!(
        !out.join("sequences/07/predictions/000001.label").exists(),
        "{}: infer wrote the broken frame",
        case.name
    );

    // proood run (shm): fails, names the file, stops cleanly.
    let out = dir.join("run");
    let o = proood(
        &[vec!["run".to_owned()], common(&out)]
            .concat()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let stderr = failed(&o, "run");
    has(&stderr, "run");
    assert_outputs_whole(&out, GRID, "bad input");
    if case.per_frame {
        assert!(
            stderr.contains("07/000001") && stderr.contains("--resume"),
            "{}: {stderr}",
            case.name
        );
        assert!(!out.join("sequences/07/predictions/000001.label").exists());
    } else {
        assert!(
            !out.exists(),
            "{}: nothing may be written before the configuration is valid",
            case.name
        );
    }

    // proood run with on_frame_error = "skip": a recorded skip.
    if case.per_frame {
        let out = dir.join("skip");
        let args = [
            vec!["run".to_owned()],
            common(&out),
            vec!["--on-frame-error".into(), "skip".into()],
        ]
        .concat();
        let o = proood_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("1 frame(s) skipped"),
            "{}",
            String::from_utf8_lossy(&o.stdout)
        );
        let run = report_run(&out);
        let skipped = run["frames_skipped"]
            .as_array()
            .unwrap_or_else(|| panic!("{}: no frames_skipped in {run}", case.name));
        assert_eq!(skipped.len(), 1, "{}: {run}", case.name);
        assert_eq!(skipped[0][0], "07/000001");
        let why = skipped[0][1].as_str().unwrap();
        // The reason travels in the frame message, cut at its limit (MAX_REASON_LEN bytes):
        // after the file it says the problem, or as much of it as fits.
        let cut = why.len() + 4 > MAX_REASON_LEN;
        let after_file = why
            .split_once(&format!("{}: ", case.file))
            .map(|(_, rest)| rest);
        let says = why.contains(case.problem)
            || (cut && after_file.is_some_and(|r| r.len() >= 20 && case.problem.starts_with(r)));
        assert!(says, "{}: the skip must say why: {why}", case.name);
        assert_eq!(run["frames_written"], 2);
        assert!(!out.join("sequences/07/predictions/000001.label").exists());
        assert!(!out.join("sequences/07/ood/000001.npy").exists());
        assert!(out.join("sequences/07/ood/000002.npy").is_file());
        assert_outputs_whole(&out, GRID, "bad input");
    }

    // proood eval of good predictions against the broken ground truth.
    if case.gt {
        let json = dir.join("eval.json");
        let o = proood(&[
            "eval",
            "--gt",
            data.to_str().unwrap(),
            "--pred",
            good_predictions().to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]);
        has(&failed(&o, "eval"), "eval");
        assert!(
            !json.exists(),
            "{}: eval wrote a report of broken ground truth",
            case.name
        );
    }
}

/// Removes every `_1_1.npy`, so ground truth comes from `.label` + `.invalid`.
fn gt_from_label_files(data: &Path) {
    std::fs::remove_dir_all(data.join("labels/07")).unwrap();
}

fn truncate(path: &Path, len: u64) {
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    f.set_len(len).unwrap();
}

fn edit_depth(data: &Path, value: f32) {
    let p = data.join("depth/sequences/07/000001.npy");
    let npy = NpyFile::open(&p).unwrap();
    let shape = npy.shape().to_vec();
    let mut d = npy.to_f32().unwrap();
    drop(npy);
    d[3 * 160 + 3] = value;
    write_npy(&p, &shape, &d).unwrap();
}

#[test]
fn truncated_label_file() {
    check(&Case {
        name: "truncated-label",
        edit: |d| {
            gt_from_label_files(d);
            truncate(&d.join("sequences/07/voxels/000001.label"), 100);
        },
        file: "voxels/000001.label",
        problem: "expected 65536 bytes (32768 voxels, uint16), found 100",
        per_frame: true,
        gt: true,
    });
}

#[test]
fn truncated_invalid_mask() {
    check(&Case {
        name: "truncated-invalid",
        edit: |d| {
            gt_from_label_files(d);
            truncate(&d.join("sequences/07/voxels/000001.invalid"), 17);
        },
        file: "voxels/000001.invalid",
        problem: "found 17",
        per_frame: true,
        gt: true,
    });
}

#[test]
fn label_grid_of_the_wrong_size() {
    check(&Case {
        name: "wrong-grid",
        edit: |d| {
            write_npy(
                &d.join("labels/07/000001_1_1.npy"),
                &[32, 32, 4],
                &vec![0u8; 32 * 32 * 4],
            )
            .unwrap()
        },
        file: "labels/07/000001_1_1.npy",
        problem: "expected a 64x64x8 label grid, found shape [32, 32, 4]",
        per_frame: true,
        gt: true,
    });
}

#[test]
fn raw_label_id_outside_the_learning_map() {
    check(&Case {
        name: "raw-id",
        edit: |d| {
            gt_from_label_files(d);
            let p = d.join("sequences/07/voxels/000001.label");
            let mut raw = std::fs::read(&p).unwrap();
            raw[18..20].copy_from_slice(&9999u16.to_le_bytes());
            std::fs::write(&p, raw).unwrap();
        },
        file: "voxels/000001.label",
        problem: "raw label 9999 at voxel 9 (x=0, y=1, z=1) is not in the synthetic learning map",
        per_frame: true,
        gt: true,
    });
}

#[test]
fn training_label_id_out_of_range() {
    check(&Case {
        name: "label-300",
        edit: |d| {
            let mut l = vec![0f32; VOXELS];
            l[9] = 300.0;
            write_npy(&d.join("labels/07/000001_1_1.npy"), &GRID, &l).unwrap();
        },
        file: "labels/07/000001_1_1.npy",
        problem: "label 300 at voxel 9 (x=0, y=1, z=1) is not an integer id in 0..=255",
        per_frame: true,
        gt: true,
    });
}

/// The ground-truth id the synthetic descriptor declares as OOD is 20 alone (`[ood]
/// label_ids`); 77 lies in the AuROC range 20..=254 but is no id of this dataset.
const UNDECLARED: &str = "label 77 at voxel 9 (x=0, y=1, z=1) is not a ground-truth id of dataset synthetic, whose ids are classes 0..=19, the ignore id 255 and the OOD id 20";

/// Sets voxel 9 (x=0, y=1, z=1) of frame 000001's `_1_1.npy` to `value`, keeping its dtype
/// (uint8, as `proood synth` writes it).
fn set_label_npy(data: &Path, value: u8) {
    let p = data.join("labels/07/000001_1_1.npy");
    let npy = NpyFile::open(&p).unwrap();
    let shape = npy.shape().to_vec();
    let mut l = npy.to_vec::<u8>().unwrap();
    drop(npy);
    l[9] = value;
    write_npy(&p, &shape, &l).unwrap();
}

/// Sets voxel 9 of frame 000001's `.label` (ground truth from `.label` files) to raw `value`.
fn set_raw_label(data: &Path, value: u16) {
    gt_from_label_files(data);
    let p = data.join("sequences/07/voxels/000001.label");
    let mut raw = std::fs::read(&p).unwrap();
    raw[18..20].copy_from_slice(&value.to_le_bytes());
    std::fs::write(&p, raw).unwrap();
}

#[test]
fn training_label_id_the_dataset_does_not_declare() {
    check(&Case {
        name: "label-77",
        edit: |d| set_label_npy(d, 77),
        file: "labels/07/000001_1_1.npy",
        problem: UNDECLARED,
        per_frame: true,
        gt: true,
    });
}

#[test]
fn float_training_label_that_is_not_an_integer() {
    check(&Case {
        name: "label-fraction",
        edit: |d| {
            let p = d.join("labels/07/000001_1_1.npy");
            let mut l: Vec<f32> = NpyFile::open(&p)
                .unwrap()
                .to_labels_u8()
                .unwrap()
                .into_iter()
                .map(f32::from)
                .collect();
            l[9] = 20.5;
            write_npy(&p, &GRID, &l).unwrap();
        },
        file: "labels/07/000001_1_1.npy",
        problem: "label 20.5 at voxel 9 (x=0, y=1, z=1) is not an integer id in 0..=255",
        per_frame: true,
        gt: true,
    });
}

#[test]
fn raw_label_77_outside_the_learning_map() {
    check(&Case {
        name: "raw-77",
        edit: |d| set_raw_label(d, 77),
        file: "voxels/000001.label",
        problem: "raw label 77 at voxel 9 (x=0, y=1, z=1) is not in the synthetic learning map, whose raw ids are 0-2, 10, 11, 13, 15, 16, 18, 20, 30-32",
        per_frame: true,
        gt: true,
    });
}

/// The same ground truth packed into an `.mcap` (`proood mcap pack`): the packed reader runs
/// the same checks on the same bytes, and names the entry.
#[test]
fn undeclared_label_ids_in_a_packed_dataset() {
    let _turn = serial();
    let raw_77 = "raw label 77 at voxel 9 (x=0, y=1, z=1) is not in the synthetic learning map";
    let cases = [
        Case {
            name: "packed-label-77",
            edit: |d| set_label_npy(d, 77),
            file: "packed-label-77.mcap#/kitti/07/labels_1_1/000001",
            problem: UNDECLARED,
            per_frame: true,
            gt: true,
        },
        Case {
            name: "packed-raw-77",
            edit: |d| set_raw_label(d, 77),
            file: "packed-raw-77.mcap#/kitti/07/voxels_label/000001",
            problem: raw_77,
            per_frame: true,
            gt: true,
        },
    ];
    for case in &cases {
        let dir = scratch(&format!("bad-{}", case.name));
        let data = copy_of_07(&dir);
        (case.edit)(&data);
        let packed = dir.join(format!("{}.mcap", case.name));
        proood_ok(&[
            "mcap",
            "pack",
            "--data",
            data.to_str().unwrap(),
            "--sequence",
            "07",
            "--out",
            packed.to_str().unwrap(),
        ]);
        std::fs::remove_dir_all(&data).unwrap();
        check_at(case, &dir, &packed);
    }
}

#[test]
fn missing_calib() {
    check(&Case {
        name: "no-calib",
        edit: |d| std::fs::remove_file(d.join("sequences/07/calib.txt")).unwrap(),
        file: "sequences/07/calib.txt",
        problem: "No such file",
        per_frame: false,
        gt: false,
    });
}

#[test]
fn calib_row_with_eleven_numbers() {
    check(&Case {
        name: "calib-11",
        edit: |d| {
            std::fs::copy(
                corpus("calib-11-numbers.txt"),
                d.join("sequences/07/calib.txt"),
            )
            .unwrap();
        },
        file: "sequences/07/calib.txt",
        problem: "row P0 needs 12 numbers (a 3x4 matrix), found 11",
        per_frame: false,
        gt: false,
    });
}

#[test]
fn nan_depth() {
    check(&Case {
        name: "depth-nan",
        edit: |d| edit_depth(d, f32::NAN),
        file: "depth/sequences/07/000001.npy",
        problem: "depth NaN at pixel (u=3, v=3)",
        per_frame: true,
        gt: false,
    });
}

#[test]
fn negative_depth() {
    check(&Case {
        name: "depth-negative",
        edit: |d| edit_depth(d, -1.0),
        file: "depth/sequences/07/000001.npy",
        problem: "depth -1 at pixel (u=3, v=3)",
        per_frame: true,
        gt: false,
    });
}

#[test]
fn infinite_depth() {
    check(&Case {
        name: "depth-inf",
        edit: |d| edit_depth(d, f32::INFINITY),
        file: "depth/sequences/07/000001.npy",
        problem: "depth inf at pixel (u=3, v=3)",
        per_frame: true,
        gt: false,
    });
}

#[test]
fn png_smaller_than_the_sequence() {
    check(&Case {
        name: "png-small",
        edit: |d| {
            std::fs::copy(
                corpus("png-80x24.png"),
                d.join("sequences/07/image_2/000001.png"),
            )
            .unwrap();
        },
        file: "000001.png",
        problem: "80x24",
        per_frame: true,
        gt: false,
    });
}

#[test]
fn png_larger_than_the_sequence() {
    // Larger than the first frame, which sized the shared-memory queues.
    check(&Case {
        name: "png-large",
        edit: |d| {
            std::fs::copy(
                corpus("png-320x96.png"),
                d.join("sequences/07/image_2/000001.png"),
            )
            .unwrap();
        },
        file: "000001.png",
        problem: "320x96",
        per_frame: true,
        gt: false,
    });
}

#[test]
fn png_whose_palette_the_png_crate_panics_on() {
    // The png fuzz target's finding: a PLTE of 518 bytes, not a whole number of entries (a
    // 160x48 file with valid CRCs: the fuzz build of the png crate does not check them).
    check(&Case {
        name: "png-palette",
        edit: |d| {
            std::fs::copy(
                corpus("png-palette-518-bytes.png"),
                d.join("sequences/07/image_2/000001.png"),
            )
            .unwrap();
        },
        file: "000001.png",
        problem: "not a whole number of 3-byte RGB entries",
        per_frame: true,
        gt: false,
    });
}

#[test]
fn empty_sequence() {
    check(&Case {
        name: "empty",
        edit: |d| {
            for sub in [
                "sequences/07/image_2",
                "sequences/07/voxels",
                "depth/sequences/07",
                "labels/07",
            ] {
                std::fs::remove_dir_all(d.join(sub)).unwrap();
                std::fs::create_dir_all(d.join(sub)).unwrap();
            }
        },
        file: "sequences/07/image_2",
        problem: "sequence 07 is empty",
        per_frame: false,
        gt: false,
    });
}

#[test]
fn non_utf8_file_name() {
    check(&Case {
        name: "non-utf8",
        edit: |d| {
            let name = OsStr::from_bytes(b"0000\xff1.png");
            std::fs::copy(
                d.join("sequences/07/image_2/000001.png"),
                d.join("sequences/07/image_2").join(name),
            )
            .unwrap();
        },
        file: "sequences/07/image_2/0000",
        problem: "file name is not valid UTF-8",
        per_frame: false,
        gt: false,
    });
}

/// The LiDAR occupancy `.bin` is not an input of this camera-only model (nor of `proood
/// eval`): a truncated one changes nothing, and is not read.
#[test]
fn truncated_bin_is_not_read() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("bad-truncated-bin");
    let data = copy_of_07(&dir);
    for frame in 0..3 {
        truncate(&data.join(format!("sequences/07/voxels/{frame:06}.bin")), 3);
    }
    let out = dir.join("infer");
    infer_one_thread(&data, &f.model, "07", &out);
    assert_same_files(
        &frame_outputs(good_predictions()),
        &frame_outputs(&out),
        "truncated .bin vs intact",
    );
}

/// Checkpoints that do not fit, and a pipeline.toml with a typo: refused before anything
/// starts, naming the file.
#[test]
fn bad_checkpoints_and_pipeline_files() {
    let f = fixture();
    let dir = scratch("bad-checkpoints");
    let data = f.data.to_str().unwrap();
    let truncated = dir.join("truncated.safetensors");
    std::fs::write(&truncated, &std::fs::read(&f.model).unwrap()[..5000]).unwrap();
    let garbage = dir.join("garbage.safetensors");
    std::fs::write(&garbage, b"hello\n").unwrap();
    // The shipped model is trained at the SemanticKITTI grid (256x256x32): a checkpoint of
    // another configuration.
    let other = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/tiny.safetensors");
    let cases: [(&Path, &str); 3] = [
        (&truncated, "not a safetensors file"),
        (&garbage, "not a safetensors file"),
        (
            &other,
            "the model predicts a [256, 256, 32] grid but dataset synthetic has 64x64x8",
        ),
    ];
    for (model, problem) in cases {
        let name = model.file_name().unwrap().to_str().unwrap();
        for cmd in ["infer", "run"] {
            let out = dir.join(format!("{cmd}-{name}"));
            let o = proood(&[
                cmd,
                "--data",
                data,
                "--model",
                model.to_str().unwrap(),
                "--sequences",
                "07",
                "--out",
                out.to_str().unwrap(),
            ]);
            let stderr = failed(&o, cmd);
            assert!(
                stderr.contains(name) && stderr.contains(problem),
                "{cmd} {name}:\n{stderr}"
            );
            assert!(
                !out.join("sequences").exists(),
                "{cmd} {name}: outputs before the model was checked"
            );
        }
    }
    for cmd in ["infer", "run"] {
        let out = dir.join(format!("{cmd}-norm"));
        let o = proood(&[
            cmd,
            "--data",
            data,
            "--model",
            f.model.to_str().unwrap(),
            "--sequences",
            "07",
            "--out",
            out.to_str().unwrap(),
            "--cue-norm",
            "paper",
        ]);
        let stderr = failed(&o, cmd);
        assert!(
            stderr.contains("--cue-norm") && stderr.contains("paper") && stderr.contains("scene"),
            "{cmd} --cue-norm paper:\n{stderr}"
        );
        assert!(
            !out.join("sequences").exists(),
            "{cmd}: outputs before the option was checked"
        );
    }
    for cmd in ["infer", "run"] {
        for (flag, value, says) in [
            ("--unseen", "everywhere", "floor"),
            ("--unseen-margin", "-1", "--unseen-margin"),
            ("--depth-conflict", "300", "255"),
            ("--depth-conflict-height", "0.1", "one voxel"),
        ] {
            let out = dir.join(format!("{cmd}-{}", &flag[2..]));
            let arg = format!("{flag}={value}");
            let o = proood(&[
                cmd,
                "--data",
                data,
                "--model",
                f.model.to_str().unwrap(),
                "--sequences",
                "07",
                "--out",
                out.to_str().unwrap(),
                &arg,
            ]);
            let stderr = failed(&o, cmd);
            assert!(
                stderr.contains(flag) && stderr.contains(value) && stderr.contains(says),
                "{cmd} {arg}:\n{stderr}"
            );
            assert!(
                !out.join("sequences").exists(),
                "{cmd}: outputs before {flag} was checked"
            );
        }
    }
    let toml = dir.join("negative-margin.toml");
    std::fs::write(&toml, "[score]\nunseen = \"floor\"\nunseen_margin = -0.5\n").unwrap();
    let out = dir.join("negative-margin");
    let o = proood(&[
        "run",
        toml.to_str().unwrap(),
        "--data",
        data,
        "--model",
        f.model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = failed(&o, "run negative-margin.toml");
    assert!(
        stderr.contains("negative-margin.toml")
            && stderr.contains("score.unseen_margin")
            && stderr.contains("-0.5"),
        "{stderr}"
    );
    assert!(!out.exists());
    let toml = dir.join("negative-conflict.toml");
    std::fs::write(&toml, "[score]\ndepth_conflict = -1\n").unwrap();
    let out = dir.join("negative-conflict");
    let o = proood(&[
        "run",
        toml.to_str().unwrap(),
        "--data",
        data,
        "--model",
        f.model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = failed(&o, "run negative-conflict.toml");
    assert!(
        stderr.contains("negative-conflict.toml")
            && stderr.contains("`score.depth_conflict`")
            && stderr.contains("-1")
            && stderr.contains("Fix:"),
        "{stderr}"
    );
    assert!(!out.exists());
    let out = dir.join("typo");
    let o = proood(&[
        "run",
        corpus("pipeline-typo.toml").to_str().unwrap(),
        "--data",
        data,
        "--model",
        f.model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = failed(&o, "run pipeline-typo.toml");
    assert!(
        stderr.contains("pipeline-typo.toml")
            && stderr.contains("unknown field `queue_dept`")
            && stderr.contains("line 6"),
        "{stderr}"
    );
    assert!(!out.exists());
}

/// The limits of `crates/pipeline/src/limits.rs`, checked before anything starts: a queue
/// deeper than 64 frames, and queues that need more shared memory than `/dev/shm` has free
/// (the test hook pretends a 1 MB `/dev/shm`; the inproc transport needs none).
#[test]
fn limits_are_enforced_before_any_process_starts() {
    let f = fixture();
    let dir = scratch("bad-limits");
    let out = dir.join("out");
    let toml = dir.join("deep.toml");
    std::fs::write(&toml, "[stages.refine]\nqueue_depth = 65\n").unwrap();
    let base = run_on_07(f, &out);
    let o = proood(&[&["run", toml.to_str().unwrap()], base.as_slice()].concat());
    let stderr = failed(&o, "queue_depth = 65");
    assert!(
        stderr.contains("`stages.refine.queue_depth`")
            && stderr.contains("limit of 64")
            && stderr.contains("Fix:"),
        "{stderr}"
    );
    assert!(!out.exists());

    let small = |transport: &str| {
        std::process::Command::new(PROOOD)
            .args([&["run", "--transport", transport], base.as_slice()].concat())
            .env("PROOOD_DEBUG_DEV_SHM_FREE_BYTES", "1000000")
            .output()
            .unwrap()
    };
    let stderr = failed(&small("shm"), "a 1 MB /dev/shm");
    assert!(
        stderr.contains("of shared memory but /dev/shm has 1.0 MB free")
            && stderr.contains("lift-refine 2 x"),
        "{stderr}"
    );
    assert!(stderr.contains("--transport inproc"), "{stderr}");
    assert!(!out.exists(), "nothing may be written before the check");
    let o = small("inproc");
    assert!(
        o.status.success(),
        "inproc needs no shared memory:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `proood mcap info` reads the header, footer, summary and metadata of untrusted files
/// through `proood_formats::mcap_summary`, every length checked first (the mcap crate's
/// `Summary::read` reserved a damaged u32 length, ~4 GiB, before reading it: fuzz target
/// `mcap`). The fuzz regression input, and copies of a run's recording cut to two thirds,
/// with the Header's profile length and the `proood.run` Metadata record's name length
/// damaged to ~4 GiB: each fails naming the file and the damaged record, without a panic.
#[test]
fn mcap_info_on_damaged_files() {
    let f = fixture();
    let dir = scratch("bad-mcap-info");
    let info = |file: &Path| {
        failed(
            &proood(&["mcap", "info", file.to_str().unwrap()]),
            &format!("mcap info {}", file.display()),
        )
    };

    let regression = dir.join("regression-copy.mcap");
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fuzz/corpus/mcap/regression-oom-channel-metadata.mcap"),
        &regression,
    )
    .unwrap();
    let stderr = info(&regression);
    assert!(
        stderr.contains("regression-copy.mcap")
            && stderr.contains("Channel record at offset 9823: metadata value"),
        "{stderr}"
    );

    let rec = dir.join("rec07.mcap");
    let out = dir.join("run");
    let data = f.data.to_str().unwrap();
    proood_ok(&[
        "run",
        "--data",
        data,
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        out.to_str().unwrap(),
        "--transport",
        "inproc",
        "--threads",
        "1",
        "--mcap",
        rec.to_str().unwrap(),
    ]);
    proood_ok(&["mcap", "info", rec.to_str().unwrap()]);
    let bytes = std::fs::read(&rec).unwrap();

    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let stderr = info(&cut);
    assert!(
        stderr.contains("cut.mcap") && stderr.contains("does not end with the MCAP magic bytes"),
        "{stderr}"
    );

    // The Header follows the 8 magic bytes: opcode, u64 length, then the profile's u32 length.
    let mut header = bytes.clone();
    header[17..21].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
    let bad_header = dir.join("bad-header.mcap");
    std::fs::write(&bad_header, &header).unwrap();
    let stderr = info(&bad_header);
    assert!(
        stderr.contains("bad-header.mcap")
            && stderr.contains("Header record at offset 8: profile: needs 4294967280 bytes"),
        "{stderr}"
    );

    // The Metadata record (not covered by the summary CRC): opcode, u64 length, name length.
    let summary = proood_formats::mcap_summary::read_summary(&rec, &bytes)
        .unwrap()
        .unwrap();
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "proood.run")
        .expect("the recording's proood.run metadata");
    let at = usize::try_from(index.offset).unwrap() + 9;
    let mut meta = bytes.clone();
    meta[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let bad_meta = dir.join("bad-metadata.mcap");
    std::fs::write(&bad_meta, &meta).unwrap();
    let stderr = info(&bad_meta);
    let want = format!(
        "Metadata record proood.run at offset {}: name: needs 4294967295 bytes",
        index.offset
    );
    assert!(
        stderr.contains("bad-metadata.mcap") && stderr.contains(&want),
        "{want}:\n{stderr}"
    );
}

/// `precision`: bf16 is the released network's, never the score stage's, and a typo in
/// the value is named with the valid ones; all refused before anything starts.
/// `--data --model --sequences 07 --out OUT` of the fixture.
fn run_on_07<'a>(f: &'a Fixture, out: &'a Path) -> [&'a str; 8] {
    [
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        out.to_str().unwrap(),
    ]
}

/// `proood run FILE BASE...` refuses each pipeline file `text` with an error holding every
/// needle.
fn refused_pipeline_files(dir: &Path, base: &[&str], cases: &[(&str, &[&str])]) {
    for (text, needles) in cases {
        let toml = dir.join("p.toml");
        std::fs::write(&toml, text).unwrap();
        let o = proood(&[&["run", toml.to_str().unwrap()], base].concat());
        let stderr = failed(&o, text);
        for n in *needles {
            assert!(stderr.contains(n), "{text}: no {n:?} in\n{stderr}");
        }
    }
}

#[test]
fn precision_outside_what_a_stage_computes_in_is_refused() {
    let f = fixture();
    let dir = scratch("bad-precision");
    let out = dir.join("out");
    let base = run_on_07(f, &out);
    let o = proood(&[&["run", "--precision", "bf16"], base.as_slice()].concat());
    let stderr = failed(&o, "--precision bf16 with the project's network");
    assert!(
        stderr.contains("`--precision`")
            && stderr.contains("released network")
            && stderr.contains("Fix:"),
        "{stderr}"
    );
    refused_pipeline_files(
        &dir,
        &base,
        &[
            (
                "[stages.score]\nprecision = \"bf16\"\n",
                &["`stages.score.precision`", "float32", "Fix:"],
            ),
            (
                "[stages.backbone]\nprecision = \"bf61\"\n",
                &["stages.backbone.precision", "bf61", "fp32", "bf16"],
            ),
        ],
    );
    assert!(!out.exists());
}

#[test]
fn replicas_of_a_stage_that_runs_once_or_out_of_range_are_refused() {
    let f = fixture();
    let dir = scratch("bad-replicas");
    let out = dir.join("out");
    let base = run_on_07(f, &out);
    for (flag, needles) in [
        (
            "decode=2",
            &["`--replicas`", "decode stage runs as one process", "Fix:"][..],
        ),
        ("metrics=3", &["accumulates the whole run", "Fix:"][..]),
        (
            "scor=2",
            &[
                "`scor` is not a stage",
                "depth, lift, refine, backbone, score",
            ][..],
        ),
        ("score=0", &["1..=64", "Fix:"][..]),
        ("score", &["STAGE=N", "--replicas score=2"][..]),
    ] {
        let o = proood(&[&["run", "--replicas", flag], base.as_slice()].concat());
        let stderr = failed(&o, flag);
        for n in needles {
            assert!(
                stderr.contains(n),
                "--replicas {flag}: no {n:?} in\n{stderr}"
            );
        }
    }
    refused_pipeline_files(
        &dir,
        &base,
        &[
            (
                "[stages.lift]\nreplicas = 0\n",
                &["`stages.lift.replicas`", "1..=64"],
            ),
            (
                "[stages.decode]\nreplicas = 2\n",
                &["stages.decode", "replicas", "threads", "prefetch"],
            ),
        ],
    );
    assert!(!out.exists());
}
