//! The shard plan: which frames one shard of a run owns, written to
//! `OUT/shard-<i>-of-<n>/shard.json` when the shard starts, so that a merge can check it has
//! every shard of one run exactly once, all made with one configuration ([`check_set`]).
//!
//! The rule is [`crate::resolve`]'s: the run's frames (every sequence's range, in stream
//! order) are cut into `n` contiguous parts of `floor(N i / n) .. floor(N (i + 1) / n)`
//! frames, so shards differ by at most one frame whatever the sequences' lengths, and the
//! plan of a shard depends on the dataset, the sequences, the frame range and `i / n` only.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::fingerprint::Fingerprint;
use crate::resolved::{ResolvedPipeline, WholeRun};

/// The frames of one sequence a shard owns.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SequenceFrames {
    /// Sequence name.
    pub sequence: String,
    /// Its frames, in order.
    pub frames: Vec<u32>,
}

/// One shard's plan (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardPlan {
    /// 0-based shard index.
    pub index: u32,
    /// Shards of the run.
    pub count: u32,
    /// The whole run's frames, every shard together.
    pub whole_run: WholeRun,
    /// Frames of this shard.
    pub frames: u64,
    /// This shard's frames by sequence (sequences it has frames of, in stream order).
    pub sequences: Vec<SequenceFrames>,
    /// What the outputs depend on (checkpoint, dataset, scores, ...), as `--resume` checks it.
    pub fingerprint: Fingerprint,
}

/// Why a set of shards cannot be merged.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("shard {shard}: {problem}. Fix: {fix}")]
pub struct ShardError {
    /// The shard (`1 of 3 (OUT/shard-1-of-3)`), or the folder.
    pub shard: String,
    /// What is wrong.
    pub problem: String,
    /// What to do.
    pub fix: String,
}

/// The plan's file name in a shard's folder.
pub const PLAN_FILE: &str = "shard.json";

impl ShardPlan {
    /// The plan of a resolved shard run; `None` without a shard.
    pub fn of(cfg: &ResolvedPipeline) -> Option<ShardPlan> {
        let shard = cfg.shard?;
        let sequences: Vec<SequenceFrames> = cfg
            .sequences
            .iter()
            .filter(|p| !p.selected.is_empty())
            .map(|p| SequenceFrames {
                sequence: p.name.clone(),
                frames: p.selected.clone(),
            })
            .collect();
        let mut fingerprint = Fingerprint::of(cfg);
        // A sequence without frames here has no depth source of its own to compare.
        let mine = |entry: &String| {
            sequences
                .iter()
                .any(|s| entry.starts_with(&format!("{}: ", s.sequence)))
        };
        fingerprint.depth = fingerprint
            .depth
            .map(|d| d.into_iter().filter(mine).collect());
        Some(ShardPlan {
            index: shard.index,
            count: shard.count,
            whole_run: cfg.whole_run.clone(),
            frames: sequences.iter().map(|s| s.frames.len() as u64).sum(),
            sequences,
            fingerprint,
        })
    }

    /// `shard-<i>-of-<n>`, the shard's folder under the run's output root.
    pub fn folder_name(index: u32, count: u32) -> String {
        format!("shard-{index}-of-{count}")
    }

    /// Writes `dir/shard.json`.
    pub fn save(&self, dir: &Path) -> Result<(), crate::ConfigError> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| crate::ConfigError::Internal(format!("shard plan: {e}")))?;
        proood_formats::atomic::write_bytes(&dir.join(PLAN_FILE), text.as_bytes())?;
        Ok(())
    }

    /// Reads `dir/shard.json`.
    pub fn load(dir: &Path) -> Result<ShardPlan, ShardError> {
        let path = dir.join(PLAN_FILE);
        let bad = |problem: String| ShardError {
            shard: dir.display().to_string(),
            problem,
            fix: "run the shard again (`proood run ... --shard I/N --resume`) to rewrite its plan"
                .into(),
        };
        let text = std::fs::read_to_string(&path)
            .map_err(|e| bad(format!("cannot read {}: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| bad(format!("{} is not a shard plan: {e}", path.display())))
    }
}

/// A shard found on disk: its folder and its plan.
#[derive(Debug, Clone)]
pub struct FoundShard {
    /// `OUT/shard-<i>-of-<n>`.
    pub dir: PathBuf,
    /// Its `shard.json`.
    pub plan: ShardPlan,
}

impl FoundShard {
    /// `1 of 3 (OUT/shard-1-of-3)`.
    pub fn label(&self) -> String {
        format!(
            "{} of {} ({})",
            self.plan.index,
            self.plan.count,
            self.dir.display()
        )
    }
}

/// The shard folders under a run's output root (`shard-<i>-of-<n>` with a number pair), by
/// count and index.
pub fn shard_dirs(out: &Path) -> Vec<(u32, u32, PathBuf)> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(out) else {
        return found;
    };
    for e in entries.flatten() {
        let path = e.path();
        if let Some((i, n)) = folder_shard(&path)
            && path.is_dir()
        {
            found.push((n, i, path));
        }
    }
    found.sort();
    found.into_iter().map(|(n, i, p)| (i, n, p)).collect()
}

/// Checks that `shards` are every shard of one run exactly once, made with one
/// configuration and model: a missing shard, one given twice, a folder whose plan is of
/// another shard, or shards of different runs, configurations or models are refused, naming
/// the shard.
pub fn check_set(shards: &[FoundShard]) -> Result<(), ShardError> {
    let Some(first) = shards.first() else {
        return Err(ShardError {
            shard: "(none)".into(),
            problem: "no shard was given".into(),
            fix: "give the run's output folder, which holds shard-<i>-of-<n>/ folders".into(),
        });
    };
    for s in shards {
        if let Some((i, n)) = folder_shard(&s.dir)
            && (i, n) != (s.plan.index, s.plan.count)
        {
            return Err(ShardError {
                shard: s.label(),
                problem: format!(
                    "the folder is named for shard {i} of {n} but its plan is of shard {} of {}",
                    s.plan.index, s.plan.count
                ),
                fix: "use the folders as `proood run --shard` wrote them (do not rename or copy them)".into(),
            });
        }
        if s.plan.count != first.plan.count {
            return Err(ShardError {
                shard: s.label(),
                problem: format!(
                    "it is a shard of a run in {} shards, and {} is of one in {}",
                    s.plan.count,
                    first.label(),
                    first.plan.count
                ),
                fix: "merge the shards of one run only".into(),
            });
        }
        if s.plan.whole_run != first.plan.whole_run {
            return Err(ShardError {
                shard: s.label(),
                problem: format!(
                    "it covers another run's frames ({} frames, digest {}) than {} ({} frames, digest {})",
                    s.plan.whole_run.frames,
                    short(&s.plan.whole_run.digest),
                    first.label(),
                    first.plan.whole_run.frames,
                    short(&first.plan.whole_run.digest)
                ),
                fix: "run every shard with the same dataset, sequences and frame range".into(),
            });
        }
        if let Some(d) = s.plan.fingerprint.difference_from(&first.plan.fingerprint) {
            return Err(ShardError {
                shard: s.label(),
                problem: format!(
                    "it was made with {} {}, and {} with {}",
                    d.what,
                    d.now,
                    first.label(),
                    d.was
                ),
                fix: "run every shard with the same pipeline.toml, flags and checkpoint (rerun this one without --resume into the same --out)".into(),
            });
        }
    }
    let count = first.plan.count;
    for index in 0..count {
        let with: Vec<&FoundShard> = shards.iter().filter(|s| s.plan.index == index).collect();
        match with.as_slice() {
            [] => {
                return Err(ShardError {
                    shard: format!("{index} of {count}"),
                    problem: format!(
                        "it is missing (no {} with its plan)",
                        ShardPlan::folder_name(index, count)
                    ),
                    fix: format!(
                        "run it (`proood run ... --shard {index}/{count}`, or `proood slurm resume OUT`), then merge again"
                    ),
                });
            }
            [_] => {}
            [a, b, ..] => {
                return Err(ShardError {
                    shard: format!("{index} of {count}"),
                    problem: format!(
                        "it was given twice: {} and {}",
                        a.dir.display(),
                        b.dir.display()
                    ),
                    fix: "give every shard once".into(),
                });
            }
        }
    }
    let total: u64 = shards.iter().map(|s| s.plan.frames).sum();
    if total != first.plan.whole_run.frames {
        return Err(ShardError {
            shard: first.label(),
            problem: format!(
                "the shards' plans hold {total} frames, and the run has {}",
                first.plan.whole_run.frames
            ),
            fix: "rerun the shards with this version of proood".into(),
        });
    }
    Ok(())
}

fn short(digest: &str) -> &str {
    digest.get(..12).unwrap_or(digest)
}

/// `(i, n)` of a folder named `shard-<i>-of-<n>`.
fn folder_shard(dir: &Path) -> Option<(u32, u32)> {
    let name = dir.file_name()?.to_str()?;
    let (i, n) = name.strip_prefix("shard-")?.split_once("-of-")?;
    Some((i.parse().ok()?, n.parse().ok()?))
}
