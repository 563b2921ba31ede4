//! Command-line overrides of `pipeline.toml` (`proood run --data DIR ...`): every flag
//! replaces the file's value; the shard may also come from the cluster engine's environment
//! (Kubernetes Indexed Jobs, Slurm job arrays).

use std::path::PathBuf;

use crate::error::ConfigError;
use crate::resolved::{OnFrameError, Shard, Transport};
use crate::score_flags::ScoreFlags;

/// Values given on the command line (`None` / `false`: keep the file's).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--data`: dataset root.
    pub data: Option<PathBuf>,
    /// `--dataset`: descriptor name or file.
    pub descriptor: Option<String>,
    /// `--sequences`.
    pub sequences: Option<Vec<String>>,
    /// `--frames START..END`.
    pub frames: Option<String>,
    /// `--out`.
    pub out: Option<PathBuf>,
    /// `--transport`.
    pub transport: Option<Transport>,
    /// `--resume`.
    pub resume: bool,
    /// `--shard i/n`.
    pub shard: Option<String>,
    /// `--on-frame-error`.
    pub on_frame_error: Option<OnFrameError>,
    /// `--model`.
    pub model: Option<PathBuf>,
    /// The score flags (`--method`, `--logit-cue`, ...).
    pub score: ScoreFlags,
    /// `--candidates-threshold`.
    pub candidates_threshold: Option<f32>,
    /// `--candidates-min-voxels`.
    pub candidates_min_voxels: Option<usize>,
    /// `--previews`.
    pub previews: bool,
    /// `--threads`: libtorch threads of every model stage (and the depth model).
    pub threads: Option<usize>,
    /// `--device`: device of every model stage.
    pub device: Option<String>,
    /// `--precision`: compute precision of the lift, refine and backbone stages.
    pub precision: Option<proood_model::Precision>,
    /// `--replicas STAGE=N`, each as given.
    pub replicas: Vec<String>,
    /// `--profile`.
    pub profile: bool,
    /// `--mcap FILE`: record the run (one sequence) into this MCAP file.
    pub mcap: Option<PathBuf>,
}

/// Parses `"i/n"` (0-based i < n).
pub fn parse_shard(key: &str, value: &str) -> Result<Shard, ConfigError> {
    let bad = |problem: &str| {
        ConfigError::key(
            "command line: ",
            key,
            value,
            problem,
            "give the shard as INDEX/COUNT with 0 <= INDEX < COUNT, e.g. --shard 0/4",
        )
    };
    let (i, n) = value
        .split_once('/')
        .ok_or_else(|| bad("not of the form INDEX/COUNT"))?;
    let index: u32 = i.trim().parse().map_err(|_| bad("INDEX is not a number"))?;
    let count: u32 = n.trim().parse().map_err(|_| bad("COUNT is not a number"))?;
    if count == 0 || index >= count {
        return Err(bad("INDEX must be below COUNT, and COUNT at least 1"));
    }
    Ok(Shard { index, count })
}

/// The shard from `--shard`, else from the environment:
/// `JOB_COMPLETION_INDEX` with `JOB_COMPLETION_COUNT` (set the count from the Indexed Job's
/// `completions` in the pod spec), or `SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_COUNT`
/// (and `SLURM_ARRAY_TASK_MIN` as the first id, default 0).
pub fn shard_from(
    cli: Option<&str>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<Shard>, ConfigError> {
    let auto = cli.is_some_and(|v| v.trim() == "auto");
    if let Some(v) = cli.filter(|_| !auto) {
        return parse_shard("--shard", v).map(Some);
    }
    let pairs = [
        ("JOB_COMPLETION_INDEX", "JOB_COMPLETION_COUNT", None),
        (
            "SLURM_ARRAY_TASK_ID",
            "SLURM_ARRAY_TASK_COUNT",
            Some("SLURM_ARRAY_TASK_MIN"),
        ),
    ];
    for (index_var, count_var, min_var) in pairs {
        let Some(index) = env(index_var) else {
            continue;
        };
        let count = env(count_var).ok_or_else(|| {
            ConfigError::key(
                "environment: ",
                index_var,
                &index,
                format!("{count_var} is not set, so the number of shards is unknown"),
                format!("set {count_var} to the number of shards, or pass --shard INDEX/COUNT"),
            )
        })?;
        let num = |var: &str, v: &str| -> Result<u32, ConfigError> {
            v.trim().parse().map_err(|_| {
                ConfigError::key(
                    "environment: ",
                    var,
                    v,
                    "not a number",
                    "unset it or give a non-negative integer",
                )
            })
        };
        let min = match min_var.and_then(env) {
            Some(m) => num(min_var.unwrap_or_default(), &m)?,
            None => 0,
        };
        let i = num(index_var, &index)?.checked_sub(min).ok_or_else(|| {
            ConfigError::key(
                "environment: ",
                index_var,
                &index,
                "below SLURM_ARRAY_TASK_MIN",
                "check the array's index range",
            )
        })?;
        return parse_shard(index_var, &format!("{i}/{}", num(count_var, &count)?)).map(Some);
    }
    if auto {
        return Err(ConfigError::key(
            "command line: ",
            "--shard",
            "auto",
            "neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set",
            "run it as a task of a job array or Indexed Job, or give the shard as --shard INDEX/COUNT",
        ));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_from_flag_and_environment() {
        let none = |_: &str| None;
        assert_eq!(
            shard_from(Some("1/4"), &none).unwrap(),
            Some(Shard { index: 1, count: 4 })
        );
        assert!(shard_from(Some("4/4"), &none).is_err());
        assert!(shard_from(Some("x"), &none).is_err());
        assert_eq!(shard_from(None, &none).unwrap(), None);
        let e = shard_from(Some("auto"), &none).unwrap_err().to_string();
        assert!(
            e.contains("SLURM_ARRAY_TASK_ID") && e.contains("--shard INDEX/COUNT"),
            "{e}"
        );
        let slurm = |k: &str| match k {
            "SLURM_ARRAY_TASK_ID" => Some("1".to_owned()),
            "SLURM_ARRAY_TASK_COUNT" => Some("3".to_owned()),
            _ => None,
        };
        assert_eq!(
            shard_from(Some("auto"), &slurm).unwrap(),
            Some(Shard { index: 1, count: 3 })
        );
        let k8s = |k: &str| match k {
            "JOB_COMPLETION_INDEX" => Some("2".to_owned()),
            "JOB_COMPLETION_COUNT" => Some("3".to_owned()),
            _ => None,
        };
        assert_eq!(
            shard_from(None, &k8s).unwrap(),
            Some(Shard { index: 2, count: 3 })
        );
        let slurm = |k: &str| match k {
            "SLURM_ARRAY_TASK_ID" => Some("5".to_owned()),
            "SLURM_ARRAY_TASK_COUNT" => Some("4".to_owned()),
            "SLURM_ARRAY_TASK_MIN" => Some("3".to_owned()),
            _ => None,
        };
        assert_eq!(
            shard_from(None, &slurm).unwrap(),
            Some(Shard { index: 2, count: 4 })
        );
        let no_count = |k: &str| (k == "JOB_COMPLETION_INDEX").then(|| "0".to_owned());
        let e = shard_from(None, &no_count).unwrap_err().to_string();
        assert!(e.contains("JOB_COMPLETION_COUNT"), "{e}");
    }
}
