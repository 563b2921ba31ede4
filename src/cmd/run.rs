//! `proood run [pipeline.toml]`: the streaming pipeline. Resolves the configuration (every
//! check before a process starts), spawns the seven stage processes (or threads), streams
//! every sequence with a progress bar, and ends with a summary. On a failure or Ctrl-C it
//! stops every stage, removes the run's shared memory and says how to resume.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use proood_config::{OnFrameError, Overrides, ResolvedPipeline, ScoreFlags, StageName, Transport};
use proood_pipeline::monitor::Monitor;
use proood_pipeline::orchestrate::RunSummary;
use proood_pipeline::signals::Interrupt;
use std::path::{Path, PathBuf};

/// What `proood run` and `proood infer` share: the pipeline file and every flag that
/// overrides it.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PipelineArgs {
    /// The pipeline description (default: ./pipeline.toml when present, else the built-in
    /// defaults, which `proood run --print-config` shows).
    pub pipeline: Option<PathBuf>,
    /// Dataset root (KITTI layout, or a .mcap packed by `proood mcap pack`); overrides dataset.path.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Dataset descriptor (built-in name or .toml); overrides dataset.descriptor.
    #[arg(long)]
    pub dataset: Option<String>,
    /// Sequences, comma-separated; overrides dataset.sequences.
    #[arg(long)]
    pub sequences: Option<String>,
    /// Frame range START..END (END excluded); overrides dataset.frames.
    #[arg(long)]
    pub frames: Option<String>,
    /// Output root; overrides run.out.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Keep frames whose outputs are complete from an earlier run; compute the rest.
    #[arg(long)]
    pub resume: bool,
    /// Run shard INDEX/COUNT of the frames; `auto` (or no flag) takes it from a Slurm job array (SLURM_ARRAY_TASK_ID / _COUNT / _MIN) or a Kubernetes Indexed Job (JOB_COMPLETION_INDEX / _COUNT) when set.
    #[arg(long)]
    pub shard: Option<String>,
    /// What a frame that fails in a stage does; overrides run.on_frame_error.
    #[arg(long, value_enum)]
    pub on_frame_error: Option<OnFrameError>,
    /// Checkpoint; overrides model.checkpoint (default: the shipped tiny model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The score options (override `[score]`).
    #[command(flatten)]
    pub score: ScoreFlags,
    /// OOD candidates: voxels with score above this; overrides outputs.candidates_threshold.
    #[arg(long)]
    pub candidates_threshold: Option<f32>,
    /// Smallest OOD candidate, voxels (26-connected); overrides outputs.candidates_min_voxels.
    #[arg(long)]
    pub candidates_min_voxels: Option<usize>,
    /// Also write previews/<seq>/<frame>.png and a contact sheet per sequence.
    #[arg(long)]
    pub previews: bool,
    /// Device of every model stage (cpu, cuda, cuda:N).
    #[arg(long)]
    pub device: Option<String>,
    /// What the lift, refine and backbone stages compute in: fp32, or bf16 for the released
    /// network (for GPUs); overrides stages.<name>.precision.
    #[arg(long, value_enum)]
    pub precision: Option<proood_model::Precision>,
    /// Record the run (one sequence) as a Foxglove-viewable MCAP file; `[outputs] mcap = true`
    /// records every sequence to OUT/mcap/<seq>.mcap.
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
}

/// Arguments of `proood run`; every flag overrides the file.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RunArgs {
    /// The pipeline file and its overrides.
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// How the stages run: shm (one process per stage, default), inproc (threads) or
    /// sequential (in line in one thread, as `proood infer`); overrides run.transport.
    #[arg(long, value_enum)]
    pub transport: Option<Transport>,
    /// libtorch threads of every model stage.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run N processes of a stage (depth, lift, refine, backbone or score), frames dealt
    /// round-robin and merged back in order; repeat for several stages; overrides
    /// stages.<name>.replicas.
    #[arg(long, value_name = "STAGE=N")]
    pub replicas: Vec<String>,
    /// Also write timeline.svg and trace.json (Chrome trace) of the stages.
    #[arg(long)]
    pub profile: bool,
    /// Print the built-in default pipeline.toml (every key, with its default) and exit.
    #[arg(long)]
    pub print_config: bool,
}

impl RunArgs {
    fn overrides(&self) -> Overrides {
        let p = &self.pipeline;
        Overrides {
            data: p.data.clone(),
            descriptor: p.dataset.clone(),
            sequences: p.sequences.as_deref().map(super::parse_list),
            frames: p.frames.clone(),
            out: p.out.clone(),
            transport: self.transport,
            resume: p.resume,
            shard: p.shard.clone(),
            on_frame_error: p.on_frame_error,
            model: p.model.clone(),
            score: p.score.clone(),
            candidates_threshold: p.candidates_threshold,
            candidates_min_voxels: p.candidates_min_voxels,
            previews: p.previews,
            threads: self.threads,
            replicas: self.replicas.clone(),
            device: p.device.clone(),
            precision: p.precision,
            profile: self.profile,
            mcap: p.mcap.clone(),
        }
    }
}

/// A finished run: its resolved configuration and what happened.
#[derive(Debug)]
pub struct RunResult {
    /// The configuration that ran.
    pub config: ResolvedPipeline,
    /// Reports, wall time, skipped frames.
    pub summary: RunSummary,
}

/// Resolves `args` into the pipeline that would run (nothing is started).
pub fn resolve(args: &RunArgs) -> Result<ResolvedPipeline> {
    let file_path = match &args.pipeline.pipeline {
        Some(p) => Some(p.clone()),
        None => Some(PathBuf::from("pipeline.toml")).filter(|p| p.is_file()),
    };
    let file = match &file_path {
        Some(p) => proood_config::resolve::read(p)?,
        None => Default::default(),
    };
    Ok(proood_config::resolve::resolve(
        &file,
        file_path.as_deref(),
        &args.overrides(),
        &|k| std::env::var(k).ok(),
    )?)
}

/// Runs the pipeline of `args` with a progress bar; for `proood run`, `infer` and `demo`.
pub fn run_pipeline(args: &RunArgs) -> Result<RunResult> {
    let cfg = resolve(args)?;
    for notice in &cfg.notices {
        eprintln!("{notice}");
    }
    let exe = std::env::current_exe()
        .context("locating the proood binary to start the stage processes")?;
    if cfg.transport != Transport::Shm {
        // One process: libtorch's intra-op thread count is process-wide.
        let threads = cfg
            .stages
            .iter()
            .filter(|s| s.name != StageName::Decode)
            .map(|s| s.threads)
            .max()
            .unwrap_or(1);
        tch::set_num_threads(threads as i32);
    }
    let interrupt = Interrupt::install();
    let bar = ProgressBar::new(cfg.frames_todo() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} frames, {per_sec}, ETA {eta} {msg}",
        )
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut tick = |m: &Monitor| {
        bar.set_position(m.frames_done());
        if let Some((stage, ms)) = m.slowest() {
            bar.set_message(format!("(slowest: {stage} {ms:.0} ms/frame)"));
        }
    };
    let factory = |name: StageName| super::stage::build(&cfg, name).map_err(|e| e.to_string());
    let result = proood_pipeline::orchestrate::run(&cfg, &exe, &factory, &interrupt, &mut tick);
    bar.finish_and_clear();
    match result {
        Ok(summary) => Ok(RunResult {
            config: cfg,
            summary,
        }),
        Err(e) => Err(anyhow::anyhow!(
            "{e}\n{}{}",
            partial_report(&cfg, &e.to_string()),
            resume_hint(&cfg)
        )),
    }
}

/// A stopped run's report of the frames complete so far (`"complete": false`), in words.
fn partial_report(cfg: &ResolvedPipeline, reason: &str) -> String {
    match proood_stage_metrics::write_partial_report(cfg, reason) {
        Ok(n) => format!(
            "A partial report of the {n} complete frame(s) (\"complete\": false) is in {} and {}.\n",
            cfg.run_dir.join("report.json").display(),
            cfg.run_dir.join("report.md").display()
        ),
        Err(e) => format!("No partial report could be written: {e}\n"),
    }
}

/// How to continue a stopped run.
fn resume_hint(cfg: &ResolvedPipeline) -> String {
    let mut argv: Vec<String> = std::env::args().collect();
    if matches!(argv.get(1).map(String::as_str), Some("run" | "infer"))
        && !argv.iter().any(|a| a == "--resume")
    {
        argv.push("--resume".into());
        format!(
            "Frames written so far are complete and kept in {}; continue with:\n  {}",
            cfg.out.display(),
            argv.join(" ")
        )
    } else {
        format!(
            "Frames written so far are complete and kept in {}; continue with the same command and --resume.",
            cfg.out.display()
        )
    }
}

/// `proood run`: runs and prints the summary.
pub fn run(args: RunArgs) -> Result<()> {
    if args.print_config {
        print!("{}", proood_config::shipped::DEFAULT_PIPELINE_TOML);
        return Ok(());
    }
    let r = run_pipeline(&args)?;
    print_summary(&r);
    Ok(())
}

/// The summary of a finished run.
pub fn print_summary(r: &RunResult) {
    let cfg = &r.config;
    let s = &r.summary;
    let frames = s.monitor.frames_of(StageName::Metrics);
    let pids: std::collections::BTreeSet<u32> = s.outcome.reports.iter().map(|r| r.pid).collect();
    let how = match cfg.transport {
        Transport::Shm => format!("{} stage processes over shared memory", pids.len()),
        Transport::Inproc => "stage threads over channels".to_owned(),
        Transport::Sequential => "the stages in line in one thread".to_owned(),
    };
    println!(
        "proood: {frames} frames of {} in {:.1} s ({:.2} fps), {how}",
        cfg.sequences
            .iter()
            .map(|s| s.name.as_str())
            .collect::<Vec<_>>()
            .join(","),
        s.outcome.wall_s,
        frames as f64 / s.outcome.wall_s.max(1e-9)
    );
    let resumed = cfg.frames_selected() - cfg.frames_todo();
    if resumed > 0 {
        println!("  {resumed} frames were complete from an earlier run and kept");
    }
    if let Some((stage, ms)) = s.monitor.slowest() {
        println!("  slowest stage: {stage} ({ms:.1} ms per frame)");
    }
    if !s.monitor.failed_frames.is_empty() {
        println!(
            "  {} frame(s) skipped (listed in the report):",
            s.monitor.failed_frames.len()
        );
        for (seq, f, why) in s.monitor.failed_frames.iter().take(10) {
            println!("    {}: {why}", s.monitor.frame_id((*seq, *f)));
        }
    }
    let dir = &cfg.run_dir;
    print_headline(&dir.join("report.json"));
    println!(
        "  predictions and OOD maps: {}/sequences/<seq>/{{predictions,ood}}/",
        cfg.out.display()
    );
    println!(
        "  report: {}, {}",
        dir.join("report.json").display(),
        dir.join("report.md").display()
    );
    println!(
        "  metrics state (proood eval --merge): {}",
        dir.join("metrics.state").display()
    );
    println!("  profile: {}", dir.join("profile.json").display());
    if cfg.profile {
        println!(
            "  timeline: {}, trace: {}",
            dir.join("timeline.svg").display(),
            dir.join("trace.json").display()
        );
    }
}

/// The report's headline figures on one line (IoU, mIoU, AuROC), if it has them.
pub fn print_headline(report: &Path) {
    let Ok(text) = std::fs::read_to_string(report) else {
        return;
    };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
        return;
    };
    let pct = |x: &serde_json::Value| {
        x.as_f64()
            .map_or("n/a".to_owned(), |v| format!("{:.2}", 100.0 * v))
    };
    if v.get("ssc").is_some() {
        println!(
            "  IoU {} mIoU {} | AuROC {}",
            pct(&v["ssc"]["iou"]),
            pct(&v["ssc"]["miou"]),
            pct(&v["ood"]["auroc"])
        );
    }
}
