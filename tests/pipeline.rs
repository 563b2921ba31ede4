//! End-to-end tests of `proood run`, running the real binary as a user would:
//! seven stage processes over shared memory, or threads; compared byte for byte with the
//! sequential reference `proood infer --threads 1`; a stage killed with SIGKILL; resume after
//! the kill; a bad pipeline.toml; frames never lost over a long sequence of small frames;
//! corrupt frames skipped or fatal as configured.

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pipeline_support::*;

/// `proood run` arguments for the fixture, 1 libtorch thread per stage.
fn run_args<'a>(f: &'a Fixture, out: &'a str, seq: &'a str, transport: &'a str) -> Vec<&'a str> {
    vec![
        "run",
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        seq,
        "--out",
        out,
        "--transport",
        transport,
        "--threads",
        "1",
    ]
}

/// `proood infer --threads 1` of a sequence into `out`.
fn infer(f: &Fixture, seq: &str, out: &Path) {
    infer_one_thread(&f.data, &f.model, seq, out);
}

/// The report's metrics without its `candidates` section, which metric state files do not
/// carry (`proood eval --merge` gives SSC, OOD and ECE only).
fn ssc_ood_ece(report: &serde_json::Value) -> serde_json::Value {
    let mut v = report.clone();
    v.as_object_mut().unwrap().remove("candidates");
    v
}

/// `proood infer` and a `proood run` over shared memory of sequence 07 with `model`, into
/// `dir/infer` and `dir/shm`.
fn infer_and_shm_run(
    f: &Fixture,
    model: &Path,
    dir: &Path,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let (reference, shm) = (dir.join("infer"), dir.join("shm"));
    let (data, model_s) = (f.data.to_str().unwrap(), model.to_str().unwrap());
    proood_ok(&[
        "infer",
        "--data",
        data,
        "--model",
        model_s,
        "--sequences",
        "07",
        "--out",
        reference.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    proood_ok(&[
        "run",
        "--data",
        data,
        "--model",
        model_s,
        "--sequences",
        "07",
        "--out",
        shm.to_str().unwrap(),
        "--transport",
        "shm",
        "--threads",
        "1",
    ]);
    (reference, shm)
}

fn profile(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("profile.json")).unwrap()).unwrap()
}

/// `proood infer --threads 1` of sequences 00 and 07 into `dir/infer`, then `proood run` with
/// `extra` flags over shared memory (`--profile`) into `dir/shm` and over threads into
/// `dir/inproc`; checks that both wrote infer's frame files and report metrics. Returns the
/// three folders and the shm run's stdout.
fn runs_equal_to_infer(
    f: &Fixture,
    dir: &Path,
    extra: &[&str],
) -> (PathBuf, PathBuf, PathBuf, String) {
    let (reference, shm, inproc) = (dir.join("infer"), dir.join("shm"), dir.join("inproc"));
    infer(f, "00,07", &reference);
    let out = proood_ok(
        &[
            run_args(f, shm.to_str().unwrap(), "00,07", "shm"),
            extra.to_vec(),
            vec!["--profile"],
        ]
        .concat(),
    );
    proood_ok(
        &[
            run_args(f, inproc.to_str().unwrap(), "00,07", "inproc"),
            extra.to_vec(),
        ]
        .concat(),
    );
    let expected = frame_outputs(&reference);
    assert_eq!(
        expected.len(),
        18,
        "6 frames x (prediction + OOD map + candidates)"
    );
    assert_same_files(&expected, &frame_outputs(&shm), "shm vs infer");
    assert_same_files(&expected, &frame_outputs(&inproc), "inproc vs infer");
    let metrics = report_metrics(&reference);
    assert_eq!(report_metrics(&shm), metrics, "shm report metrics");
    assert_eq!(report_metrics(&inproc), metrics, "inproc report metrics");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    (reference, shm, inproc, stdout)
}

#[test]
fn shm_inproc_and_infer_outputs_are_byte_identical() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("identical");
    let (reference, shm, inproc, stdout) = runs_equal_to_infer(f, &dir, &[]);
    assert!(
        stdout.contains("6 frames") && stdout.contains("7 stage processes"),
        "{stdout}"
    );
    let expected = frame_outputs(&reference);
    assert_eq!(
        expected
            .keys()
            .filter(|k| k.contains("/candidates/"))
            .count(),
        6,
        "{:?}",
        expected.keys()
    );
    let metrics = report_metrics(&reference);
    assert!(
        metrics["ssc"]["miou"].is_number() && metrics["ece"].is_object(),
        "{metrics}"
    );
    let run = report_run(&shm);
    assert_eq!(run["mode"], "pipeline");
    assert_eq!(run["frames_written"], 6);
    assert_eq!(
        run["frames_without_gt"],
        report_run(&reference)["frames_without_gt"]
    );

    // The profile: seven distinct stage processes, each with its frames and timings.
    let p = profile(&shm);
    assert_eq!(p["run"]["distinct_stage_processes"], 7, "{p}");
    assert_eq!(p["run"]["frames"], 6);
    let stages = p["stages"].as_array().unwrap();
    assert_eq!(stages.len(), 7);
    for s in stages {
        assert_eq!(s["frames"], 6, "{s}");
        assert!(s["peak_rss_bytes"].as_u64().unwrap() > 1 << 20, "{s}");
        assert!(
            s["latency_ms"]["p99"].as_f64().unwrap() >= s["latency_ms"]["p50"].as_f64().unwrap(),
            "{s}"
        );
        // Each stage's own process CPU time: some, and no more than its wall time allows
        // on the machine's cores.
        let (cpu, wall) = (s["cpu_s"].as_f64().unwrap(), s["wall_s"].as_f64().unwrap());
        let cores = std::thread::available_parallelism().unwrap().get() as f64;
        assert!(cpu > 0.0 && cpu <= wall * cores + 0.05, "{s}");
    }
    let cpu = |name: &str| {
        stages.iter().find(|s| s["stage"] == name).unwrap()["cpu_s"]
            .as_f64()
            .unwrap()
    };
    assert!(
        cpu("backbone") > cpu("decode"),
        "the backbone needs more CPU than the PNG decoding: {p}"
    );
    assert!(
        profile(&inproc)["stages"][0]["cpu_s"].is_null(),
        "no per-stage CPU time when stages share a process"
    );
    assert!(
        stages[4]["bytes_out"].as_u64().unwrap() > stages[0]["bytes_out"].as_u64().unwrap(),
        "backbone sends the most"
    );
    let trace: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shm.join("trace.json")).unwrap()).unwrap();
    let spans = trace["traceEvents"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["ph"] == "X")
        .count();
    assert_eq!(spans, 7 * 6, "one span per stage and frame");
    assert!(
        std::fs::read_to_string(shm.join("timeline.svg"))
            .unwrap()
            .starts_with("<svg")
    );

    // The run's accumulator state merges like any shard's.
    let merged = proood_ok(&[
        "eval",
        "--merge",
        shm.join("metrics.state").to_str().unwrap(),
        "--json",
        dir.join("merged.json").to_str().unwrap(),
    ]);
    assert!(merged.status.success());
    let merged: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("merged.json")).unwrap()).unwrap();
    assert_eq!(
        merged,
        ssc_ood_ece(&metrics),
        "metrics.state gives the report's metrics"
    );
    assert!(
        metrics["candidates"]["objects"]["frames"].as_u64().unwrap() > 0,
        "{metrics}"
    );
}

/// Bytes the lift stage sent over a run (its profile).
fn lift_bytes(run: &Path) -> u64 {
    let p = profile(run);
    p["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["stage"] == "lift")
        .unwrap()["bytes_out"]
        .as_u64()
        .unwrap()
}

#[test]
fn a_head_that_takes_the_depth_hits_gets_them_through_the_pipeline() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("label-hits");
    let model = dir.join("hits.safetensors");
    make_checkpoint_with(&f.data, &model, |c| c.backbone.head_depth_hits = true);
    // The hits are part of the trained head: its weight has moved from zero.
    let m = proood_model::ProoodModel::load(&model, tch::Device::Cpu).unwrap();
    let w = m.var_store().variables()["backbone.ssc_head.depth_hit.weight"]
        .abs()
        .min()
        .double_value(&[]);
    assert!(
        w > 0.0,
        "every class's hit weight trained away from zero, smallest |w| = {w}"
    );
    let (reference, shm) = infer_and_shm_run(f, &model, &dir);
    let expected = frame_outputs(&reference);
    assert_eq!(
        expected
            .keys()
            .filter(|k| k.contains("/predictions/"))
            .count(),
        3,
        "{:?}",
        expected.keys()
    );
    assert_same_files(
        &expected,
        &frame_outputs(&shm),
        "shm vs infer, a head that takes the depth hits",
    );
    assert_eq!(report_metrics(&shm), report_metrics(&reference));
    // The lift stage sent the hits: one byte (points) per label voxel a frame more than in the
    // fixture model's run (refine passes them on, or the backbone would have refused).
    let plain = dir.join("plain");
    proood_ok(&run_args(f, plain.to_str().unwrap(), "07", "shm"));
    let more = lift_bytes(&shm) - lift_bytes(&plain);
    let voxels = 3 * 64 * 64 * 8;
    assert!(
        (voxels..voxels + 3 * 256).contains(&more),
        "lift sent {more} bytes more over 3 frames"
    );
}

/// `[score] cue_norm = "scene"` in pipeline.toml reaches the score stage: the pipeline's OOD
/// maps equal `proood infer --cue-norm scene`'s, and differ from the released normalisation's.
#[test]
fn the_papers_cue_normalisation_reaches_the_score_stage() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("cue-norm");
    let toml = dir.join("pipeline.toml");
    std::fs::write(
        &toml,
        "[score]\nmethods = [\"echo\"]\nlogit_cue = \"class-mean\"\ncue_norm = \"scene\"\n",
    )
    .unwrap();
    let (data, model) = (f.data.to_str().unwrap(), f.model.to_str().unwrap());
    let (scene, released, shm) = (dir.join("scene"), dir.join("released"), dir.join("shm"));
    for (out, norm) in [(&scene, "scene"), (&released, "released")] {
        proood_ok(&[
            "infer",
            "--data",
            data,
            "--model",
            model,
            "--sequences",
            "07",
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
            "--logit-cue",
            "class-mean",
            "--cue-norm",
            norm,
        ]);
    }
    proood_ok(&[
        "run",
        toml.to_str().unwrap(),
        "--data",
        data,
        "--model",
        model,
        "--sequences",
        "07",
        "--out",
        shm.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    let expected = frame_outputs(&scene);
    assert_same_files(
        &expected,
        &frame_outputs(&shm),
        "shm vs infer, scene normalisation",
    );
    assert_eq!(report_metrics(&shm), report_metrics(&scene));
    let ood = |m: &std::collections::BTreeMap<String, Vec<u8>>| {
        m.iter()
            .filter(|(k, _)| k.contains("/ood/"))
            .map(|(_, v)| v.clone())
            .collect::<Vec<_>>()
    };
    let released_maps = frame_outputs(&released);
    assert_eq!(ood(&expected).len(), 3);
    assert!(
        ood(&expected)
            .iter()
            .zip(ood(&released_maps))
            .all(|(a, b)| *a != b),
        "every frame's map changes with the normalisation"
    );
}

/// The seen space of a fixture frame computed here, independently of the model crate, in f64:
/// each voxel centre through `P2 @ [Tr; 0 0 0 1]`, the nearest pixel, the deepest depth of its
/// 5 x 5 neighbourhood (0 = none: the whole ray is seen), seen when inside the image and no
/// deeper than that depth plus `margin`.
fn seen_reference(data: &Path, seq: &str, frame: u32, margin: f64) -> Vec<bool> {
    let ds = proood_formats::dataset::Dataset::from_file(&data.join("dataset.toml")).unwrap();
    let calib_path = data.join(format!("sequences/{seq}/calib.txt"));
    let calib = proood_formats::calib::Calib::parse(
        &std::fs::read_to_string(&calib_path).unwrap(),
        &calib_path,
    )
    .unwrap();
    let m = calib.cam2_from_velo();
    let depth_path = data.join(format!("depth/sequences/{seq}/{frame:06}.npy"));
    let depth = proood_formats::npy::read_npy::<f32>(&depth_path, None).unwrap();
    let image = proood_formats::image::read_png(
        &data.join(format!("sequences/{seq}/image_2/{frame:06}.png")),
    )
    .unwrap();
    let (w, h) = (image.width as i64, image.height as i64);
    assert_eq!(depth.len() as i64, w * h);
    let filled = |u: i64, v: i64| {
        let mut d = 0f32;
        for pv in (v - 2).max(0)..(v + 3).min(h) {
            for pu in (u - 2).max(0)..(u + 3).min(w) {
                d = d.max(depth[(pv * w + pu) as usize]);
            }
        }
        f64::from(d)
    };
    let g = ds.grid;
    let mut seen = vec![false; g.len()];
    for x in 0..g.dims[0] {
        for y in 0..g.dims[1] {
            for z in 0..g.dims[2] {
                let c = [x, y, z].map(|i| i as f64 + 0.5);
                let p: Vec<f64> = (0..3)
                    .map(|a| f64::from(g.origin[a]) + c[a] * f64::from(g.voxel_size))
                    .collect();
                let row = |r: usize| {
                    m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3]
                };
                let zc = row(2);
                if zc <= 1e-6 {
                    continue;
                }
                let (u, v) = ((row(0) / zc).round() as i64, (row(1) / zc).round() as i64);
                if u < 0 || u >= w || v < 0 || v >= h {
                    continue;
                }
                let d = filled(u, v);
                seen[g.index(x, y, z)] = d == 0.0 || zc <= d + margin;
            }
        }
    }
    seen
}

/// A score rule's two `proood infer` runs on the fixture's sequence 07 (`flags[0]` without the
/// rule, `flags[1]` with it) and the pipeline with `toml` (the rule) and `run_extra`: checks
/// that the pipeline's per-frame files and metrics equal the second run's, and returns both
/// infer output folders.
fn rule_runs(
    test: &str,
    flags: [&[&str]; 2],
    toml: &str,
    run_extra: &[&str],
) -> (PathBuf, PathBuf) {
    let f = fixture();
    let dir = scratch(test);
    let (data, model) = (f.data.to_str().unwrap(), f.model.to_str().unwrap());
    let (without, with, shm) = (dir.join("without"), dir.join("with"), dir.join("shm"));
    for (out, extra) in [(&without, flags[0]), (&with, flags[1])] {
        let base = [
            "infer",
            "--data",
            data,
            "--model",
            model,
            "--sequences",
            "07",
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
        ];
        proood_ok(&[&base[..], extra].concat());
    }
    let path = dir.join("pipeline.toml");
    std::fs::write(&path, toml).unwrap();
    let run = [
        "run",
        path.to_str().unwrap(),
        "--data",
        data,
        "--model",
        model,
        "--sequences",
        "07",
        "--out",
        shm.to_str().unwrap(),
        "--threads",
        "1",
    ];
    proood_ok(&[&run[..], run_extra].concat());
    assert_same_files(
        &frame_outputs(&with),
        &frame_outputs(&shm),
        &format!("{test}: shm vs infer"),
    );
    assert_eq!(report_metrics(&shm), report_metrics(&with));
    (without, with)
}

#[test]
fn unseen_voxels_are_floored_alike_by_the_pipeline_and_infer_and_nowhere_else() {
    let _turn = serial();
    let f = fixture();
    let (keep, floor) = rule_runs(
        "unseen",
        [
            &["--unseen", "keep", "--unseen-margin", "1.6"],
            &["--unseen", "floor", "--unseen-margin", "1.6"],
        ],
        "[score]\nunseen = \"floor\"\nunseen_margin = 1.6\n",
        &[],
    );
    let ds = proood_formats::dataset::Dataset::from_file(&f.data.join("dataset.toml")).unwrap();
    let shape = ds.grid.dims;
    let mut floored_total = 0;
    for frame in 0..3u32 {
        let map = |root: &Path| {
            proood_formats::npy::read_npy::<f32>(
                &root.join(format!("sequences/07/ood/{frame:06}.npy")),
                Some(&shape),
            )
            .unwrap()
        };
        let (k, fl) = (map(&keep), map(&floor));
        let min = k.iter().copied().fold(f32::INFINITY, f32::min);
        let seen = seen_reference(&f.data, "07", frame, 1.6);
        // Seen voxels keep their score; unseen ones are at the kept map's minimum. Voxel
        // centres within float rounding of a pixel edge or of the margin may fall either way.
        let wrong = (0..k.len())
            .filter(|&i| if seen[i] { fl[i] != k[i] } else { fl[i] != min })
            .count();
        assert!(
            wrong * 2000 <= k.len(),
            "frame {frame}: {wrong} of {} voxels disagree with the reference seen space",
            k.len()
        );
        assert!(
            fl.iter().zip(&k).all(|(a, b)| a == b || *a == min),
            "frame {frame}: a voxel changed to something other than the minimum"
        );
        let floored = fl.iter().zip(&k).filter(|(a, b)| a != b).count();
        let unseen = seen.iter().filter(|s| !**s).count();
        assert!(
            unseen * 10 > k.len() && unseen * 10 < 9 * k.len(),
            "frame {frame}: {unseen} unseen of {}",
            k.len()
        );
        floored_total += floored;
    }
    assert!(floored_total > 0, "the rule changed no voxel");
}

#[test]
fn depth_conflicts_are_occupied_alike_by_the_pipeline_and_infer_and_only_above_the_ground() {
    let _turn = serial();
    let f = fixture();
    // The fixture's head does not take the depth hits: lift computes them for the score alone.
    let recording = scratch("depth-conflict-mcap").join("07.mcap");
    let (off, on) = rule_runs(
        "depth-conflict",
        [
            &["--depth-conflict", "0", "--depth-conflict-height", "2.4"],
            &["--depth-conflict", "1", "--depth-conflict-height", "2.4"],
        ],
        "[score]\ndepth_conflict = 1\ndepth_conflict_height = 2.4\n",
        &["--mcap", recording.to_str().unwrap()],
    );
    // The recording's OOD points: one per voxel the scores saw occupied, the rule's included.
    let bytes = std::fs::read(&recording).unwrap();
    let mut ood_points = Vec::new();
    for m in proood_mcap::mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == proood_mcap::channels::OOD {
            use proood_mcap::foxglove::Decode;
            let cloud = proood_mcap::foxglove::messages::PointCloud::decode(&m.data[..]).unwrap();
            ood_points.push(cloud.data.len() / cloud.point_stride as usize);
        }
    }
    assert_eq!(ood_points.len(), 3, "one OOD cloud a frame");
    let ds = proood_formats::dataset::Dataset::from_file(&f.data.join("dataset.toml")).unwrap();
    let ground: Vec<u8> = ["road", "parking", "sidewalk", "other-ground", "terrain"]
        .iter()
        .map(|n| ds.class_id(n).unwrap())
        .collect();
    assert_eq!(
        ground.iter().map(|&g| i64::from(g)).collect::<Vec<_>>(),
        proood_model::score::SEMANTIC_KITTI_GROUND
    );
    let g = ds.grid;
    let mut claimed_total = 0;
    for frame in 0..3u32 {
        let map = |root: &Path| {
            proood_formats::npy::read_npy::<f32>(
                &root.join(format!("sequences/07/ood/{frame:06}.npy")),
                Some(&g.dims),
            )
            .unwrap()
        };
        let (a, b) = (map(&off), map(&on));
        // The predictions are the network's, with or without the rule.
        let labels = |root: &Path| {
            std::fs::read(root.join(format!("sequences/07/predictions/{frame:06}.label"))).unwrap()
        };
        assert_eq!(
            labels(&off),
            labels(&on),
            "frame {frame}: the rule changed the predictions"
        );
        let raw = labels(&on);
        let pred: Vec<u8> = raw
            .chunks(2)
            .map(|c| ds.raw_to_train(u16::from_le_bytes([c[0], c[1]])))
            .collect();
        let [min_a, min_b] = [&a, &b].map(|m| m.iter().copied().fold(f32::INFINITY, f32::min));
        let newly_scored = (0..a.len())
            .filter(|&i| a[i] == min_a && b[i] > min_b)
            .count();
        assert_eq!(
            ood_points[frame as usize],
            pred.iter().filter(|&&c| c != 0).count() + newly_scored,
            "frame {frame}: MCAP OOD points"
        );
        for x in 0..g.dims[0] {
            for y in 0..g.dims[1] {
                let top = (0..g.dims[2])
                    .rev()
                    .find(|&z| ground.contains(&pred[g.index(x, y, z)]));
                for z in 0..g.dims[2] {
                    let i = g.index(x, y, z);
                    // The rule only adds claims: every voxel scored without it is scored with it.
                    assert!(
                        a[i] == min_a || b[i] > min_b,
                        "frame {frame}: voxel {x},{y},{z} lost its score"
                    );
                    if a[i] == min_a && b[i] > min_b {
                        claimed_total += 1;
                        let above = top.map(|t| z as i64 - t as i64);
                        assert_eq!(
                            pred[i], 0,
                            "frame {frame}: newly scored voxel {x},{y},{z} is not predicted empty"
                        );
                        assert!(
                            above.is_some_and(|d| (1..=3).contains(&d)),
                            "frame {frame}: newly scored voxel {x},{y},{z} is {above:?} voxels above the column's ground"
                        );
                    }
                }
            }
        }
    }
    assert!(claimed_total > 0, "the rule scored no voxel");
}

#[test]
fn frames_are_never_lost_over_a_long_sequence() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("long");
    let reference = dir.join("infer");
    infer(f, "10", &reference);
    let out = dir.join("shm");
    // Queues of one frame: maximal backpressure at every edge.
    let toml = dir.join("p.toml");
    std::fs::write(
        &toml,
        "[stages.depth]\nqueue_depth = 1\n[stages.lift]\nqueue_depth = 1\n[stages.refine]\nqueue_depth = 1\n\
         [stages.backbone]\nqueue_depth = 1\n[stages.score]\nqueue_depth = 1\n[stages.metrics]\nqueue_depth = 1\n\
         [stages.decode]\nprefetch = 8\nthreads = 2\n",
    )
    .unwrap();
    let mut args = run_args(f, out.to_str().unwrap(), "10", "shm");
    args.insert(1, toml.to_str().unwrap());
    proood_ok(&args);
    let expected = frame_outputs(&reference);
    assert_eq!(
        expected.len(),
        120,
        "40 frames x 3 files (prediction, OOD map, candidates)"
    );
    // Every frame once, every byte as the reference computed it.
    assert_same_files(&expected, &frame_outputs(&out), "40-frame shm run vs infer");
    assert_eq!(report_metrics(&out), report_metrics(&reference));
    let p = profile(&out);
    for s in p["stages"].as_array().unwrap() {
        assert_eq!(s["frames"], 40, "{s}");
        assert_eq!(s["frames_failed"], 0, "{s}");
    }
}

/// Starts `proood ARGS EXTRA` with the stage delays `delay` (`PROOOD_DEBUG_STAGE_DELAY_MS`)
/// and waits until it has written its run record and two frames' predictions into `out`:
/// the run is then surely in the middle. Returns it and its run record.
fn start_in_the_middle(
    args: &[&str],
    extra: &[&str],
    delay: &str,
    out: &Path,
) -> (std::process::Child, serde_json::Value) {
    let mut child = Command::new(PROOOD)
        .args(args)
        .args(extra)
        .env("PROOOD_DEBUG_STAGE_DELAY_MS", delay)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let record = out.join(".proood/run.json");
    let predictions = out.join("sequences/09/predictions");
    let count = || {
        std::fs::read_dir(&predictions)
            .map(|d| d.count())
            .unwrap_or(0)
    };
    let deadline = Instant::now() + Duration::from_secs(120);
    while !(record.is_file() && count() >= 2) {
        assert!(Instant::now() < deadline, "the run did not get going");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before the kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let run = serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    (child, run)
}

#[test]
fn killed_stage_stops_the_run_cleanly_and_resume_completes_it() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("kill");
    let reference = dir.join("infer");
    infer(f, "09", &reference);
    let out = dir.join("shm");
    let args = run_args(f, out.to_str().unwrap(), "09", "shm");
    // Slow the backbone down so the run is surely in the middle when it is killed.
    let (child, run) = start_in_the_middle(&args, &[], "backbone=150", &out);
    let predictions = out.join("sequences/09/predictions");
    let count = || {
        std::fs::read_dir(&predictions)
            .map(|d| d.count())
            .unwrap_or(0)
    };
    let pids: Vec<u32> = run["stages"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect();
    let backbone = run["stages"]["backbone"].as_u64().unwrap().to_string();
    // The run's shared memory is private to this user.
    let files = shm_files_of(run["run_id"].as_str().unwrap());
    assert!(files.len() > 7, "{files:?}");
    for file in &files {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(file).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "{} has mode {mode:o}", file.display());
    }
    assert!(
        Command::new("kill")
            .args(["-9", &backbone])
            .status()
            .unwrap()
            .success()
    );
    let started = Instant::now();
    let output = child.wait_with_output().unwrap();
    let stopped_in = started.elapsed();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "a killed stage must fail the run:\n{stderr}"
    );
    assert!(
        stopped_in < Duration::from_secs(20),
        "stopping took {stopped_in:?}"
    );
    assert!(
        stderr.contains("stage `backbone`") && stderr.contains("signal 9 (SIGKILL)"),
        "{stderr}"
    );
    assert!(
        stderr.contains("last finished frame was 09/0000"),
        "{stderr}"
    );
    assert!(stderr.contains("--resume"), "says how to resume:\n{stderr}");
    for pid in &pids {
        assert!(!alive(*pid), "stage process {pid} survived the run");
    }
    let left = shm_files_of(run["run_id"].as_str().unwrap());
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    let written = count();
    assert!(
        (2..12).contains(&written),
        "{written} frames before the kill"
    );

    // Resume: the remaining frames, and the same files as an uninterrupted run.
    let resumed = proood_ok(&[args.clone(), vec!["--resume"]].concat());
    let stdout = String::from_utf8_lossy(&resumed.stdout);
    assert!(
        stdout.contains("were complete from an earlier run and kept"),
        "{stdout}"
    );
    assert_same_files(
        &frame_outputs(&reference),
        &frame_outputs(&out),
        "resumed run vs infer",
    );
    assert_eq!(
        report_metrics(&out),
        report_metrics(&reference),
        "resumed report metrics"
    );
    assert_eq!(report_run(&out)["frames_written"], 12);
}

#[test]
fn sigterm_to_the_orchestrator_stops_every_stage_and_says_how_to_resume() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("sigterm");
    let out = dir.join("shm");
    let mut child = Command::new(PROOOD)
        .args(run_args(f, out.to_str().unwrap(), "09", "shm"))
        .env("PROOOD_DEBUG_STAGE_DELAY_MS", "score=200")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let record = out.join(".proood/run.json");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !(record.is_file() && out.join("sequences/09/ood/000000.npy").is_file()) {
        assert!(
            Instant::now() < deadline && child.try_wait().unwrap().is_none(),
            "the run did not get going"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(
        Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("interrupted by signal 15 (SIGTERM)") && stderr.contains("--resume"),
        "{stderr}"
    );
    for pid in run["stages"].as_object().unwrap().values() {
        assert!(!alive(pid.as_u64().unwrap() as u32), "stage {pid} survived");
    }
    assert!(shm_files_of(run["run_id"].as_str().unwrap()).is_empty());
}

#[test]
fn a_typo_in_pipeline_toml_fails_before_any_process_starts() {
    let f = fixture();
    let dir = scratch("typo");
    let out = dir.join("out");
    let toml = dir.join("pipeline.toml");
    std::fs::write(
        &toml,
        format!(
            "[run]\nout = \"{}\"\n\n[stages.lift]\nthreads = 1\nqueue_dept = 2\n",
            out.display()
        ),
    )
    .unwrap();
    let o = proood(&[
        "run",
        toml.to_str().unwrap(),
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("unknown field `queue_dept`")
            && stderr.contains("line 6")
            && stderr.contains("queue_depth"),
        "{stderr}"
    );
    assert!(
        !out.exists(),
        "nothing may be written before the configuration is valid"
    );

    // A value error names the key and the fix; so does a checkpoint of another grid.
    std::fs::write(&toml, "[run]\non_frame_error = \"ignore\"\n").unwrap();
    let o = proood(&[
        "run",
        toml.to_str().unwrap(),
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("`run.on_frame_error`") && stderr.contains("Fix:"),
        "{stderr}"
    );
    let other = dir.join("other-grid");
    proood_ok(&[
        "synth",
        "--out",
        other.to_str().unwrap(),
        "--sequences",
        "07",
        "--frames",
        "1",
        "--grid",
        "16,16,4",
        "--image",
        "64x32",
    ]);
    let o = proood(&[
        "run",
        "--data",
        other.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("`--model`")
            && stderr.contains("[64, 64, 8] grid")
            && stderr.contains("16x16x4"),
        "{stderr}"
    );
    assert!(!out.exists());
}

#[test]
fn a_corrupt_frame_is_skipped_or_fatal_as_configured() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("corrupt");
    // A copy of sequence 07 whose frame 1 is not a PNG.
    let data = dir.join("data");
    for sub in ["sequences/07", "depth/sequences/07", "labels/07"] {
        copy_dir(&f.data.join(sub), &data.join(sub));
    }
    std::fs::copy(f.data.join("dataset.toml"), data.join("dataset.toml")).unwrap();
    std::fs::write(data.join("sequences/07/image_2/000001.png"), b"not a png").unwrap();
    let out = dir.join("skip");
    let base = |out: &str| -> Vec<String> {
        [
            "run",
            "--data",
            data.to_str().unwrap(),
            "--model",
            f.model.to_str().unwrap(),
            "--sequences",
            "07",
            "--out",
            out,
            "--threads",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let mut skip = base(out.to_str().unwrap());
    skip.extend(["--on-frame-error".into(), "skip".into()]);
    let o = proood_ok(&skip.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("1 frame(s) skipped"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let run = report_run(&out);
    let skipped = run["frames_skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{run}");
    assert_eq!(skipped[0][0], "07/000001");
    assert!(
        skipped[0][1].as_str().unwrap().contains("000001.png"),
        "{run}"
    );
    assert_eq!(run["frames_written"], 2);
    assert!(!out.join("sequences/07/predictions/000001.label").exists());
    assert!(
        std::fs::read_to_string(out.join("report.md"))
            .unwrap()
            .contains("Skipped frames")
    );

    let fail = dir.join("fail");
    let o = proood(
        &base(fail.to_str().unwrap())
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("stage `decode`")
            && stderr.contains("000001.png")
            && stderr.contains("failed on frame 07/000001"),
        "{stderr}"
    );
}

/// ECE in both protocols: ours (`ece`, GT OOD voxels left out) and the released helper's
/// (`ece_released`, every voxel but 255), side by side in report.json, in report.md's table
/// with the line saying which is which, and in `proood eval --merge` of the run's state,
/// exactly. Sequence 07 has planted anomalies, so the two differ.
#[test]
fn the_report_gives_ece_in_both_protocols_and_they_differ_where_there_are_anomalies() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("ece-protocols");
    let out = dir.join("run");
    proood_ok(&run_args(f, out.to_str().unwrap(), "07", "inproc"));
    let metrics = report_metrics(&out);
    assert!(
        metrics["ood"]["positives"].as_u64().unwrap() > 0,
        "sequence 07 has GT OOD voxels: {metrics}"
    );
    let (ours, released) = (&metrics["ece"], &metrics["ece_released"]);
    for variant in ["sem", "tail", "geo"] {
        let (a, b) = (ours[variant].as_f64(), released[variant].as_f64());
        assert!(
            a.is_some_and(|v| (0.0..=1.0).contains(&v))
                && b.is_some_and(|v| (0.0..=1.0).contains(&v)),
            "{variant}: {metrics}"
        );
    }
    assert_ne!(
        ours["sem"], released["sem"],
        "GT OOD voxels are in the released sem figure only: {metrics}"
    );
    assert_ne!(ours["geo"], released["geo"], "{metrics}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let pct = |v: &serde_json::Value| format!("{:.2}", 100.0 * v.as_f64().unwrap());
    for (row, e) in [("proood", ours), ("released", released)] {
        let want = format!(
            "| {row} | {} | {} | {} |",
            pct(&e["sem"]),
            pct(&e["tail"]),
            pct(&e["geo"])
        );
        assert!(md.contains(&want), "{want} missing from report.md:\n{md}");
    }
    assert!(
        md.contains("| Protocol | ECE sem | ECE tail | ECE geo |")
            && md.contains("`ece_released`")
            && md.contains("leaves ground-truth OOD voxels out"),
        "{md}"
    );

    // `proood eval --merge` of the run's state: the same figures, both protocols printed.
    let json = dir.join("merged.json");
    let o = proood_ok(&[
        "eval",
        "--merge",
        out.join("metrics.state").to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let merged: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(merged["ece"], metrics["ece"]);
    assert_eq!(merged["ece_released"], metrics["ece_released"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("| released |")
            && stdout.contains("| proood |")
            && stdout.contains("`ece_released`"),
        "{stdout}"
    );
}

#[test]
fn the_fixture_model_gives_varied_outputs() {
    // Byte-identity of constant maps would prove little: the fixture's model must predict
    // several classes and many distinct OOD scores.
    let _turn = serial();
    let f = fixture();
    let dir = scratch("varied");
    infer(f, "07", &dir);
    let label = std::fs::read(dir.join("sequences/07/predictions/000000.label")).unwrap();
    let mut classes: Vec<u16> = label
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    classes.sort_unstable();
    classes.dedup();
    assert!(classes.len() >= 3, "predicted raw classes {classes:?}");
    let npy = std::fs::read(dir.join("sequences/07/ood/000000.npy")).unwrap();
    let body = &npy[npy.len() - 64 * 64 * 8 * 4..];
    let mut scores: Vec<u32> = body
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    scores.sort_unstable();
    scores.dedup();
    assert!(scores.len() > 1000, "{} distinct OOD scores", scores.len());
}

#[test]
fn a_torchscript_depth_model_gives_the_same_outputs_as_the_same_precomputed_depth() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("depth-model");
    // Two copies of sequence 07 without its depth maps: one gets a TorchScript model
    // returning 10 m everywhere, the other precomputed maps of 10 m written by numpy.
    let (with_model, with_maps) = (dir.join("model-data"), dir.join("maps-data"));
    for data in [&with_model, &with_maps] {
        for sub in ["sequences/07", "labels/07"] {
            copy_dir(&f.data.join(sub), &data.join(sub));
        }
        std::fs::copy(f.data.join("dataset.toml"), data.join("dataset.toml")).unwrap();
        // No right camera either, so that nothing but the model gives depth.
        std::fs::remove_dir_all(data.join("sequences/07/image_3")).unwrap();
    }
    let script = format!(
        "import torch, numpy as np, os\n\
         class Depth(torch.nn.Module):\n\
         \x20   def forward(self, image):\n\
         \x20       return torch.full_like(image[:, :1], 10.0)\n\
         torch.jit.trace(Depth(), torch.zeros(1, 3, 48, 160)).save('{model}')\n\
         os.makedirs('{maps}/depth/sequences/07', exist_ok=True)\n\
         for i in range(3):\n\
         \x20   np.save('{maps}/depth/sequences/07/%06d.npy' % i, np.full((48, 160), 10.0, dtype=np.float32))\n",
        model = dir.join("depth.pt").display(),
        maps = with_maps.display()
    );
    let python = std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".into());
    let st = Command::new(&python)
        .args(["-c", &script])
        .output()
        .unwrap_or_else(|e| panic!("{python} (set PROOOD_PYTHON, see scripts/env.sh): {e}"));
    assert!(
        st.status.success(),
        "{python} with torch and numpy is required (source scripts/env.sh):\n{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let toml = dir.join("p.toml");
    std::fs::write(
        &toml,
        format!(
            "[stages.depth]\nmodel = \"{}\"\n",
            dir.join("depth.pt").display()
        ),
    )
    .unwrap();
    let (a, b) = (dir.join("a"), dir.join("b"));
    let run = |data: &Path, out: &Path, pipeline: Option<&Path>| {
        let mut args = vec!["run".to_owned()];
        args.extend(pipeline.map(|p| p.display().to_string()));
        for (k, v) in [
            ("--data", data.display().to_string()),
            ("--model", f.model.display().to_string()),
            ("--sequences", "07".into()),
            ("--out", out.display().to_string()),
            ("--threads", "1".into()),
        ] {
            args.push(k.into());
            args.push(v);
        }
        proood_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    };
    // Without the model the first copy has no depth at all: refused before starting.
    let o = proood(&[
        "run",
        "--data",
        with_model.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        a.to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("stages.depth.model"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    run(&with_model, &a, Some(&toml));
    run(&with_maps, &b, None);
    assert_eq!(
        frame_outputs(&a).len(),
        9,
        "3 frames x (prediction, OOD map, candidates)"
    );
    assert_same_files(
        &frame_outputs(&a),
        &frame_outputs(&b),
        "TorchScript depth vs the same depth precomputed",
    );
}

#[test]
fn shards_cover_the_run_and_their_states_merge_into_the_whole_runs_metrics() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("shards");
    let reference = dir.join("infer");
    infer(f, "00,07", &reference);
    let out = dir.join("out");
    // Shard 0 from the flag, shard 1 from a Kubernetes Indexed Job's environment.
    proood_ok(
        &[
            run_args(f, out.to_str().unwrap(), "00,07", "shm"),
            vec!["--shard", "0/2"],
        ]
        .concat(),
    );
    let o = Command::new(PROOOD)
        .args(run_args(f, out.to_str().unwrap(), "00,07", "inproc"))
        .env("JOB_COMPLETION_INDEX", "1")
        .env("JOB_COMPLETION_COUNT", "2")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(report_run(&out.join("shard-0-of-2"))["frames_written"], 3);
    assert_eq!(report_run(&out.join("shard-1-of-2"))["frames_written"], 3);
    assert_same_files(
        &frame_outputs(&reference),
        &frame_outputs(&out),
        "two shards vs infer",
    );
    let merged = dir.join("merged.json");
    proood_ok(&[
        "eval",
        "--merge",
        out.join("shard-0-of-2/metrics.state").to_str().unwrap(),
        out.join("shard-1-of-2/metrics.state").to_str().unwrap(),
        "--json",
        merged.to_str().unwrap(),
    ]);
    let merged: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&merged).unwrap()).unwrap();
    assert_eq!(
        merged,
        ssc_ood_ece(&report_metrics(&reference)),
        "merged shards = the whole run"
    );
}

/// The replicas of the replicated run below: every way two neighbouring stages can pair up
/// (1 -> 2 dealt, 2 -> 3, 3 -> 1 merged, 1 -> 2, 2 -> 1).
const REPLICAS: [&str; 6] = [
    "--replicas",
    "lift=2",
    "--replicas",
    "refine=3",
    "--replicas",
    "score=2",
];

#[test]
fn replicated_stages_write_the_bytes_of_infer_and_show_each_replica() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("replicas");
    let (_, shm, _, stdout) = runs_equal_to_infer(f, &dir, &REPLICAS);
    assert!(stdout.contains("11 stage processes"), "{stdout}");

    // The profile: one entry and process per replica, frames dealt round-robin.
    let p = profile(&shm);
    assert_eq!(p["run"]["distinct_stage_processes"], 11, "{p}");
    let stages = p["stages"].as_array().unwrap();
    let of = |name: &str| -> Vec<&serde_json::Value> {
        stages.iter().filter(|s| s["stage"] == name).collect()
    };
    for (name, replicas) in [
        ("decode", 1),
        ("depth", 1),
        ("lift", 2),
        ("refine", 3),
        ("backbone", 1),
        ("score", 2),
        ("metrics", 1),
    ] {
        let r = of(name);
        assert_eq!(r.len(), replicas, "{name}: {p}");
        for (i, s) in r.iter().enumerate() {
            assert_eq!(s["replica"], i, "{s}");
            assert_eq!(s["replicas"], replicas, "{s}");
            assert_eq!(
                s["frames"],
                6 / replicas,
                "{name} replica {i} gets every {replicas}th frame: {s}"
            );
        }
    }
    let lanes: Vec<u64> = p["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["lanes"].as_u64().unwrap())
        .collect();
    assert_eq!(lanes, [1, 2, 6, 3, 2, 2], "{p}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shm.join(".proood/run.json")).unwrap())
            .unwrap();
    for key in [
        "decode", "lift.0", "lift.1", "refine.2", "score.1", "metrics",
    ] {
        assert!(record["stages"][key].is_u64(), "{key} in {record}");
    }
    // The trace: a track per replica, each frame's span on the replica that took it.
    let trace: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shm.join("trace.json")).unwrap()).unwrap();
    let events = trace["traceEvents"].as_array().unwrap();
    let track = |name: &str| {
        events
            .iter()
            .find(|e| e["ph"] == "M" && e["name"] == "thread_name" && e["args"]["name"] == name)
            .unwrap_or_else(|| panic!("no track {name}"))["tid"]
            .clone()
    };
    let spans_of = |tid: &serde_json::Value| {
        events
            .iter()
            .filter(|e| e["ph"] == "X" && &e["tid"] == tid)
            .count()
    };
    assert_eq!(spans_of(&track("refine.1")), 2);
    assert_eq!(spans_of(&track("score.0")), 3);
    assert_eq!(events.iter().filter(|e| e["ph"] == "X").count(), 7 * 6);
    let svg = std::fs::read_to_string(shm.join("timeline.svg")).unwrap();
    assert!(
        svg.contains(">refine.2</text>"),
        "the timeline has a row per replica"
    );
}

#[test]
fn a_killed_replica_is_named_and_the_run_resumes_with_other_replicas() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("kill-replica");
    let reference = dir.join("infer");
    infer(f, "09", &reference);
    let out = dir.join("shm");
    let args = run_args(f, out.to_str().unwrap(), "09", "shm");
    let (child, run) = start_in_the_middle(&args, &["--replicas", "score=2"], "score=150", &out);
    let written = out.join("sequences/09/ood");
    let count = || std::fs::read_dir(&written).map(|d| d.count()).unwrap_or(0);
    let victim = run["stages"]["score.1"].as_u64().unwrap().to_string();
    assert!(
        Command::new("kill")
            .args(["-9", &victim])
            .status()
            .unwrap()
            .success()
    );
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("stage `score.1`") && stderr.contains("signal 9 (SIGKILL)"),
        "the replica is named:\n{stderr}"
    );
    for pid in run["stages"].as_object().unwrap().values() {
        assert!(!alive(pid.as_u64().unwrap() as u32), "stage {pid} survived");
    }
    assert!(shm_files_of(run["run_id"].as_str().unwrap()).is_empty());
    assert!(count() < 12, "the run was stopped in the middle");

    // Resume with three replicas instead of two: the replicas are not part of the result.
    proood_ok(&[args.clone(), vec!["--resume", "--replicas", "score=3"]].concat());
    assert_same_files(
        &frame_outputs(&reference),
        &frame_outputs(&out),
        "resumed replicated run vs infer",
    );
    assert_eq!(report_metrics(&out), report_metrics(&reference));
    assert_eq!(report_run(&out)["frames_written"], 12);
}

#[test]
fn merge_refuses_a_missing_a_doubled_a_foreign_or_an_unfinished_shard() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("merge");
    let reference = dir.join("infer");
    infer(f, "00,07", &reference);
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    for shard in ["0/3", "1/3", "2/3"] {
        proood_ok(&[run_args(f, o, "00,07", "inproc"), vec!["--shard", shard]].concat());
    }
    let refused = |args: &[&str], needles: &[&str]| {
        let r = proood(&[&["merge"], args].concat());
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success(), "merge {args:?} must fail");
        for n in needles {
            assert!(stderr.contains(n), "merge {args:?}: no {n:?} in\n{stderr}");
        }
        assert!(!out.join("report.json").exists() && !out.join("merge.json").exists());
    };
    // A missing shard.
    let aside = dir.join("aside");
    std::fs::rename(out.join("shard-2-of-3"), &aside).unwrap();
    refused(&[o], &["shard 2 of 3", "missing", "--shard 2/3"]);
    std::fs::rename(&aside, out.join("shard-2-of-3")).unwrap();
    // One given twice.
    let one = out.join("shard-1-of-3");
    refused(
        &[o, one.to_str().unwrap()],
        &["shard 1 of 3", "given twice"],
    );
    // Shards of another configuration and of another model.
    let other = dir.join("other");
    let other_s = other.to_str().unwrap();
    proood_ok(
        &[
            run_args(f, other_s, "00,07", "inproc"),
            vec!["--shard", "1/3", "--candidates-threshold", "0.9"],
        ]
        .concat(),
    );
    let mixed = [
        out.join("shard-0-of-3"),
        other.join("shard-1-of-3"),
        out.join("shard-2-of-3"),
    ];
    let mixed: Vec<&str> = mixed.iter().map(|p| p.to_str().unwrap()).collect();
    refused(
        &mixed,
        &[
            "shard 1 of 3",
            "candidates_threshold",
            "threshold 0.9",
            "Fix:",
        ],
    );
    let model = dir.join("copy.safetensors");
    std::fs::copy(&f.model, &model).unwrap();
    let mut args = run_args(f, other_s, "00,07", "inproc");
    let m = args.iter().position(|a| *a == "--model").unwrap();
    args[m + 1] = model.to_str().unwrap();
    proood_ok(&[args, vec!["--shard", "1/3"]].concat());
    refused(&mixed, &["shard 1 of 3", "checkpoint", "copy.safetensors"]);
    // A shard of a run in another number of shards.
    proood_ok(&[run_args(f, o, "00,07", "inproc"), vec!["--shard", "0/2"]].concat());
    refused(&[o], &["shard 0 of 3", "run in 3 shards", "in 2"]);
    std::fs::remove_dir_all(out.join("shard-0-of-2")).unwrap();
    // A shard that did not finish.
    let report = out.join("shard-0-of-3/report.json");
    std::fs::rename(&report, dir.join("report.json")).unwrap();
    refused(&[o], &["shard 0 of 3", "not finished", "--resume"]);
    std::fs::rename(dir.join("report.json"), &report).unwrap();

    // Every shard once: the whole run's report, as one run's.
    let merged = proood_ok(&["merge", o]);
    assert!(String::from_utf8_lossy(&merged.stdout).contains("3 shards, 6 frames"));
    assert_eq!(
        report_metrics(&out),
        report_metrics(&reference),
        "merged report"
    );
    assert!(
        std::fs::read(out.join("metrics.state")).unwrap()
            == std::fs::read(reference.join("metrics.state")).unwrap(),
        "the merged metrics.state is the single run's, byte for byte"
    );
    assert_eq!(report_run(&out)["mode"], "merge");
    assert_eq!(report_run(&out)["frames_written"], 6);
    assert_same_files(
        &frame_outputs(&reference),
        &frame_outputs(&out),
        "shards vs infer",
    );
    let status = proood_ok(&["status", o, "--json"]);
    let s: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(
        (s["complete"].clone(), s["merged"].clone()),
        (true.into(), true.into()),
        "{s}"
    );
}

/// The values of `key: value` lines of a manifest, and the items of its `args:` lists.
fn manifest(path: &str) -> (Vec<(String, String)>, Vec<String>) {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap();
    let (mut keys, mut args, mut in_args) = (Vec::new(), Vec::new(), false);
    for line in text.lines().filter(|l| !l.trim_start().starts_with('#')) {
        let t = line.trim();
        if let Some(list) = t.strip_prefix("args: [") {
            args.extend(
                list.trim_end_matches(']')
                    .split(',')
                    .map(|a| a.trim().to_owned()),
            );
        } else if t == "args:" {
            in_args = true;
        } else if in_args && t.starts_with("- ") {
            args.push(t[2..].trim_matches('"').to_owned());
        } else {
            in_args = false;
            if let Some((k, v)) = t.trim_start_matches("- ").split_once(": ") {
                keys.push((k.to_owned(), v.trim_matches('"').to_owned()));
            }
        }
    }
    (keys, args)
}

#[test]
fn the_kubernetes_indexed_job_and_its_merge_job_run_the_shards_and_merge_them() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("kubernetes");
    let (keys, args) = manifest("deploy/kubernetes/proood-shards.yaml");
    let key = |k: &str| {
        keys.iter()
            .find(|(a, _)| a == k)
            .map(|(_, v)| v.clone())
            .unwrap_or_else(|| panic!("no {k}"))
    };
    assert_eq!(key("completionMode"), "Indexed");
    let count = key("completions");
    assert_eq!(
        keys.iter()
            .find(|(_, v)| *v == "JOB_COMPLETION_COUNT")
            .map(|_| ()),
        Some(())
    );
    assert_eq!(
        key("value"),
        count,
        "JOB_COMPLETION_COUNT must equal completions"
    );
    assert_eq!(args[0], "run");
    assert!(
        args.windows(2).any(|w| w == ["--shard", "auto"]) && args.contains(&"--resume".to_owned()),
        "{args:?}"
    );
    // The pod's command on the fixture: its paths mapped onto the test's folders.
    let pipeline = dir.join("pipeline.toml");
    std::fs::write(&pipeline, "").unwrap();
    let out = dir.join("out");
    let map = |a: &str| match a {
        "/config/pipeline.toml" => pipeline.to_str().unwrap().to_owned(),
        "/data/semantic-kitti" => f.data.to_str().unwrap().to_owned(),
        "/out/run" => out.to_str().unwrap().to_owned(),
        "08" => "10".to_owned(),
        other => other.to_owned(),
    };
    let pod: Vec<String> = args.iter().map(|a| map(a)).collect();
    let extra = [
        "--model",
        f.model.to_str().unwrap(),
        "--frames",
        "0..16",
        "--transport",
        "inproc",
        "--threads",
        "1",
    ];
    let n: u32 = count.parse().unwrap();
    for index in 0..n {
        let o = Command::new(PROOOD)
            .args(&pod)
            .args(extra)
            .env("JOB_COMPLETION_INDEX", index.to_string())
            .env("JOB_COMPLETION_COUNT", &count)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "pod {index}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            out.join(format!("shard-{index}-of-{n}/shard.json"))
                .is_file()
        );
    }
    let (_, merge_args) = manifest("deploy/kubernetes/proood-merge.yaml");
    assert_eq!(merge_args, ["merge", "/out/run"]);
    let merge: Vec<String> = merge_args.iter().map(|a| map(a)).collect();
    let m: Vec<&str> = merge.iter().map(String::as_str).collect();
    proood_ok(&m);
    let reference = dir.join("infer");
    proood_ok(&[
        "infer",
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        "10",
        "--frames",
        "0..16",
        "--out",
        reference.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    assert_eq!(
        report_metrics(&out),
        report_metrics(&reference),
        "the merge job's report"
    );
    assert_same_files(
        &frame_outputs(&reference),
        &frame_outputs(&out),
        "Indexed Job vs infer",
    );
}
