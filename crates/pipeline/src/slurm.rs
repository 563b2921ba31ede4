//! Slurm batch scripts of a sharded run (`proood slurm submit` and `resume`): a job array of
//! `proood run ... --shard $SLURM_ARRAY_TASK_ID/N --resume` (the shard count written in, so a
//! resubmitted subset of the array keeps it) and a merge job of `proood merge OUT`, run after
//! every shard succeeded (`--dependency=afterok`, cancelled by Slurm when one fails), and the
//! resources a shard asks for, from the pipeline's stages.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use proood_config::{ResolvedPipeline, StageName};

/// Memory a stage process takes besides its model and queues (measured peaks of the `tiny`
/// stages are 0.2-0.6 GiB), MiB.
const PROCESS_MIB: u64 = 512;

/// What one shard asks Slurm for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Resources {
    /// `--cpus-per-task`: every stage replica's threads.
    pub cpus_per_task: usize,
    /// `--mem`, MiB: a share per stage process, the checkpoint once per model-stage process,
    /// and the queues' shared memory (charged to the job).
    pub mem_mib: u64,
    /// `--gres=gpu:1` when a stage runs on CUDA.
    pub gpu: bool,
}

impl Resources {
    /// From the stages of `cfg`.
    pub fn of(cfg: &ResolvedPipeline) -> Resources {
        let instances = cfg.instances();
        let cpus = instances
            .iter()
            .map(|i| cfg.stage(i.name).threads.max(1))
            .sum();
        let checkpoint_mib =
            std::fs::metadata(&cfg.checkpoint).map_or(0, |m| m.len().div_ceil(1 << 20));
        let model_processes = instances
            .iter()
            .filter(|i| {
                matches!(
                    i.name,
                    StageName::Lift | StageName::Refine | StageName::Backbone | StageName::Score
                )
            })
            .count() as u64;
        let shm_mib = cfg.shm_bytes().div_ceil(1 << 20);
        Resources {
            cpus_per_task: cpus,
            mem_mib: PROCESS_MIB * instances.len() as u64
                + checkpoint_mib * model_processes
                + shm_mib,
            gpu: cfg.stages.iter().any(|s| s.device.starts_with("cuda")),
        }
    }
}

/// Options of the batch scripts besides the run.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` of a shard (and of the merge job).
    pub time: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// Further `#SBATCH` arguments, verbatim (`--qos=long`).
    pub extra: Vec<String>,
}

/// `'text'` for bash, single quotes inside escaped.
pub fn shell_quote(text: &str) -> String {
    if !text.is_empty()
        && text
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_./=:,+@%".contains(&b))
    {
        return text.to_owned();
    }
    format!("'{}'", text.replace('\'', "'\\''"))
}

/// The folder of the batch scripts and job logs: `OUT/slurm/`.
pub fn slurm_dir(out: &Path) -> PathBuf {
    out.join("slurm")
}

fn header(lines: &mut Vec<String>, name: &str, options: &BatchOptions) {
    lines.push("#!/bin/bash".into());
    lines.push(format!("#SBATCH --job-name={name}"));
    for (flag, v) in [
        ("--partition", &options.partition),
        ("--time", &options.time),
        ("--account", &options.account),
    ] {
        if let Some(v) = v {
            lines.push(format!("#SBATCH {flag}={v}"));
        }
    }
    for e in &options.extra {
        lines.push(format!("#SBATCH {e}"));
    }
}

/// The job array's script: shards `indices` of `count`, each `proood run` with `run_args`
/// (everything but `--shard` and `--resume`) into `out`.
#[allow(clippy::too_many_arguments)]
pub fn array_script(
    exe: &Path,
    run_args: &[String],
    out: &Path,
    count: u32,
    indices: &[u32],
    resources: &Resources,
    options: &BatchOptions,
) -> String {
    let mut l = Vec::new();
    header(&mut l, "proood-shards", options);
    l.push(format!("#SBATCH --array={}", array_spec(indices)));
    l.push(format!(
        "#SBATCH --cpus-per-task={}",
        resources.cpus_per_task
    ));
    l.push(format!("#SBATCH --mem={}M", resources.mem_mib));
    if resources.gpu {
        l.push("#SBATCH --gres=gpu:1".into());
    }
    l.push(format!(
        "#SBATCH --output={}",
        slurm_dir(out).join("shard-%a.out").display()
    ));
    l.push(format!(
        "# Written by `proood slurm`: shard $SLURM_ARRAY_TASK_ID of {count} of the run in {}.",
        out.display()
    ));
    l.push("# --resume keeps the frames a failed or cancelled try of the shard completed.".into());
    l.push("set -euo pipefail".into());
    let mut cmd = vec![shell_quote(&exe.display().to_string()), "run".into()];
    cmd.extend(run_args.iter().map(|a| shell_quote(a)));
    cmd.push("--shard".into());
    cmd.push(format!("\"${{SLURM_ARRAY_TASK_ID}}/{count}\""));
    cmd.push("--resume".into());
    l.push(format!("exec {}", cmd.join(" ")));
    l.push(String::new());
    l.join("\n")
}

/// The merge job's script: `proood merge OUT`.
pub fn merge_script(exe: &Path, out: &Path, options: &BatchOptions) -> String {
    let mut l = Vec::new();
    header(&mut l, "proood-merge", options);
    l.push("#SBATCH --cpus-per-task=1".into());
    l.push("#SBATCH --mem=4096M".into());
    l.push(format!(
        "#SBATCH --output={}",
        slurm_dir(out).join("merge.out").display()
    ));
    l.push("# Written by `proood slurm`: runs once every shard of the array succeeded.".into());
    l.push("set -euo pipefail".into());
    l.push(format!(
        "exec {} merge {}",
        shell_quote(&exe.display().to_string()),
        shell_quote(&out.display().to_string())
    ));
    l.push(String::new());
    l.join("\n")
}

/// `0-2` for consecutive indices, else `1,4,5`.
pub fn array_spec(indices: &[u32]) -> String {
    let consecutive = indices.windows(2).all(|w| w[1] == w[0] + 1);
    match (indices.first(), indices.last()) {
        (Some(a), Some(b)) if consecutive && indices.len() > 1 => format!("{a}-{b}"),
        _ => indices
            .iter()
            .map(u32::to_string)
            .collect::<Vec<_>>()
            .join(","),
    }
}

/// One submission of `proood slurm`: the array, its merge job, the shards it covers.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Submission {
    /// The array's job id.
    pub array_job: String,
    /// The merge job's id.
    pub merge_job: String,
    /// The shards (array indices) submitted.
    pub shards: Vec<u32>,
    /// When, seconds since the epoch.
    pub submitted_unix_s: u64,
}

/// `OUT/slurm/submit.json`: what `proood slurm resume` needs to resubmit shards.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SubmitRecord {
    /// The `proood` executable.
    pub exe: PathBuf,
    /// The arguments of `proood run` (without `--shard` and `--resume`).
    pub run_args: Vec<String>,
    /// The run's output folder.
    pub out: PathBuf,
    /// Shards of the run.
    pub shards: u32,
    /// What a shard asks for.
    pub resources: Resources,
    /// Partition, time, account, extra `#SBATCH` lines.
    pub options: BatchOptions,
    /// Every submission, first to last.
    pub submissions: Vec<Submission>,
}

impl SubmitRecord {
    /// `OUT/slurm/submit.json`.
    pub fn path(out: &Path) -> PathBuf {
        slurm_dir(out).join("submit.json")
    }

    /// Reads it.
    pub fn load(out: &Path) -> Result<SubmitRecord, String> {
        let p = SubmitRecord::path(out);
        let text = std::fs::read_to_string(&p).map_err(|e| {
            format!(
                "{}: {e}; the run was not submitted with `proood slurm submit` (or --out differs)",
                p.display()
            )
        })?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
    }

    /// Writes it.
    pub fn save(&self) -> Result<(), String> {
        let p = SubmitRecord::path(&self.out);
        let text = serde_json::to_string_pretty(self).map_err(|e| e.to_string())?;
        proood_formats::atomic::write_bytes(&p, text.as_bytes())
            .map_err(|e| format!("{}: {e}", p.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_hold_the_shard_count_the_resources_and_quoted_paths() {
        let r = Resources {
            cpus_per_task: 8,
            mem_mib: 4608,
            gpu: true,
        };
        let options = BatchOptions {
            partition: Some("gpu".into()),
            time: Some("02:00:00".into()),
            account: None,
            extra: vec!["--qos=long".into()],
        };
        let args: Vec<String> = ["--data", "/data/kitti dir", "--out", "/scratch/o"]
            .map(String::from)
            .to_vec();
        let s = array_script(
            Path::new("/opt/proood"),
            &args,
            Path::new("/scratch/o"),
            3,
            &[0, 1, 2],
            &r,
            &options,
        );
        for line in [
            "#SBATCH --array=0-2",
            "#SBATCH --cpus-per-task=8",
            "#SBATCH --mem=4608M",
            "#SBATCH --gres=gpu:1",
            "#SBATCH --partition=gpu",
            "#SBATCH --time=02:00:00",
            "#SBATCH --qos=long",
            "#SBATCH --output=/scratch/o/slurm/shard-%a.out",
            "exec /opt/proood run --data '/data/kitti dir' --out /scratch/o --shard \"${SLURM_ARRAY_TASK_ID}/3\" --resume",
        ] {
            assert!(s.lines().any(|l| l == line), "no {line:?} in\n{s}");
        }
        let again = array_script(
            Path::new("/opt/proood"),
            &args,
            Path::new("/scratch/o"),
            3,
            &[2],
            &r,
            &BatchOptions::default(),
        );
        assert!(
            again.contains("#SBATCH --array=2\n") && !again.contains("--partition"),
            "{again}"
        );
        let m = merge_script(Path::new("/opt/proood"), Path::new("/scratch/o"), &options);
        assert!(m.contains("exec /opt/proood merge /scratch/o\n"), "{m}");
        assert_eq!(array_spec(&[1, 4, 5]), "1,4,5");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
    }
}
