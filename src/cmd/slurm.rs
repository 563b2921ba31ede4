//! `proood slurm submit` and `proood slurm resume`: a sharded run on a Slurm cluster. `submit`
//! checks the run as `proood run` would (every error before anything is queued), writes the
//! job array's and the merge job's batch scripts to `OUT/slurm/` and queues both through
//! `sbatch` (`--dry-run` prints them instead); `resume` queues again the shards that failed,
//! were cancelled or lost their node (`proood status`), with `--resume`, and a new merge job
//! after them.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::Parser;
use proood_pipeline::slurm::{
    BatchOptions, Resources, Submission, SubmitRecord, array_script, merge_script, slurm_dir,
};
use proood_pipeline::status::{ShardState, status};

/// Arguments of `proood slurm`.
#[derive(Debug, clap::Args)]
pub struct SlurmArgs {
    #[command(subcommand)]
    command: SlurmCommand,
}

#[derive(Debug, clap::Subcommand)]
enum SlurmCommand {
    /// Queue a sharded run: a job array of N shards and a merge job after them.
    Submit(SubmitArgs),
    /// Queue again the shards of a submitted run that failed, were cancelled or lost their node, and a new merge job.
    Resume(ResumeArgs),
}

/// Arguments of `proood slurm submit`.
#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    /// The pipeline description (as for `proood run`).
    pub pipeline: Option<PathBuf>,
    /// Dataset root.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Sequences, comma-separated.
    #[arg(long)]
    pub sequences: Option<String>,
    /// Frame range START..END.
    #[arg(long)]
    pub frames: Option<String>,
    /// Checkpoint (default: the shipped tiny model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Output root of the run, on storage every node sees.
    #[arg(long)]
    pub out: PathBuf,
    /// Shards (array tasks).
    #[arg(long)]
    pub shards: u32,
    /// CPUs a shard asks for (default: every stage's threads).
    #[arg(long)]
    pub cpus_per_task: Option<usize>,
    /// Memory a shard asks for, MiB (default: from its stages, model and queues).
    #[arg(long, value_name = "MIB")]
    pub mem: Option<u64>,
    /// Slurm partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit of a shard (Slurm's --time, e.g. 04:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// Slurm account.
    #[arg(long)]
    pub account: Option<String>,
    /// A further #SBATCH argument for both jobs, verbatim (repeatable), e.g. --sbatch=--qos=long.
    #[arg(long = "sbatch", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
    /// Print the two batch scripts instead of queueing them.
    #[arg(long)]
    pub dry_run: bool,
    /// Print the job ids as JSON.
    #[arg(long)]
    pub json: bool,
    /// Further `proood run` flags for every shard, after `--` (e.g. -- --unseen floor).
    #[arg(last = true)]
    pub run_args: Vec<String>,
}

/// Arguments of `proood slurm resume`.
#[derive(Debug, clap::Args)]
pub struct ResumeArgs {
    /// The run's output root (as given to `proood slurm submit --out`).
    pub out: PathBuf,
    /// Print the batch scripts instead of queueing them.
    #[arg(long)]
    pub dry_run: bool,
    /// Print the job ids as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `proood run`'s flags, parsed as `proood run` parses them.
#[derive(Debug, Parser)]
struct RunLine {
    #[command(flatten)]
    run: super::run::RunArgs,
}

/// Runs `proood slurm`.
pub fn run(args: SlurmArgs) -> Result<()> {
    match args.command {
        SlurmCommand::Submit(a) => submit(a),
        SlurmCommand::Resume(a) => resume(a),
    }
}

fn absolute(p: &Path) -> Result<PathBuf> {
    Ok(if p.is_absolute() {
        p.to_owned()
    } else {
        std::env::current_dir()?.join(p)
    })
}

/// `proood run`'s arguments for every shard, paths absolute (the jobs start anywhere).
fn run_args(a: &SubmitArgs) -> Result<Vec<String>> {
    let mut v = Vec::new();
    if let Some(p) = &a.pipeline {
        v.push(absolute(p)?.display().to_string());
    }
    let mut flag = |name: &str, value: String| {
        v.push(name.to_owned());
        v.push(value);
    };
    if let Some(d) = &a.data {
        flag("--data", absolute(d)?.display().to_string());
    }
    if let Some(s) = &a.sequences {
        flag("--sequences", s.clone());
    }
    if let Some(f) = &a.frames {
        flag("--frames", f.clone());
    }
    if let Some(m) = &a.model {
        flag("--model", absolute(m)?.display().to_string());
    }
    flag("--out", absolute(&a.out)?.display().to_string());
    for r in &a.run_args {
        if r == "--shard" || r.starts_with("--shard=") || r == "--resume" {
            bail!(
                "-- {r}: `proood slurm` sets --shard and --resume of every shard itself; leave it out"
            );
        }
    }
    v.extend(a.run_args.iter().cloned());
    Ok(v)
}

/// `sbatch --parsable ARGS SCRIPT`, returning the job id.
fn sbatch(args: &[String], script: &Path) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .context("running sbatch: is this a Slurm login node (Slurm's client tools on PATH)?")?;
    if !out.status.success() {
        bail!(
            "sbatch {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_owned();
    if id.is_empty() {
        bail!("sbatch {} printed no job id", script.display());
    }
    Ok(id)
}

/// Writes both scripts of a submission of `indices` (or prints them) and queues them; the
/// merge job waits for `also_wait_for` (jobs of an earlier submission still queued) too.
fn queue(
    record: &mut SubmitRecord,
    indices: &[u32],
    also_wait_for: &[String],
    dry_run: bool,
) -> Result<Option<Submission>> {
    let array = array_script(
        &record.exe,
        &record.run_args,
        &record.out,
        record.shards,
        indices,
        &record.resources,
        &record.options,
    );
    let merge = merge_script(&record.exe, &record.out, &record.options);
    if dry_run {
        println!(
            "# ---- job array: {} ----\n{array}",
            slurm_dir(&record.out).join("array.sh").display()
        );
        println!(
            "# ---- merge job (sbatch --dependency=afterok:<array job> --kill-on-invalid-dep=yes): {} ----\n{merge}",
            slurm_dir(&record.out).join("merge.sh").display()
        );
        return Ok(None);
    }
    let dir = slurm_dir(&record.out);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let (array_path, merge_path) = (dir.join("array.sh"), dir.join("merge.sh"));
    proood_formats::atomic::write_bytes(&array_path, array.as_bytes())?;
    proood_formats::atomic::write_bytes(&merge_path, merge.as_bytes())?;
    let array_job = sbatch(&[], &array_path)?;
    let mut after = vec![array_job.clone()];
    after.extend(also_wait_for.iter().cloned());
    let merge_job = sbatch(
        &[
            format!("--dependency=afterok:{}", after.join(":")),
            "--kill-on-invalid-dep=yes".into(),
        ],
        &merge_path,
    )?;
    let s = Submission {
        array_job,
        merge_job,
        shards: indices.to_vec(),
        submitted_unix_s: proood_pipeline::progress::unix_now() as u64,
    };
    record.submissions.push(s.clone());
    record.save().map_err(anyhow::Error::msg)?;
    Ok(Some(s))
}

fn report(record: &SubmitRecord, s: &Submission, json: bool) -> Result<()> {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "array_job": s.array_job,
                "merge_job": s.merge_job,
                "shards": s.shards,
                "shard_count": record.shards,
                "out": record.out,
            }))?
        );
    } else {
        println!(
            "proood slurm: shards {} of {} queued as job array {}, merge job {} after them\n  watch: proood status {}",
            proood_pipeline::slurm::array_spec(&s.shards),
            record.shards,
            s.array_job,
            s.merge_job,
            record.out.display()
        );
    }
    Ok(())
}

fn submit(a: SubmitArgs) -> Result<()> {
    if a.shards == 0 {
        bail!("--shards 0: give at least 1");
    }
    let args = run_args(&a)?;
    // The run as one shard would resolve it: every error now, before anything is queued.
    let line = RunLine::try_parse_from(
        std::iter::once("run".to_owned())
            .chain(args.iter().cloned())
            .chain(["--shard".to_owned(), format!("0/{}", a.shards)]),
    )
    .map_err(|e| anyhow::anyhow!("the run's flags: {e}"))?;
    let cfg = super::run::resolve(&line.run)?;
    if u64::from(a.shards) > cfg.whole_run.frames {
        bail!(
            "--shards {}: the run has only {} frames; give at most that many shards",
            a.shards,
            cfg.whole_run.frames
        );
    }
    let mut resources = Resources::of(&cfg);
    if let Some(c) = a.cpus_per_task {
        resources.cpus_per_task = c.max(1);
    }
    if let Some(m) = a.mem {
        resources.mem_mib = m.max(64);
    }
    let mut record = SubmitRecord {
        exe: std::env::current_exe().context("finding the proood executable")?,
        run_args: args,
        out: absolute(&a.out)?,
        shards: a.shards,
        resources,
        options: BatchOptions {
            partition: a.partition,
            time: a.time,
            account: a.account,
            extra: a.sbatch_args,
        },
        submissions: Vec::new(),
    };
    let indices: Vec<u32> = (0..a.shards).collect();
    if let Some(s) = queue(&mut record, &indices, &[], a.dry_run)? {
        report(&record, &s, a.json)?;
    }
    Ok(())
}

/// The array tasks of `job` still in Slurm's queue (pending or running).
fn queued_tasks(job: &str) -> Result<Vec<u32>> {
    let out = Command::new("squeue")
        .args(["-h", "-r", "-j", job, "-o", "%K"])
        .output()
        .context("running squeue")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        // A job Slurm no longer knows has nothing queued.
        if err.contains("Invalid job id") {
            return Ok(Vec::new());
        }
        bail!("squeue -j {job} failed: {}", err.trim());
    }
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect())
}

fn resume(a: ResumeArgs) -> Result<()> {
    let out = absolute(&a.out)?;
    let mut record = SubmitRecord::load(&out).map_err(anyhow::Error::msg)?;
    let st = status(&out).map_err(anyhow::Error::msg)?;
    // Each shard's latest array task, if Slurm still has it queued.
    let mut queued: Vec<(u32, String)> = Vec::new();
    for s in record.submissions.iter().rev() {
        for t in queued_tasks(&s.array_job)? {
            if !queued.iter().any(|(i, _)| *i == t) {
                queued.push((t, format!("{}_{t}", s.array_job)));
            }
        }
    }
    let again: Vec<u32> = st
        .shard_status
        .iter()
        .filter(|s| s.state != ShardState::Done && !queued.iter().any(|(i, _)| *i == s.index))
        .map(|s| s.index)
        .collect();
    if again.is_empty() {
        let waiting = queued.len();
        if st.complete && !st.merged {
            bail!(
                "every shard of {} is done; merge them with `proood merge {}`",
                out.display(),
                out.display()
            );
        }
        println!(
            "proood slurm: nothing to queue again in {} ({} shard(s) still queued or running, {} done)",
            out.display(),
            waiting,
            st.shard_status
                .iter()
                .filter(|s| s.state == ShardState::Done)
                .count()
        );
        return Ok(());
    }
    if let Some(last) = record.submissions.last()
        && !a.dry_run
    {
        // The earlier merge job waits for shards that will not succeed now: replace it.
        let _ = Command::new("scancel").arg(&last.merge_job).status();
    }
    let still: Vec<String> = queued.into_iter().map(|(_, id)| id).collect();
    if let Some(s) = queue(&mut record, &again, &still, a.dry_run)? {
        report(&record, &s, a.json)?;
    }
    Ok(())
}
