//! Depth from the stereo pair, end to end through the real binary: a synthetic set with
//! `image_2` + `image_3` and no depth folder runs on stereo depth (chosen by itself, said
//! once on stderr), with sensible SSC figures; `proood depth` then writes maps that give a
//! run byte-identical outputs; a packed `.mcap` gives the folder's maps; a missing right
//! image or P3, contradicting keys and bad arguments are errors naming the file, key or flag.

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use pipeline_support::*;

/// A synthetic set (sequences 00 and 07, 3 frames, 64 x 64 x 8 voxels of 0.8 m, 320 x 96
/// images, right camera rendered) and a `tiny` checkpoint trained on it for a few steps.
fn stereo_fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = scratch("stereo-fixture");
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
            "320x96",
        ]);
        let model = dir.join("tiny-stereo.safetensors");
        make_checkpoint(&data, &model);
        Fixture { data, model }
    })
}

/// A copy of sequence 07 of the fixture (images, both cameras, calib, labels) without its
/// depth maps, under `dir/name`.
fn without_depth(f: &Fixture, dir: &Path, name: &str) -> PathBuf {
    let data = dir.join(name);
    for sub in ["sequences/07", "labels/07"] {
        copy_dir(&f.data.join(sub), &data.join(sub));
    }
    std::fs::copy(f.data.join("dataset.toml"), data.join("dataset.toml")).unwrap();
    assert!(
        data.join("sequences/07/image_3/000000.png").is_file(),
        "proood synth renders the right camera by default"
    );
    data
}

fn run_args(f: &Fixture, data: &Path, out: &Path) -> Vec<String> {
    [
        "run",
        "--data",
        data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "1",
    ]
    .map(str::to_owned)
    .to_vec()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn depth_maps(data: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    tree(&data.join("depth/sequences/07"))
}

#[test]
fn without_depth_maps_a_run_matches_the_stereo_pair_and_proood_depth_writes_the_same_maps() {
    let _turn = serial();
    let f = stereo_fixture();
    let dir = scratch("stereo-run");
    let data = without_depth(f, &dir, "data");
    let (stereo, files, reference) = (dir.join("stereo"), dir.join("files"), dir.join("reference"));

    // No depth folder: the run computes the maps from image_2 + image_3, and says so once.
    let out = proood_ok(&strs(&run_args(f, &data, &stereo)));
    let err = String::from_utf8_lossy(&out.stderr);
    let notice = "computing them from the stereo pair (image_2 + image_3)";
    assert_eq!(err.matches(notice).count(), 1, "{err}");
    assert!(
        err.contains("depth: no precomputed depth maps under")
            && err.contains("depth/sequences/07"),
        "{err}"
    );
    assert!(
        !data.join("depth").exists(),
        "a run writes no depth maps into the dataset"
    );
    let m = report_metrics(&stereo);
    // The same model on the precomputed (ground-truth-like) maps, for scale.
    proood_ok(&strs(&run_args(f, &f.data, &reference)));
    let r = report_metrics(&reference);
    let (iou, iou_ref) = (
        m["ssc"]["iou"].as_f64().unwrap(),
        r["ssc"]["iou"].as_f64().unwrap(),
    );
    eprintln!(
        "SSC IoU on stereo depth {iou:.4}, on the precomputed maps {iou_ref:.4}; mIoU {} vs {}",
        m["ssc"]["miou"], r["ssc"]["miou"]
    );
    // Measured: IoU 0.443 on stereo depth, 0.514 on the precomputed maps.
    assert!(
        iou > 0.3 && iou > 0.65 * iou_ref,
        "IoU on stereo depth {iou}, on the precomputed maps {iou_ref}"
    );

    // proood depth writes the maps the run used: a run on them gives the same bytes.
    let o = proood_ok(&[
        "depth",
        "--data",
        data.to_str().unwrap(),
        "--sequences",
        "07",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("3 depth maps of 07") && stdout.contains("% of pixels with depth"),
        "{stdout}"
    );
    let maps = depth_maps(&data);
    assert_eq!(
        maps.keys().collect::<Vec<_>>(),
        ["000000.npy", "000001.npy", "000002.npy"]
    );
    let o = proood_ok(&strs(&run_args(f, &data, &files)));
    assert!(
        !String::from_utf8_lossy(&o.stderr).contains(notice),
        "the maps exist now: read, not matched"
    );
    assert_same_files(
        &frame_outputs(&stereo),
        &frame_outputs(&files),
        "stereo in the run vs the maps of proood depth",
    );
    assert_eq!(report_metrics(&stereo), report_metrics(&files));

    // The maps: float32 metres of the image's size, 0 where unmatched, close to the
    // synthetic ground truth where matched.
    let ours = proood_formats::npy::read_npy::<f32>(
        &data.join("depth/sequences/07/000000.npy"),
        Some(&[96, 320]),
    )
    .unwrap();
    let truth = proood_formats::npy::read_npy::<f32>(
        &f.data.join("depth/sequences/07/000000.npy"),
        Some(&[96, 320]),
    )
    .unwrap();
    let both: Vec<(f32, f32)> = ours
        .iter()
        .zip(&truth)
        .filter(|(a, b)| **a > 0.0 && **b > 0.0)
        .map(|(a, b)| (*a, *b))
        .collect();
    let valid = ours.iter().filter(|z| **z > 0.0).count() as f64 / ours.len() as f64;
    let abs_rel = both
        .iter()
        .map(|(a, b)| ((a - b) / b).abs() as f64)
        .sum::<f64>()
        / both.len() as f64;
    eprintln!(
        "frame 0: {:.1} % valid, abs-rel {abs_rel:.3} over {} pixels",
        100.0 * valid,
        both.len()
    );
    assert!(
        ours.iter()
            .all(|z| z.is_finite() && *z >= 0.0 && *z <= 80.0)
    );
    // Measured: 57 % valid, abs-rel 0.082 (the checks are strict, holes are cheaper for the
    // model than wrong depths; at 320 x 96 a pixel of disparity is a fifth of the depth at
    // 20 m; the full-size figures are in docs/results.md).
    assert!(
        valid > 0.45 && abs_rel < 0.15,
        "valid share {valid}, abs-rel {abs_rel}"
    );

    // Existing maps are kept unless --overwrite; other thread counts write the same bytes.
    let e = String::from_utf8_lossy(
        &proood(&[
            "depth",
            "--data",
            data.to_str().unwrap(),
            "--sequences",
            "07",
        ])
        .stderr,
    )
    .into_owned();
    assert!(
        e.contains("000000.npy exists (3 of the 3 maps to write exist)")
            && e.contains("--overwrite"),
        "{e}"
    );
    for threads in ["1", "3"] {
        proood_ok(&[
            "depth",
            "--data",
            data.to_str().unwrap(),
            "--sequences",
            "07",
            "--overwrite",
            "--threads",
            threads,
        ]);
        assert_eq!(depth_maps(&data), maps, "--threads {threads}");
    }
    // --out elsewhere: the same maps under another root.
    let other = dir.join("other");
    proood_ok(&[
        "depth",
        "--data",
        data.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        other.to_str().unwrap(),
        "--frames",
        "1..3",
    ]);
    let elsewhere = depth_maps(&other);
    assert_eq!(
        elsewhere.keys().collect::<Vec<_>>(),
        ["000001.npy", "000002.npy"]
    );
    assert_eq!(elsewhere["000001.npy"], maps["000001.npy"]);
}

#[test]
fn a_missing_right_image_or_p3_is_an_error_naming_the_file() {
    let _turn = serial();
    let f = stereo_fixture();
    let dir = scratch("stereo-errors");
    let out = dir.join("out");
    let fails = |args: &[String]| -> String {
        let o = proood(&strs(args));
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(
            !o.status.success(),
            "{args:?} should fail:\n{}",
            String::from_utf8_lossy(&o.stdout)
        );
        assert!(!err.contains("panicked"), "{err}");
        err
    };

    // No maps and no right camera at all: the error says how to get depth.
    let none = without_depth(f, &dir, "none");
    std::fs::remove_dir_all(none.join("sequences/07/image_3")).unwrap();
    let e = fails(&run_args(f, &none, &out));
    assert!(
        e.contains("depth/sequences/07/000000.npy") && e.contains("image_3/000000.png"),
        "{e}"
    );
    assert!(
        e.contains("proood depth") && e.contains("stages.depth.model") && e.contains("Fix:"),
        "{e}"
    );
    // source = "stereo" named in pipeline.toml: the error names the key and the missing file.
    let toml = dir.join("stereo.toml");
    std::fs::write(&toml, "[stages.depth]\nsource = \"stereo\"\n").unwrap();
    let mut args = run_args(f, &none, &out);
    args.insert(1, toml.display().to_string());
    let e = fails(&args);
    assert!(
        e.contains("`stages.depth.source` = \"stereo\"")
            && e.contains("no right camera image")
            && e.contains("image_3/000000.png"),
        "{e}"
    );
    assert!(
        e.contains("sequence 07")
            && e.contains("(no folder ")
            && e.contains("Fix: put the stereo pair's right camera images into"),
        "{e}"
    );
    assert!(
        e.contains(&format!("{}", none.join("sequences/07/image_3").display())),
        "the folder is named: {e}"
    );
    let e = fails(
        &[
            "depth",
            "--data",
            none.to_str().unwrap(),
            "--sequences",
            "07",
        ]
        .map(str::to_owned),
    );
    assert!(
        e.contains("image_3/000000.png") && e.contains("no right camera image"),
        "{e}"
    );

    // A calib.txt without P3, and one whose P3 is no right camera (P2's copy).
    let no_p3 = without_depth(f, &dir, "no-p3");
    let calib = no_p3.join("sequences/07/calib.txt");
    let text = std::fs::read_to_string(&calib).unwrap();
    std::fs::write(
        &calib,
        text.lines()
            .filter(|l| !l.starts_with("P3:"))
            .map(|l| format!("{l}\n"))
            .collect::<String>(),
    )
    .unwrap();
    let e = fails(&run_args(f, &no_p3, &out));
    assert!(
        e.contains("sequences/07/calib.txt") && e.contains("missing row `P3:`"),
        "{e}"
    );
    let e = fails(
        &[
            "depth",
            "--data",
            no_p3.to_str().unwrap(),
            "--sequences",
            "07",
        ]
        .map(str::to_owned),
    );
    assert!(
        e.contains("sequences/07/calib.txt") && e.contains("P3"),
        "{e}"
    );
    let p2 = text
        .lines()
        .find(|l| l.starts_with("P2:"))
        .unwrap()
        .replacen("P2:", "P3:", 1);
    std::fs::write(
        &calib,
        text.lines()
            .map(|l| {
                if l.starts_with("P3:") {
                    format!("{p2}\n")
                } else {
                    format!("{l}\n")
                }
            })
            .collect::<String>(),
    )
    .unwrap();
    let e = fails(&run_args(f, &no_p3, &out));
    assert!(
        e.contains("sequences/07/calib.txt")
            && e.contains("P3 is not to the right of P2")
            && e.contains("Fix:"),
        "{e}"
    );
    let e = fails(
        &[
            "depth",
            "--data",
            no_p3.to_str().unwrap(),
            "--sequences",
            "07",
        ]
        .map(str::to_owned),
    );
    assert!(
        e.contains("sequences/07/calib.txt") && e.contains("baseline"),
        "{e}"
    );

    // A right image missing in the middle of the run fails that frame, naming it.
    let gap = without_depth(f, &dir, "gap");
    std::fs::remove_file(gap.join("sequences/07/image_3/000001.png")).unwrap();
    let e = fails(&run_args(f, &gap, &out));
    assert!(
        e.contains("image_3/000001.png") && e.contains("no right camera image"),
        "{e}"
    );

    // Keys that contradict each other.
    let both = dir.join("both.toml");
    std::fs::write(
        &both,
        format!(
            "[stages.depth]\nsource = \"file\"\nmodel = \"{}\"\n",
            f.model.display()
        ),
    )
    .unwrap();
    let mut args = run_args(f, &f.data, &out);
    args.insert(1, both.display().to_string());
    let e = fails(&args);
    assert!(
        e.contains("`stages.depth.source` = \"file\"")
            && e.contains("contradicts stages.depth.model"),
        "{e}"
    );
    let file_toml = dir.join("file.toml");
    std::fs::write(
        &file_toml,
        "[stages.depth]\nsource = \"file\"\nmin_depth = 3.0\n",
    )
    .unwrap();
    let mut args = run_args(f, &f.data, &out);
    args.insert(1, file_toml.display().to_string());
    let e = fails(&args);
    assert!(
        e.contains("`stages.depth.min_depth` = 3") && e.contains("source = \"stereo\" only"),
        "{e}"
    );
}

#[test]
fn proood_depth_reads_a_packed_dataset_and_refuses_bad_arguments() {
    let _turn = serial();
    let f = stereo_fixture();
    let dir = scratch("stereo-packed");
    let data = without_depth(f, &dir, "data");
    let packed = dir.join("07.mcap");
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
    // A packed file takes no new files: --out is required, and the maps are the folder's.
    let e = String::from_utf8_lossy(
        &proood(&[
            "depth",
            "--data",
            packed.to_str().unwrap(),
            "--sequences",
            "07",
        ])
        .stderr,
    )
    .into_owned();
    assert!(
        e.contains("packed .mcap") && e.contains("give --out DIR"),
        "{e}"
    );
    let from_packed = dir.join("from-packed");
    proood_ok(&[
        "depth",
        "--data",
        packed.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        from_packed.to_str().unwrap(),
    ]);
    proood_ok(&[
        "depth",
        "--data",
        data.to_str().unwrap(),
        "--sequences",
        "07",
    ]);
    assert_eq!(depth_maps(&from_packed), depth_maps(&data));

    let fails = |args: &[&str]| -> String {
        let o = proood(args);
        assert!(!o.status.success(), "{args:?} should fail");
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!e.contains("panicked"), "{e}");
        e
    };
    let d = data.to_str().unwrap();
    let e = fails(&["depth", "--data", "/nonexistent/kitti", "--sequences", "07"]);
    assert!(
        e.contains("/nonexistent/kitti") && e.contains("no such directory"),
        "{e}"
    );
    let e = fails(&["depth", "--data", d, "--sequences", "08"]);
    assert!(e.contains("sequence 08"), "{e}");
    let e = fails(&["depth", "--data", d, "--sequences", ","]);
    assert!(e.contains("--sequences is empty"), "{e}");
    let e = fails(&[
        "depth",
        "--data",
        d,
        "--sequences",
        "07",
        "--min-depth",
        "0.1",
    ]);
    assert!(
        e.contains("--min-depth 0.1") && e.contains("0.5..=100"),
        "{e}"
    );
    let e = fails(&[
        "depth",
        "--data",
        d,
        "--sequences",
        "07",
        "--frames",
        "5..9",
    ]);
    assert!(e.contains("selects no frame of sequence 07"), "{e}");
    let e = fails(&["depth", "--data", d, "--sequences", "07", "--threads", "0"]);
    assert!(e.contains("--threads 0"), "{e}");

    // The same checks of stages.depth.min_depth in a run, before any process starts.
    let toml = dir.join("near.toml");
    std::fs::write(
        &toml,
        "[stages.depth]\nsource = \"stereo\"\nmin_depth = 0.1\n",
    )
    .unwrap();
    let out = dir.join("out");
    let mut args = run_args(f, &data, &out);
    args.insert(1, toml.display().to_string());
    let e = fails(&strs(&args));
    assert!(
        e.contains("`stages.depth.min_depth` = 0.1") && e.contains("0.5..=100"),
        "{e}"
    );
    assert!(!out.join("report.json").exists());
}

#[test]
fn point_files_are_refused_for_the_projects_network() {
    let _turn = serial();
    let f = stereo_fixture();
    let dir = scratch("points-tiny");
    let data = without_depth(f, &dir, "data");
    let points = data.join("sequences_msnet3d_lidar/sequences/07");
    std::fs::create_dir_all(&points).unwrap();
    let one_point: Vec<u8> = [10.0f32, 0.0, 0.0, 1.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    for frame in 0..3 {
        std::fs::write(points.join(format!("{frame:06}.bin")), &one_point).unwrap();
    }
    let toml = dir.join("points.toml");
    std::fs::write(&toml, "[stages.depth]\nsource = \"points\"\n").unwrap();
    let out = dir.join("out");
    let mut args = run_args(f, &data, &out);
    args.insert(1, toml.display().to_string());
    let o = proood(&strs(&args));
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success() && !e.contains("panicked"), "{e}");
    assert!(
        e.contains("`stages.depth.source` = \"points\"")
            && e.contains("released network")
            && e.contains("proood model import"),
        "{e}"
    );
    assert!(!out.join("report.json").exists());
}
