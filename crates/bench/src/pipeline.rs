//! `proood bench pipeline | transports | memory`: the real `proood run` against its
//! baselines, all started as child processes of the `proood` executable on datasets written
//! by `proood synth` into the scratch folder.
//!
//! - pipeline: end-to-end fps of `proood run` (shm, 1 libtorch thread per stage, the `tiny`
//!   checkpoint, full-size synthetic frames) against (a) its slowest stage alone: frames /
//!   that stage's busy time in the same run, read from `profile.json` (goal >= 0.95), (b)
//!   the sequential reference `proood infer --threads 1` (one frame in flight), (c) what a
//!   user would otherwise run, `proood infer` with its default threads (every core; goal
//!   >= 1.5), and (d) the lower of (a) and the core limit, cores / CPU seconds of all stages
//!   per frame (from each stage process's getrusage), which is what bounds a run with fewer
//!   cores than stages; then the CPU seconds a frame of every stage and of all (target
//!   <= 0.6 for `tiny`), and the roofline ratio: the model's analytic FLOPs (`proood model
//!   info`) at this CPU's measured one-thread conv3d rate, over the CPU seconds a frame of
//!   the model stages (lift, refine, backbone, score); and the same run with the slowest
//!   stage at two replicas (`--replicas STAGE=2`) against `proood infer` with its default
//!   threads;
//! - transports: the same run over `--transport shm` vs `--transport inproc` (goal: shm
//!   within 2 %);
//! - memory: peak RSS (VmHWM, `profile.json` `peak_rss_bytes`) of every stage process for
//!   10 N vs N frames of a small grid (64 x 64 x 8, 160 x 48 images, an untrained `tiny`
//!   checkpoint made for that grid; goal: flat, ratio <= 1.05), three interleaved
//!   repetitions of each so that noise can be told from growth.
//!
//! The pipeline section also gives the run's rate once full: frames after the slowest stage's
//! first over the time between its first and last frame, from the run's `trace.json`.
//!
//! fps of a run is `profile.json` `run.fps`: frames over the time from the start signal
//! (every stage loaded and ready) to the last stage's exit; `proood infer`'s is its
//! `report.json` `run.fps` (model loading not counted either).

use std::path::{Path, PathBuf};
use std::process::Command;

use proood_formats::dataset::Dataset;
use proood_model::{ModelConfig, ProoodModel};
use serde_json::Value;

use crate::Ctx;
use crate::error::{BenchError, Result, io, measurement};
use crate::report::Section;
use crate::stats::{Better, Figure};

/// What one `proood run` reported.
#[derive(Clone, Debug)]
pub struct RunFacts {
    /// Frames per second of the run.
    pub fps: f64,
    /// Frames.
    pub frames: u64,
    /// Every stage.
    pub stages: Vec<StageFacts>,
    /// The pipeline's rate once full: frames after the slowest stage's first over the time
    /// from the end of its first frame to the end of its last (`trace.json` of `--profile`);
    /// `None` without a trace or with fewer than two frames.
    pub steady_fps: Option<f64>,
}

/// What `profile.json` says of one stage.
#[derive(Clone, Debug)]
pub struct StageFacts {
    /// Stage name.
    pub name: String,
    /// Time in the stage's own code, seconds.
    pub busy_s: f64,
    /// Frames it processed.
    pub frames: u64,
    /// Peak RSS of its process.
    pub peak_rss_bytes: u64,
    /// CPU time of its process during the loop (shm runs), seconds.
    pub cpu_s: Option<f64>,
}

impl RunFacts {
    /// The stage with the largest busy time per frame over its replicas (divided by their
    /// number), and its fps alone: its frames over the mean busy time of its replicas.
    pub fn slowest(&self) -> Option<(String, f64)> {
        let mut names: Vec<&str> = self.stages.iter().map(|s| s.name.as_str()).collect();
        names.dedup();
        names
            .into_iter()
            .filter_map(|name| {
                let of: Vec<&StageFacts> = self.stages.iter().filter(|s| s.name == name).collect();
                let frames: u64 = of.iter().map(|s| s.frames).sum();
                let busy: f64 = of.iter().map(|s| s.busy_s).sum::<f64>() / of.len() as f64;
                (frames > 0 && busy > 0.0).then(|| (name.to_owned(), frames as f64 / busy))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// The fps the machine's `cores` could give if they did nothing but the stages' work:
    /// cores / (CPU seconds of all stages per frame). `None` without per-stage CPU times.
    pub fn core_bound_fps(&self, cores: usize) -> Option<f64> {
        let cpu: f64 = self.stages.iter().map(|s| s.cpu_s).sum::<Option<f64>>()?;
        (cpu > 0.0 && self.frames > 0).then(|| cores as f64 * self.frames as f64 / cpu)
    }
}

/// The runs shared by the `pipeline` and `transports` sections.
#[derive(Clone, Debug)]
pub struct Runs {
    /// Frames per run.
    pub frames: usize,
    /// `proood infer --threads 1` fps per repetition.
    pub infer_fps: Vec<f64>,
    /// `proood infer` with its default threads (every core) fps per repetition.
    pub infer_default_fps: Vec<f64>,
    /// The model's analytic GFLOP a frame (`proood model info`).
    pub model_gflop: f64,
    /// This CPU's one-thread conv3d GFLOP/s, per repetition.
    pub conv3d_gflops: Vec<f64>,
    /// `proood run --transport shm` per repetition.
    pub shm: Vec<RunFacts>,
    /// `proood run --transport inproc` per repetition.
    pub inproc: Vec<RunFacts>,
    /// The stage given two replicas (the slowest of the first shm run).
    pub replicated_stage: String,
    /// `proood run --transport shm --replicas <stage>=2` per repetition.
    pub replicated: Vec<RunFacts>,
}

/// Runs `proood ARGS`, failing with the end of its stderr.
fn proood(ctx: &Ctx, args: &[&str]) -> Result<()> {
    let out = Command::new(&ctx.exe)
        .args(args)
        .output()
        .map_err(|e| BenchError::Child {
            what: format!("{} {}", ctx.exe.display(), args.join(" ")),
            detail: e.to_string(),
        })?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: String = err
            .lines()
            .rev()
            .take(8)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n");
        return Err(BenchError::Child {
            what: format!("proood {}", args.join(" ")),
            detail: format!("{}: {tail}", out.status),
        });
    }
    Ok(())
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| BenchError::Json {
        path: path.to_owned(),
        field: "(file)".into(),
        problem: e.to_string(),
    })
}

fn field<'a>(v: &'a Value, path: &Path, pointer: &str) -> Result<&'a Value> {
    v.pointer(pointer).ok_or_else(|| BenchError::Json {
        path: path.to_owned(),
        field: pointer.into(),
        problem: "missing".into(),
    })
}

fn f64_at(v: &Value, path: &Path, pointer: &str) -> Result<f64> {
    field(v, path, pointer)?
        .as_f64()
        .ok_or_else(|| BenchError::Json {
            path: path.to_owned(),
            field: pointer.into(),
            problem: "not a number".into(),
        })
}

/// Reads `OUT/profile.json` of a finished run.
pub fn read_profile(out: &Path) -> Result<RunFacts> {
    let path = out.join("profile.json");
    let v = read_json(&path)?;
    let stages = field(&v, &path, "/stages")?
        .as_array()
        .ok_or_else(|| BenchError::Json {
            path: path.clone(),
            field: "stages".into(),
            problem: "not an array".into(),
        })?
        .iter()
        .map(|s| StageFacts {
            name: s["stage"].as_str().unwrap_or("?").to_owned(),
            busy_s: s["busy_s"].as_f64().unwrap_or(0.0),
            frames: s["frames"].as_u64().unwrap_or(0),
            peak_rss_bytes: s["peak_rss_bytes"].as_u64().unwrap_or(0),
            cpu_s: s["cpu_s"].as_f64(),
        })
        .collect();
    let mut facts = RunFacts {
        fps: f64_at(&v, &path, "/run/fps")?,
        frames: f64_at(&v, &path, "/run/frames")? as u64,
        stages,
        steady_fps: None,
    };
    let trace = out.join("trace.json");
    if let (Some((slowest, _)), true) = (facts.slowest(), trace.is_file()) {
        facts.steady_fps = steady_fps(&read_json(&trace)?, &slowest);
    }
    Ok(facts)
}

/// The steady rate of `stage` in a Chrome trace (`proood run --profile`): its complete
/// events ("ph": "X", one per frame, in the process its "thread_name" metadata names), as
/// (n - 1) / (end of the last - end of the first).
pub fn steady_fps(trace: &Value, stage: &str) -> Option<f64> {
    let events = trace["traceEvents"].as_array()?;
    let pid = events
        .iter()
        .find(|e| e["ph"] == "M" && e["name"] == "thread_name" && e["args"]["name"] == stage)
        .and_then(|e| e["pid"].as_u64())?;
    let mut ends: Vec<f64> = events
        .iter()
        .filter(|e| e["ph"] == "X" && e["pid"].as_u64() == Some(pid))
        .filter_map(|e| Some(e["ts"].as_f64()? + e["dur"].as_f64()?))
        .collect();
    ends.sort_by(f64::total_cmp);
    let span_s = (ends.last()? - ends.first()?) / 1e6;
    (ends.len() >= 2 && span_s > 0.0).then(|| (ends.len() - 1) as f64 / span_s)
}

/// An empty pipeline file in the scratch folder, so every setting is a built-in default
/// or a flag (never the caller's ./pipeline.toml).
fn empty_pipeline(ctx: &Ctx) -> Result<PathBuf> {
    let p = ctx.work.join("bench-pipeline.toml");
    std::fs::write(&p, "# proood bench: built-in defaults, flags override\n").map_err(io(&p))?;
    Ok(p)
}

fn run_pipeline(
    ctx: &Ctx,
    data: &Path,
    model: &Path,
    out: &Path,
    transport: &str,
    frames: Option<&str>,
    replicas: Option<&str>,
) -> Result<RunFacts> {
    let _ = std::fs::remove_dir_all(out);
    let file = empty_pipeline(ctx)?;
    let (file, data, model, out) = (
        file.display().to_string(),
        data.display().to_string(),
        model.display().to_string(),
        out.display().to_string(),
    );
    let mut args = vec![
        "run",
        &file,
        "--data",
        &data,
        "--sequences",
        "07",
        "--model",
        &model,
        "--out",
        &out,
        "--transport",
        transport,
        "--threads",
        "1",
        "--profile",
    ];
    if let Some(f) = frames {
        args.extend(["--frames", f]);
    }
    if let Some(r) = replicas {
        args.extend(["--replicas", r]);
    }
    proood(ctx, &args)?;
    read_profile(Path::new(&out))
}

/// Writes the full-size synthetic set and measures every run of `pipeline` / `transports`.
pub fn measure(ctx: &Ctx) -> Result<Runs> {
    // 40 frames: filling and draining the seven-stage pipeline (about one frame's time through
    // the stages before the slowest, and one after) was a tenth of an 8-frame run and, once
    // the stages got faster, 5 % of a 24-frame one (BENCHMARKS.md).
    let frames = if ctx.quick { 2 } else { 40 };
    let reps = if ctx.quick { 1 } else { 3 };
    if !ctx.model.is_file() {
        return Err(measurement(
            "pipeline",
            format!(
                "checkpoint {} not found: run from the repository root or pass --model",
                ctx.model.display()
            ),
        ));
    }
    let data = ctx.work.join("pipeline-data");
    let _ = std::fs::remove_dir_all(&data);
    let d = data.display().to_string();
    proood(
        ctx,
        &[
            "synth",
            "--out",
            &d,
            "--sequences",
            "07",
            "--ood-sequences",
            "07",
            "--frames",
            &frames.to_string(),
        ],
    )?;
    let config = proood_model::Checkpoint::read(&ctx.model)?.config().clone();
    tch::set_num_threads(1);
    let mut runs = Runs {
        frames,
        infer_fps: Vec::new(),
        infer_default_fps: Vec::new(),
        model_gflop: config.summary([370, 1226]).total_flops() / 1e9,
        conv3d_gflops: crate::model::conv3d_gflops(64, reps.max(2))?,
        shm: Vec::new(),
        inproc: Vec::new(),
        replicated_stage: String::new(),
        replicated: Vec::new(),
    };
    for rep in 0..reps {
        // Interleaved, so a change of the machine's load affects every run alike.
        for (threads, fps) in [
            (Some("1"), &mut runs.infer_fps),
            (None, &mut runs.infer_default_fps),
        ] {
            let out = ctx
                .work
                .join(format!("infer-{}-{rep}", threads.unwrap_or("default")));
            let _ = std::fs::remove_dir_all(&out);
            let (m, o) = (ctx.model.display().to_string(), out.display().to_string());
            let mut args = vec![
                "infer",
                "--data",
                &d,
                "--sequences",
                "07",
                "--model",
                &m,
                "--out",
                &o,
            ];
            if let Some(t) = threads {
                args.extend(["--threads", t]);
            }
            proood(ctx, &args)?;
            let report = out.join("report.json");
            fps.push(f64_at(&read_json(&report)?, &report, "/run/fps")?);
        }
        runs.shm.push(run_pipeline(
            ctx,
            &data,
            &ctx.model,
            &ctx.work.join(format!("run-shm-{rep}")),
            "shm",
            None,
            None,
        )?);
        runs.inproc.push(run_pipeline(
            ctx,
            &data,
            &ctx.model,
            &ctx.work.join(format!("run-inproc-{rep}")),
            "inproc",
            None,
            None,
        )?);
        if runs.replicated_stage.is_empty() {
            runs.replicated_stage = runs.shm[0]
                .slowest()
                .map(|s| s.0)
                .filter(|s| !["decode", "metrics"].contains(&s.as_str()))
                .unwrap_or_else(|| "score".to_owned());
        }
        let replicas = format!("{}=2", runs.replicated_stage);
        runs.replicated.push(run_pipeline(
            ctx,
            &data,
            &ctx.model,
            &ctx.work.join(format!("run-replicas-{rep}")),
            "shm",
            None,
            Some(&replicas),
        )?);
    }
    Ok(runs)
}

/// The `pipeline` section from the runs.
pub fn pipeline_section(runs: &Runs) -> Section {
    let mut sec = Section::new(
        "pipeline",
        &format!(
            "`proood run` (shm, tiny, 1 thread per stage) on {} full-size synthetic frames vs its slowest stage alone and vs `proood infer --threads 1`",
            runs.frames
        ),
    );
    let fps: Vec<f64> = runs.shm.iter().map(|r| r.fps).collect();
    let slowest: Vec<f64> = runs
        .shm
        .iter()
        .filter_map(|r| r.slowest().map(|s| s.1))
        .collect();
    sec.push(
        "slowest",
        Figure::new(
            "proood run fps",
            "frames/s",
            Better::Higher,
            fps.clone(),
            Some((
                "slowest stage alone (frames / its busy time, same run)",
                slowest,
            )),
        )
        .map(|f| f.with_goal(">= 0.95 x the slowest stage", Some(0.95), None)),
    );
    // The rate once full, from the trace: what the pipelining reaches without the filling and
    // draining that the whole run's fps includes.
    let steady: Vec<f64> = runs.shm.iter().filter_map(|r| r.steady_fps).collect();
    if steady.len() == runs.shm.len() && !steady.is_empty() {
        let slowest: Vec<f64> = runs
            .shm
            .iter()
            .filter_map(|r| r.slowest().map(|s| s.1))
            .collect();
        sec.push(
            "steady",
            Figure::new(
                "proood run fps once full (the slowest stage's first to last frame, trace.json)",
                "frames/s",
                Better::Higher,
                steady,
                Some((
                    "slowest stage alone (frames / its busy time, same run)",
                    slowest,
                )),
            ),
        );
    }
    sec.push(
        "sequential",
        Figure::new(
            "proood run fps",
            "frames/s",
            Better::Higher,
            fps,
            Some((
                "proood infer --threads 1 (sequential)",
                runs.infer_fps.clone(),
            )),
        )
        .map(|f| f.with_goal("well above sequential (> 1)", Some(1.0), None)),
    );
    sec.push(
        "infer",
        Figure::new(
            "proood run fps",
            "frames/s",
            Better::Higher,
            runs.shm.iter().map(|r| r.fps).collect(),
            Some((
                "proood infer, default threads (every core), same frames",
                runs.infer_default_fps.clone(),
            )),
        )
        .map(|f| f.with_goal(">= 1.5 x proood infer", Some(1.5), None)),
    );
    if !runs.replicated.is_empty() {
        let stage = &runs.replicated_stage;
        sec.push(
            "replicas",
            Figure::new(
                &format!("proood run --replicas {stage}=2 fps (the slowest stage at two replicas)"),
                "frames/s",
                Better::Higher,
                runs.replicated.iter().map(|r| r.fps).collect(),
                Some((
                    "proood infer, default threads (every core), same frames",
                    runs.infer_default_fps.clone(),
                )),
            )
            .map(|f| f.with_goal(">= 1.5 x proood infer", Some(1.5), None)),
        );
        sec.push(
            "replicas-vs-one",
            Figure::new(
                &format!("proood run --replicas {stage}=2 fps"),
                "frames/s",
                Better::Higher,
                runs.replicated.iter().map(|r| r.fps).collect(),
                Some((
                    "proood run, one replica a stage, same frames",
                    runs.shm.iter().map(|r| r.fps).collect(),
                )),
            ),
        );
    }
    // CPU seconds a frame: every stage's and all of them, and the model stages' against
    // what the arithmetic needs at this CPU's conv3d rate.
    let per_frame = |r: &RunFacts, pick: &dyn Fn(&StageFacts) -> bool| -> Option<f64> {
        let cpu: f64 = r
            .stages
            .iter()
            .filter(|s| pick(s))
            .map(|s| s.cpu_s)
            .sum::<Option<f64>>()?;
        (r.frames > 0).then(|| cpu / r.frames as f64)
    };
    let all: Vec<f64> = runs
        .shm
        .iter()
        .filter_map(|r| per_frame(r, &|_| true))
        .collect();
    sec.push(
        "cpu",
        Figure::new(
            "CPU seconds a frame, all stages (getrusage of each stage process)",
            "s",
            Better::Lower,
            all.clone(),
            None,
        ),
    );
    if let Some(first) = runs.shm.first() {
        for s in &first.stages {
            let v: Vec<f64> = runs
                .shm
                .iter()
                .filter_map(|r| per_frame(r, &|t| t.name == s.name))
                .collect();
            sec.push(
                &format!("cpu-{}", s.name),
                Figure::new(
                    &format!("CPU seconds a frame, {}", s.name),
                    "s",
                    Better::Lower,
                    v,
                    None,
                ),
            );
        }
    }
    if let Some(s) = crate::stats::Summary::of(&all) {
        let target = 0.6;
        sec.notes.push(format!(
            "CPU seconds a frame over all stages: median {:.2} s, target <= {target} s for tiny: {}",
            s.median,
            if s.median <= target { "met" } else { "not met" }
        ));
    }
    let model_stages = ["lift", "refine", "backbone", "score"];
    let rate = crate::stats::Summary::of(&runs.conv3d_gflops).map(|s| s.median);
    let roofline: Vec<f64> = runs
        .shm
        .iter()
        .filter_map(|r| {
            let cpu = per_frame(r, &|s| model_stages.contains(&s.name.as_str()))?;
            Some(runs.model_gflop / rate? / cpu)
        })
        .collect();
    sec.push(
        "roofline",
        Figure::new(
            &format!(
                "roofline ratio: {:.1} GFLOP a frame at {:.0} GFLOP/s (one-thread conv3d 3x3x3 64->64 at 128x128x16, same run) over the model stages' CPU seconds a frame",
                runs.model_gflop,
                rate.unwrap_or(0.0)
            ),
            "ratio",
            Better::Higher,
            roofline,
            None,
        ),
    );
    // With fewer cores than stages the slowest stage alone is not reachable: the run can be
    // no faster than the cores doing nothing but stage work, whichever limit is lower.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let bound: Vec<f64> = runs
        .shm
        .iter()
        .filter_map(|r| Some(r.core_bound_fps(cores)?.min(r.slowest()?.1)))
        .collect();
    if bound.len() == runs.shm.len() {
        let name = format!(
            "the lower limit of the slowest stage alone and all {cores} cores busy with stage work ({cores} / CPU s of all stages per frame), same run"
        );
        sec.push(
            "cores",
            Figure::new(
                "proood run fps",
                "frames/s",
                Better::Higher,
                runs.shm.iter().map(|r| r.fps).collect(),
                Some((name.as_str(), bound)),
            )
            .map(|f| f.with_goal(">= 0.95 x the limit", Some(0.95), None)),
        );
    }
    for r in &runs.shm {
        let busy: Vec<String> = r
            .stages
            .iter()
            .map(|s| {
                let per = |x: f64| 1e3 * x / (s.frames.max(1) as f64);
                match s.cpu_s {
                    Some(c) => format!("{} {:.0} ms (CPU {:.0} ms)", s.name, per(s.busy_s), per(c)),
                    None => format!("{} {:.0} ms", s.name, per(s.busy_s)),
                }
            })
            .collect();
        let slow = r.slowest().map(|s| s.0).unwrap_or_default();
        sec.notes.push(format!(
            "busy time per frame: {} (slowest: {slow})",
            busy.join(", ")
        ));
    }
    sec.notes.push("the slowest stage's busy time is measured inside the pipeline run, so it includes the slowdown from sharing the cores with the other six stages".into());
    sec
}

/// The `transports` section from the runs.
pub fn transports_section(runs: &Runs) -> Section {
    let mut sec = Section::new(
        "transports",
        &format!(
            "`proood run --transport shm` vs `--transport inproc`, {} full-size frames",
            runs.frames
        ),
    );
    let shm: Vec<f64> = runs.shm.iter().map(|r| r.fps).collect();
    let inproc: Vec<f64> = runs.inproc.iter().map(|r| r.fps).collect();
    sec.push(
        "fps",
        Figure::new(
            "proood run --transport shm fps",
            "frames/s",
            Better::Higher,
            shm,
            Some(("--transport inproc", inproc)),
        )
        .map(|f| f.with_goal("shm within 2 % of inproc (>= 0.98)", Some(0.98), None)),
    );
    sec
}

/// A `tiny` checkpoint (untrained) at the grid of `data`'s dataset descriptor.
fn small_checkpoint(data: &Path, out: &Path) -> Result<()> {
    let desc = data.join("dataset.toml");
    let dataset = Dataset::from_file(&desc)
        .map_err(|e| measurement("memory", format!("{}: {e}", desc.display())))?;
    let label = dataset.grid.dims.map(|d| d as i64);
    let mut c = ModelConfig::tiny().with_grids(label, label.map(|d| d / 2));
    c.num_classes = dataset.num_classes() as i64;
    c.tail_classes = dataset.tail_ids().into_iter().map(i64::from).collect();
    c.voxel_size = f64::from(dataset.grid.voxel_size);
    c.grid_origin = dataset.grid.origin.map(f64::from);
    tch::manual_seed(7);
    ProoodModel::new(&c, tch::Device::Cpu)?.save(out)?;
    Ok(())
}

/// The `memory` section: peak RSS of every stage, 10 N vs N frames.
pub fn memory(ctx: &Ctx) -> Result<Section> {
    let n: usize = if ctx.quick { 10 } else { 100 };
    let mut sec = Section::new(
        "memory",
        &format!(
            "peak RSS (VmHWM) of every stage process of `proood run` (shm) for {} vs {n} frames of a 64x64x8 grid, 160x48 images",
            10 * n
        ),
    );
    let data = ctx.work.join("memory-data");
    let _ = std::fs::remove_dir_all(&data);
    let d = data.display().to_string();
    proood(
        ctx,
        &[
            "synth",
            "--out",
            &d,
            "--sequences",
            "07",
            "--ood-sequences",
            "07",
            "--frames",
            &(10 * n).to_string(),
            "--grid",
            "64,64,8",
            "--image",
            "160x48",
        ],
    )?;
    let model = ctx.work.join("tiny-64x64x8.safetensors");
    small_checkpoint(&data, &model)?;
    // Interleaved repetitions, so that run-to-run noise can be told from growth.
    let reps = if ctx.quick { 1 } else { 3 };
    let (mut few, mut many) = (Vec::new(), Vec::new());
    for rep in 0..reps {
        let f = run_pipeline(
            ctx,
            &data,
            &model,
            &ctx.work.join(format!("memory-few-{rep}")),
            "shm",
            Some(format!("0..{n}").as_str()),
            None,
        )?;
        let m = run_pipeline(
            ctx,
            &data,
            &model,
            &ctx.work.join(format!("memory-many-{rep}")),
            "shm",
            None,
            None,
        )?;
        if f.frames != n as u64 || m.frames != 10 * n as u64 {
            return Err(measurement(
                "memory",
                format!(
                    "runs did {} and {} frames, expected {n} and {}",
                    f.frames,
                    m.frames,
                    10 * n
                ),
            ));
        }
        few.push(f);
        many.push(m);
    }
    let mib = |x: u64| x as f64 / (1u64 << 20) as f64;
    let peaks = |runs: &[RunFacts], stage: &str| -> Vec<f64> {
        runs.iter()
            .filter_map(|r| r.stages.iter().find(|s| s.name == stage))
            .map(|s| mib(s.peak_rss_bytes))
            .collect()
    };
    for s in &many[0].stages {
        sec.push(
            &s.name,
            Figure::new(
                &format!("{} peak RSS, {} frames", s.name, 10 * n),
                "MiB",
                Better::Lower,
                peaks(&many, &s.name),
                Some((format!("{n} frames").as_str(), peaks(&few, &s.name))),
            )
            .map(|f| f.with_goal("flat (<= 1.05)", None, Some(1.05))),
        );
    }
    let fps = |runs: &[RunFacts]| {
        runs.iter()
            .map(|r| format!("{:.1}", r.fps))
            .collect::<Vec<_>>()
            .join(", ")
    };
    sec.notes.push(format!(
        "fps {} ({n} frames) and {} ({} frames); {reps} repetition(s), interleaved",
        fps(&few),
        fps(&many),
        10 * n
    ));
    Ok(sec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stage(name: &str, busy_s: f64, cpu_s: Option<f64>) -> StageFacts {
        StageFacts {
            name: name.into(),
            busy_s,
            frames: 4,
            peak_rss_bytes: 0,
            cpu_s,
        }
    }

    #[test]
    fn the_slowest_stage_and_the_core_limit_come_from_the_stages() {
        // Hand-worked: 4 frames; busy 1 s and 2 s -> the slowest ("b") alone runs at
        // 4 / 2 = 2 fps. CPU 1.5 s + 2.5 s = 4 s for 4 frames = 1 s a frame, so two cores
        // busy with nothing else give 2 fps and one core 1 fps.
        let r = RunFacts {
            fps: 1.0,
            frames: 4,
            stages: vec![stage("a", 1.0, Some(1.5)), stage("b", 2.0, Some(2.5))],
            steady_fps: None,
        };
        assert_eq!(r.slowest(), Some(("b".to_owned(), 2.0)));
        assert_eq!(r.core_bound_fps(2), Some(2.0));
        assert_eq!(r.core_bound_fps(1), Some(1.0));
        let without = RunFacts {
            stages: vec![stage("a", 1.0, Some(1.5)), stage("b", 2.0, None)],
            ..r
        };
        assert_eq!(
            without.core_bound_fps(2),
            None,
            "an inproc run has no per-stage CPU time"
        );
        // "b" at two replicas of 2 frames each, 2 s busy each: its 4 frames in 2 s of the
        // stream's time, 2 fps, below "a" (4 frames in 1.5 s).
        let half = |busy_s| StageFacts {
            frames: 2,
            ..stage("b", busy_s, None)
        };
        let replicated = RunFacts {
            fps: 1.0,
            frames: 4,
            stages: vec![stage("a", 1.5, None), half(2.0), half(2.0)],
            steady_fps: None,
        };
        assert_eq!(replicated.slowest(), Some(("b".to_owned(), 2.0)));
    }

    #[test]
    fn the_steady_rate_is_the_stages_frames_between_its_first_and_last_end() {
        // Stage "score" (pid 7) ends frames at 3, 5, 7 and 9 s (ts + dur, microseconds), given
        // out of order; "lift" (pid 3) runs earlier and faster and is not counted: 3 frames
        // over 6 s = 0.5 fps.
        let ev = |pid: u64, ts: f64, dur: f64| serde_json::json!({"ph": "X", "pid": pid, "ts": ts, "dur": dur, "name": "07/000000"});
        let trace = serde_json::json!({"traceEvents": [
            {"ph": "M", "name": "thread_name", "pid": 3, "args": {"name": "lift"}},
            {"ph": "M", "name": "thread_name", "pid": 7, "args": {"name": "score"}},
            ev(7, 4.0e6, 1.0e6), ev(7, 1.0e6, 2.0e6), ev(3, 0.0, 0.1e6), ev(7, 8.5e6, 0.5e6), ev(7, 6.0e6, 1.0e6), ev(3, 0.2e6, 0.1e6),
        ]});
        assert_eq!(steady_fps(&trace, "score"), Some(0.5));
        assert_eq!(
            steady_fps(&trace, "metrics"),
            None,
            "a stage the trace does not name"
        );
        let one = serde_json::json!({"traceEvents": [{"ph": "M", "name": "thread_name", "pid": 7, "args": {"name": "score"}}, ev(7, 1.0e6, 2.0e6)]});
        assert_eq!(steady_fps(&one, "score"), None, "one frame has no rate");
    }
}
