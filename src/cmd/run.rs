//! `proood run [pipeline.toml]`: the streaming pipeline. Resolves the configuration (every
//! check before a process starts), spawns the seven stage processes (or threads), streams
//! every sequence with a progress bar, and ends with a summary. On a failure or Ctrl-C it
//! stops every stage, removes the run's shared memory and says how to resume.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use proood_pipeline::monitor::Monitor;
use proood_pipeline::orchestrate::RunSummary;
use proood_pipeline::signals::Interrupt;
use proood_pipeline::{Overrides, ResolvedPipeline, StageName, Transport};
use std::path::{Path, PathBuf};

/// Arguments of `proood run`; every flag overrides the file.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RunArgs {
    /// The pipeline description (default: ./pipeline.toml when present, else built-in defaults).
    pub pipeline: Option<PathBuf>,
    /// Dataset root (KITTI layout); overrides dataset.path.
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
    /// shm (stage processes, default) or inproc (threads); overrides run.transport.
    #[arg(long)]
    pub transport: Option<String>,
    /// Keep frames whose outputs are complete from an earlier run; compute the rest.
    #[arg(long)]
    pub resume: bool,
    /// Run shard INDEX/COUNT of the frames (default: JOB_COMPLETION_INDEX/_COUNT or SLURM_ARRAY_TASK_ID/_COUNT when set).
    #[arg(long)]
    pub shard: Option<String>,
    /// fail or skip; overrides run.on_frame_error.
    #[arg(long)]
    pub on_frame_error: Option<String>,
    /// Checkpoint; overrides model.checkpoint.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// OOD score(s), comma-separated; the first is written to ood/ and evaluated.
    #[arg(long)]
    pub method: Option<String>,
    /// EchoOOD's local logit cue: voxel or class-mean.
    #[arg(long)]
    pub logit_cue: Option<String>,
    /// EchoOOD's cue normalisation: released or scene (the paper's text).
    #[arg(long)]
    pub cue_norm: Option<String>,
    /// Voxels the camera did not see: keep their scores or floor them to the grid minimum;
    /// overrides score.unseen.
    #[arg(long)]
    pub unseen: Option<String>,
    /// Metres behind the depth surface still counted as seen; overrides score.unseen_margin.
    #[arg(long)]
    pub unseen_margin: Option<f64>,
    /// Score predicted-empty voxels holding at least this many depth points just above the
    /// predicted ground as occupied (objects the network missed; 0: off); overrides
    /// score.depth_conflict.
    #[arg(long)]
    pub depth_conflict: Option<i64>,
    /// The depth-conflict rule's highest voxel above the ground, metres; overrides
    /// score.depth_conflict_height.
    #[arg(long)]
    pub depth_conflict_height: Option<f64>,
    /// libtorch threads of every model stage.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Device of every model stage (cpu, cuda, cuda:N).
    #[arg(long)]
    pub device: Option<String>,
    /// Also write timeline.svg and trace.json (Chrome trace) of the stages.
    #[arg(long)]
    pub profile: bool,
    /// Record the run (one sequence) as a Foxglove-viewable MCAP file; `[outputs] mcap = true`
    /// records every sequence to OUT/mcap/<seq>.mcap.
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
}

impl RunArgs {
    fn overrides(&self) -> Overrides {
        Overrides {
            data: self.data.clone(),
            descriptor: self.dataset.clone(),
            sequences: self.sequences.as_deref().map(super::parse_list),
            frames: self.frames.clone(),
            out: self.out.clone(),
            transport: self.transport.clone(),
            resume: self.resume,
            shard: self.shard.clone(),
            on_frame_error: self.on_frame_error.clone(),
            model: self.model.clone(),
            methods: self.method.as_deref().map(super::parse_list),
            logit_cue: self.logit_cue.clone(),
            cue_norm: self.cue_norm.clone(),
            unseen: self.unseen.clone(),
            unseen_margin: self.unseen_margin,
            depth_conflict: self.depth_conflict,
            depth_conflict_height: self.depth_conflict_height,
            threads: self.threads,
            device: self.device.clone(),
            profile: self.profile,
            mcap: self.mcap.clone(),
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
    let file_path = match &args.pipeline {
        Some(p) => Some(p.clone()),
        None => Some(PathBuf::from("pipeline.toml")).filter(|p| p.is_file()),
    };
    let file = match &file_path {
        Some(p) => proood_pipeline::resolve::read(p)?,
        None => Default::default(),
    };
    Ok(proood_pipeline::resolve::resolve(&file, file_path.as_deref(), &args.overrides(), &|k| std::env::var(k).ok())?)
}

/// Runs the pipeline of `args` with a progress bar; for `proood run` and `proood demo`.
pub fn run_pipeline(args: &RunArgs) -> Result<RunResult> {
    let cfg = resolve(args)?;
    let exe = std::env::current_exe().context("locating the proood binary to start the stage processes")?;
    if cfg.transport == Transport::Inproc {
        let threads = cfg.stages.iter().filter(|s| s.name != StageName::Decode).map(|s| s.threads).max().unwrap_or(1);
        tch::set_num_threads(threads as i32);
    }
    let interrupt = Interrupt::install();
    let bar = ProgressBar::new(cfg.frames_todo() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} frames, {per_sec}, ETA {eta} {msg}")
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
        Ok(summary) => Ok(RunResult { config: cfg, summary }),
        Err(e) => Err(anyhow::anyhow!("{e}\n{}{}", partial_report(&cfg, &e.to_string()), resume_hint(&cfg))),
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
    if argv.get(1).map(String::as_str) == Some("run") && !argv.iter().any(|a| a == "--resume") {
        argv.push("--resume".into());
        format!("Frames written so far are complete and kept in {}; continue with:\n  {}", cfg.out.display(), argv.join(" "))
    } else {
        format!("Frames written so far are complete and kept in {}; continue with the same command and --resume.", cfg.out.display())
    }
}

/// `proood run`: runs and prints the summary.
pub fn run(args: RunArgs) -> Result<()> {
    let r = run_pipeline(&args)?;
    print_summary(&r);
    Ok(())
}

fn print_summary(r: &RunResult) {
    let cfg = &r.config;
    let s = &r.summary;
    let frames = s.monitor.stages[StageName::Metrics.index()].frames;
    let pids: std::collections::BTreeSet<u32> = s.outcome.reports.iter().map(|r| r.pid).collect();
    let how = match cfg.transport {
        Transport::Shm => format!("{} stage processes over shared memory", pids.len()),
        Transport::Inproc => "stage threads over channels".to_owned(),
    };
    println!(
        "proood run: {frames} frames of {} in {:.1} s ({:.2} fps), {how}",
        cfg.sequences.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(","),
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
        println!("  {} frame(s) skipped (listed in the report):", s.monitor.failed_frames.len());
        for (seq, f, why) in s.monitor.failed_frames.iter().take(10) {
            println!("    {}: {why}", s.monitor.frame_id((*seq, *f)));
        }
    }
    let dir = &cfg.run_dir;
    print_headline(&dir.join("report.json"));
    println!("  predictions and OOD maps: {}/sequences/<seq>/{{predictions,ood}}/", cfg.out.display());
    println!("  report: {}, {}", dir.join("report.json").display(), dir.join("report.md").display());
    println!("  metrics state (proood eval --merge): {}", dir.join("metrics.state").display());
    println!("  profile: {}", dir.join("profile.json").display());
    if cfg.profile {
        println!("  timeline: {}, trace: {}", dir.join("timeline.svg").display(), dir.join("trace.json").display());
    }
}

fn print_headline(report: &Path) {
    let Ok(text) = std::fs::read_to_string(report) else { return };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else { return };
    let pct = |x: &serde_json::Value| x.as_f64().map_or("n/a".to_owned(), |v| format!("{:.2}", 100.0 * v));
    if v.get("ssc").is_some() {
        println!("  IoU {} mIoU {} | AuROC {}", pct(&v["ssc"]["iou"]), pct(&v["ssc"]["miou"]), pct(&v["ood"]["auroc"]));
    }
}
