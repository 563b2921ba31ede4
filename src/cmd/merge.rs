//! `proood merge OUT`: the report of a sharded run. Finds the shards (`OUT/shard-<i>-of-<n>/`,
//! or the shard folders and run roots given), checks with their plans that they are every
//! shard of one run exactly once, made with one configuration and model, and each complete,
//! then writes the whole run's `report.json`, `report.md` and `metrics.state` into `OUT` from
//! the frames' saved contributions (the same figures as one uninterrupted run) and
//! `OUT/merge.json` (which shards, how many frames).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use proood_config::ResolvedPipeline;
use proood_config::shard_plan::{FoundShard, ShardError, ShardPlan, check_set, shard_dirs};
use proood_pipeline::status::MERGE_RECORD;

/// Arguments of `proood merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The sharded run's output folder (its --out), or shard folders of it
    /// (OUT/shard-<i>-of-<n>); the merged report is written to the run's folder.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Print the merge record (merge.json) and the headline metrics as JSON.
    #[arg(long)]
    pub json: bool,
}

fn shard_error(e: ShardError) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Every shard folder named by `dirs` (a run root stands for all of its shard folders).
fn collect(dirs: &[PathBuf]) -> Result<Vec<FoundShard>> {
    let mut folders = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            bail!(
                "{}: no such folder; give the run's --out or its shard-<i>-of-<n> folders",
                d.display()
            );
        }
        if d.join(proood_config::shard_plan::PLAN_FILE).is_file() {
            folders.push(d.clone());
            continue;
        }
        let found = shard_dirs(d);
        if found.is_empty() {
            bail!(
                "{}: holds no shard-<i>-of-<n>/ folder with a shard.json; give the --out of a run made with --shard (or in a Slurm array / Kubernetes Indexed Job)",
                d.display()
            );
        }
        folders.extend(found.into_iter().map(|(_, _, p)| p));
    }
    let mut shards = Vec::new();
    for dir in folders {
        let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
        let plan = ShardPlan::load(&dir).map_err(shard_error)?;
        shards.push(FoundShard { dir, plan });
    }
    shards.sort_by_key(|s| (s.plan.index, s.dir.clone()));
    Ok(shards)
}

/// The run's output root: the one parent of every shard folder.
fn common_root(shards: &[FoundShard]) -> Result<PathBuf> {
    let root = |s: &FoundShard| s.dir.parent().map(Path::to_path_buf).unwrap_or_default();
    let first = root(&shards[0]);
    for s in shards {
        if root(s) != first {
            bail!(
                "shard {}: it is under {}, and shard {} under {}. Fix: shards of one run share its --out; merge them there",
                s.label(),
                root(s).display(),
                shards[0].label(),
                first.display()
            );
        }
    }
    Ok(first)
}

/// A shard's report: complete, and its run's seconds.
fn complete_seconds(s: &FoundShard) -> Result<f64> {
    let resume = format!(
        "resume it (`proood run ... --shard {}/{} --resume`, or `proood slurm resume OUT`), then merge again",
        s.plan.index, s.plan.count
    );
    let report = s.dir.join("report.json");
    let v: serde_json::Value = std::fs::read_to_string(&report)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .with_context(|| {
            format!(
                "shard {}: it has no report (it has not finished). Fix: {resume}",
                s.label()
            )
        })?;
    if v["run"]["complete"] != true || !s.dir.join("metrics.state").is_file() {
        bail!(
            "shard {}: it is not complete ({} of {} frames written). Fix: {resume}",
            s.label(),
            v["run"]["frames_written"],
            s.plan.frames
        );
    }
    Ok(v["run"]["seconds"].as_f64().unwrap_or(0.0))
}

/// The whole run, from shard 0's resolved pipeline and every shard's frames.
fn whole_run(shards: &[FoundShard], root: &Path) -> Result<ResolvedPipeline> {
    let file = shards[0].dir.join(".proood/pipeline.json");
    let mut cfg = ResolvedPipeline::load(&file)
        .with_context(|| format!("shard {}: reading its resolved pipeline", shards[0].label()))?;
    for plan in &mut cfg.sequences {
        plan.selected = shards
            .iter()
            .flat_map(|s| &s.plan.sequences)
            .filter(|f| f.sequence == plan.name)
            .flat_map(|f| f.frames.iter().copied())
            .collect();
        plan.todo.clear();
    }
    cfg.shard = None;
    cfg.run_dir = root.to_owned();
    cfg.out = root.to_owned();
    cfg.mcap = None;
    Ok(cfg)
}

/// Runs `proood merge`.
pub fn run(args: MergeArgs) -> Result<()> {
    let shards = collect(&args.dirs)?;
    check_set(&shards).map_err(shard_error)?;
    let root = common_root(&shards)?;
    let mut seconds: f64 = 0.0;
    for s in &shards {
        seconds = seconds.max(complete_seconds(s)?);
    }
    let cfg = whole_run(&shards, &root)?;
    let frames = shards[0].plan.whole_run.frames;
    let written = proood_stage_metrics::write_merged_report(&cfg, seconds)
        .map_err(|e| anyhow::anyhow!("writing the merged report into {}: {e}", root.display()))?;
    if written as u64 != frames {
        bail!(
            "{}: {written} of the run's {frames} frames are complete on disk, although every shard says it is complete. Fix: resume the shards with --resume (a frame's files were removed)",
            root.display()
        );
    }
    let count = shards[0].plan.count;
    // `OUT/merge.json`: which shards made the report.
    let record = serde_json::json!({
        "out": root,
        "shards": count,
        "frames": frames,
        "whole_run_digest": shards[0].plan.whole_run.digest,
        "shard_dirs": shards.iter().map(|s| s.dir.clone()).collect::<Vec<_>>(),
        "seconds": seconds,
    });
    let text = serde_json::to_string_pretty(&record)?;
    proood_formats::atomic::write_bytes(&root.join(MERGE_RECORD), text.as_bytes())?;
    if args.json {
        println!("{text}");
    } else {
        println!(
            "proood merge: {count} shards, {frames} frames -> {}",
            root.join("report.json").display()
        );
        super::run::print_headline(&root.join("report.json"));
    }
    Ok(())
}
