//! A run after resolution: prepare the output folder, run the stages on the chosen
//! executor, write the profile. The stage values come from a [`Factory`] given by the binary
//! (the stages live in `stages/<name>`, above this crate).

use std::path::{Path, PathBuf};

use crate::error::PipelineError;
use crate::inproc::{Factory, run_threads};
use crate::monitor::Monitor;
use crate::progress::ProgressWriter;
use crate::signals::Interrupt;
use crate::supervise::{RunOutcome, cleanup, run_processes};
use proood_config::fingerprint::Fingerprint;
use proood_config::shard_plan::ShardPlan;
use proood_config::{ResolvedPipeline, Transport};

/// What a finished run gives back.
#[derive(Debug)]
pub struct RunSummary {
    /// The run id (names its shared memory).
    pub run_id: String,
    /// Reports and wall time.
    pub outcome: RunOutcome,
    /// Progress and skipped frames.
    pub monitor: Monitor,
}

/// A fresh run id: `proood-<pid>-<ns>`.
pub fn new_run_id() -> String {
    format!(
        "proood-{}-{}",
        std::process::id(),
        crate::observe::now_ns() % 1_000_000_000
    )
}

/// Runs a resolved pipeline. `exe` is the `proood` binary (for `shm`); `factory` builds a
/// stage value (for `inproc`); `tick` sees the monitor after every event.
pub fn run(
    cfg: &ResolvedPipeline,
    exe: &Path,
    factory: &Factory<'_>,
    interrupt: &Interrupt,
    tick: &mut dyn FnMut(&Monitor),
) -> Result<RunSummary, PipelineError> {
    let control = cfg.control_dir();
    std::fs::create_dir_all(&control).map_err(|e| PipelineError::Io {
        path: control.clone(),
        source: e,
    })?;
    remove_stale_run(cfg);
    remove_temp_files(&cfg.out);
    let run_id = new_run_id();
    let config_file: PathBuf = control.join("pipeline.json");
    cfg.save(&config_file)?;
    Fingerprint::of(cfg).save(&Fingerprint::path(cfg))?;
    let names = cfg.sequences.iter().map(|s| s.name.clone()).collect();
    let mut monitor = Monitor::new(
        cfg.frames_todo() as u64,
        names,
        cfg.profile,
        cfg.instances(),
    );
    if let Some(plan) = ShardPlan::of(cfg) {
        plan.save(&cfg.run_dir)?;
    }
    let mut progress = ProgressWriter::start(cfg);
    let mut tick = |m: &Monitor| {
        progress.tick(m);
        tick(m);
    };
    let tick: &mut dyn FnMut(&Monitor) = &mut tick;
    let outcome = match cfg.transport {
        Transport::Shm => run_processes(
            cfg,
            &config_file,
            exe,
            &run_id,
            &mut monitor,
            interrupt,
            tick,
        ),
        Transport::Inproc => run_threads(cfg, factory, &mut monitor, interrupt, tick),
        Transport::Sequential => {
            crate::sequential::run_in_line(cfg, factory, &mut monitor, interrupt, tick)
        }
    };
    // Every stage process is reaped by now: what a killed or failed writer left half-written
    // (a hidden temporary sibling) goes, so every file of the output folder is complete.
    remove_temp_files(&cfg.out);
    progress.end(
        monitor.frames_done(),
        outcome.as_ref().err().map(|e| e.to_string()),
    );
    let outcome = outcome?;
    crate::profile::write_all(cfg, &run_id, &outcome, &monitor)?;
    Ok(RunSummary {
        run_id,
        outcome,
        monitor,
    })
}

/// A run of the same output folder whose orchestrator was killed (`kill -9`) may have left
/// shared memory behind: remove it.
fn remove_stale_run(cfg: &ResolvedPipeline) {
    let Ok(text) = std::fs::read_to_string(cfg.control_dir().join("run.json")) else {
        return;
    };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
        return;
    };
    let (Some(id), Some(pid)) = (v["run_id"].as_str(), v["orchestrator_pid"].as_u64()) else {
        return;
    };
    if !Path::new(&format!("/proc/{pid}")).exists() {
        let _ = cleanup(id);
    }
}

/// Removes temporary files (`.<name>.tmp-<pid>`, from `proood_formats::atomic` and the
/// metrics state files) that a killed process left while writing, under `dir` (the run's
/// output root: frame files, per-frame metric states, reports).
pub fn remove_temp_files(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if path.is_dir() {
            remove_temp_files(&path);
        } else {
            let name = e.file_name().to_string_lossy().into_owned();
            // Only files of processes that are gone (another shard may be writing here).
            let writer_gone = name
                .strip_prefix('.')
                .and_then(|n| n.rsplit_once(".tmp-"))
                .and_then(|(_, pid)| pid.parse::<u32>().ok())
                .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists());
            if writer_gone {
                let _ = std::fs::remove_file(&path);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_files_of_dead_writers_go_and_those_of_live_ones_stay() {
        let dir = tempfile::tempdir().unwrap();
        // A pid that is surely gone: a child that exited and was reaped.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        child.wait().unwrap();
        let dead = child.id();
        let live = std::process::id();
        let sub = dir.path().join("sequences/07/predictions");
        std::fs::create_dir_all(&sub).unwrap();
        let files = [
            (sub.join(format!(".000001.label.tmp-{dead}")), false),
            (
                dir.path().join(format!(
                    "metrics/frames/07/.proood-metrics-Ab3xYz.tmp-{dead}"
                )),
                false,
            ),
            (dir.path().join(format!(".report.json.tmp-{dead}")), false),
            (sub.join(format!(".000002.label.tmp-{live}")), true),
            (sub.join("000000.label"), true),
            (sub.join(".hidden-not-ours"), true),
        ];
        for (f, _) in &files {
            std::fs::create_dir_all(f.parent().unwrap()).unwrap();
            std::fs::write(f, b"x").unwrap();
        }
        remove_temp_files(dir.path());
        for (f, stays) in &files {
            assert_eq!(f.exists(), *stays, "{}", f.display());
        }
    }
}
