//! `proood status OUT`: where a run stands, from its output folder alone: for a sharded run
//! every shard's plan (`shard.json`), progress file (`.proood/progress.json`) and report, for
//! a run without shards the folder's own. A shard is `done` (its report is complete),
//! `running`, `failed` (stopped by an error or a signal: its message), `stale` (its progress
//! file says running but was not rewritten for [`STALE_S`] seconds, or its process is gone
//! from this host: a killed job or a lost node) or `not started`. fps is a shard's frames
//! this run over its time so far; the ETA of the run is the slowest running shard's.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::progress::{self, Progress, RunState, unix_now};
use proood_config::shard_plan::{ShardPlan, shard_dirs};

/// A running shard whose progress file is older than this is `stale`, seconds.
pub const STALE_S: f64 = 60.0;

/// The state of one shard (or of a run without shards).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ShardState {
    /// Every frame done, report written.
    Done,
    /// Progressing.
    Running,
    /// Stopped by an error or a signal.
    Failed,
    /// Said running, but no sign of life.
    Stale,
    /// Nothing written yet.
    NotStarted,
}

impl ShardState {
    /// `done`, `running`, `failed`, `stale`, `not started`.
    pub fn name(self) -> &'static str {
        match self {
            ShardState::Done => "done",
            ShardState::Running => "running",
            ShardState::Failed => "failed",
            ShardState::Stale => "stale",
            ShardState::NotStarted => "not started",
        }
    }
}

/// One shard's status.
#[derive(Debug, Clone, Serialize)]
pub struct ShardStatus {
    /// Shard index (0 for a run without shards).
    pub index: u32,
    /// Shards of the run (1 without shards).
    pub count: u32,
    /// Its folder.
    pub dir: PathBuf,
    /// Its state.
    pub state: ShardState,
    /// Frames it owns (`None` before its plan exists).
    pub frames_planned: Option<u64>,
    /// Frames complete (kept from an earlier run, or finished by this one).
    pub frames_done: u64,
    /// Frames a second of its current (or last) run.
    pub fps: Option<f64>,
    /// Seconds left at that rate (running shards).
    pub eta_s: Option<f64>,
    /// Seconds since its progress file was written.
    pub updated_s_ago: Option<f64>,
    /// Where it runs.
    pub host: Option<String>,
    /// Its orchestrator's process id.
    pub pid: Option<u32>,
    /// Why it failed, or why it is stale.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

/// A run's status (`proood status OUT --json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunStatus {
    /// The output folder.
    pub out: PathBuf,
    /// Shards of the run (1 without shards).
    pub shards: u32,
    /// Frames of the whole run (when every shard's plan, or the run's, is known).
    pub frames_planned: Option<u64>,
    /// Frames done over all shards.
    pub frames_done: u64,
    /// Sum of the running shards' fps.
    pub fps: f64,
    /// Seconds until the last running shard is done at its rate.
    pub eta_s: Option<f64>,
    /// Every shard done.
    pub complete: bool,
    /// The merged report exists (`proood merge`), for a sharded run.
    pub merged: bool,
    /// Per shard, by index.
    pub shard_status: Vec<ShardStatus>,
}

fn report_complete(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("report.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v["run"]["complete"] == true)
}

fn process_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// The status of the run (or shard) whose own files are in `dir`.
fn of_dir(dir: &Path, index: u32, count: u32, planned: Option<u64>, now: f64) -> ShardStatus {
    let p: Option<Progress> = progress::read(dir);
    let planned = planned.or(p.as_ref().map(|p| p.frames_planned));
    let mut s = ShardStatus {
        index,
        count,
        dir: dir.to_owned(),
        state: ShardState::NotStarted,
        frames_planned: planned,
        frames_done: 0,
        fps: None,
        eta_s: None,
        updated_s_ago: None,
        host: None,
        pid: None,
        message: None,
    };
    let Some(p) = p else {
        return s;
    };
    let ago = (now - p.updated_unix_s).max(0.0);
    let elapsed = p.updated_unix_s - p.started_unix_s;
    s.frames_done = p.frames_kept + p.frames_done;
    s.fps = (elapsed > 0.0 && p.frames_done > 0).then(|| p.frames_done as f64 / elapsed);
    s.updated_s_ago = Some(ago);
    s.host = Some(p.host.clone());
    s.pid = Some(p.pid);
    s.state = match p.state {
        RunState::Done if report_complete(dir) => ShardState::Done,
        RunState::Done => {
            s.message = Some("its run ended but its report is not complete".into());
            ShardState::Failed
        }
        RunState::Failed => {
            s.message = p.message.clone();
            ShardState::Failed
        }
        RunState::Running => {
            let here = p.host == progress::host_name();
            if here && !process_alive(p.pid) {
                s.message = Some(format!("its process {} is gone", p.pid));
                ShardState::Stale
            } else if ago > STALE_S {
                s.message = Some(format!("no progress for {ago:.0} s"));
                ShardState::Stale
            } else {
                ShardState::Running
            }
        }
    };
    if s.state == ShardState::Running
        && let (Some(fps), Some(planned)) = (s.fps, planned)
    {
        s.eta_s = Some(planned.saturating_sub(s.frames_done) as f64 / fps);
    }
    s
}

/// The status of the run written to `out`.
pub fn status(out: &Path) -> Result<RunStatus, String> {
    if !out.is_dir() {
        return Err(format!(
            "{}: no such folder; give the --out of a run",
            out.display()
        ));
    }
    let now = unix_now();
    let dirs = shard_dirs(out);
    // A run queued by `proood slurm submit` knows its shards before any has started.
    let submitted = crate::slurm::SubmitRecord::load(out).ok().map(|r| r.shards);
    let mut shards = Vec::new();
    let count = if dirs.is_empty() && submitted.is_none() {
        if progress::read(out).is_none() {
            return Err(format!(
                "{}: neither a run's output folder (no .proood/progress.json) nor one of a sharded run (no shard-<i>-of-<n>/ folder)",
                out.display()
            ));
        }
        shards.push(of_dir(out, 0, 1, None, now));
        1
    } else {
        let count = submitted
            .or_else(|| dirs.iter().map(|(_, n, _)| *n).max())
            .unwrap_or(1);
        for index in 0..count {
            let dir = out.join(ShardPlan::folder_name(index, count));
            let planned = ShardPlan::load(&dir).ok().map(|p| p.frames);
            shards.push(of_dir(&dir, index, count, planned, now));
        }
        count
    };
    let frames_planned = shards.iter().map(|s| s.frames_planned).sum::<Option<u64>>();
    let running = || shards.iter().filter(|s| s.state == ShardState::Running);
    Ok(RunStatus {
        out: out.to_owned(),
        shards: count,
        frames_planned,
        frames_done: shards.iter().map(|s| s.frames_done).sum(),
        fps: running().filter_map(|s| s.fps).fold(0.0, |a, b| a + b),
        eta_s: running().filter_map(|s| s.eta_s).max_by(f64::total_cmp),
        complete: shards.iter().all(|s| s.state == ShardState::Done),
        merged: count > 1 && out.join(MERGE_RECORD).is_file(),
        shard_status: shards,
    })
}

/// The record `proood merge` writes into the run's output root.
pub const MERGE_RECORD: &str = "merge.json";

/// `proood status` as text: one line per shard and a total.
pub fn render(s: &RunStatus) -> String {
    let mut text = String::new();
    let secs = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.0} s"));
    for sh in &s.shard_status {
        let planned = sh.frames_planned.map_or("?".to_owned(), |p| p.to_string());
        let who = if sh.count > 1 {
            format!("shard {}/{}", sh.index, sh.count)
        } else {
            "run".to_owned()
        };
        let mut line = format!(
            "{who:<9}  {:<11}  {:>6} / {:<6} frames",
            sh.state.name(),
            sh.frames_done,
            planned
        );
        if let Some(fps) = sh.fps {
            line.push_str(&format!("  {fps:.2} fps"));
        }
        if sh.state == ShardState::Running {
            line.push_str(&format!("  ETA {}", secs(sh.eta_s)));
        }
        if let (Some(h), Some(p)) = (&sh.host, sh.pid) {
            line.push_str(&format!("  {h} pid {p}"));
        }
        if let Some(m) = &sh.message {
            line.push_str(&format!("\n    {}", m.lines().next().unwrap_or(m)));
        }
        text.push_str(&line);
        text.push('\n');
    }
    let planned = s.frames_planned.map_or("?".to_owned(), |p| p.to_string());
    text.push_str(&format!(
        "total: {} / {planned} frames, {:.2} fps, ETA {}{}\n",
        s.frames_done,
        s.fps,
        secs(s.eta_s),
        if s.complete {
            if s.shards > 1 && !s.merged {
                " (every shard done; merge with `proood merge OUT`)"
            } else {
                " (complete)"
            }
        } else {
            ""
        }
    ));
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, p: &Progress, report_complete: Option<bool>) {
        std::fs::create_dir_all(dir.join(".proood")).unwrap();
        std::fs::write(progress::path(dir), serde_json::to_string(p).unwrap()).unwrap();
        if let Some(c) = report_complete {
            std::fs::write(
                dir.join("report.json"),
                format!("{{\"run\": {{\"complete\": {c}}}}}"),
            )
            .unwrap();
        }
    }

    #[test]
    fn shards_are_done_running_stale_failed_or_not_started_with_rates_and_eta() {
        let out = tempfile::tempdir().unwrap();
        let now = unix_now();
        let p = |host: &str, state, kept, done, started_ago: f64, updated_ago: f64| Progress {
            host: host.into(),
            pid: std::process::id(),
            started_unix_s: now - started_ago,
            updated_unix_s: now - updated_ago,
            frames_planned: 10,
            frames_kept: kept,
            frames_done: done,
            state,
            message: (state == RunState::Failed)
                .then(|| "interrupted by signal 15 (SIGTERM)".into()),
        };
        let shard = |i: u32| out.path().join(ShardPlan::folder_name(i, 5));
        write(
            &shard(0),
            &p("elsewhere", RunState::Done, 0, 10, 20.0, 10.0),
            Some(true),
        );
        // 4 frames in 8 s: 0.5 fps, 6 - 2 kept = 4 left: 8 s.
        write(
            &shard(1),
            &p("elsewhere", RunState::Running, 2, 4, 10.0, 2.0),
            None,
        );
        write(
            &shard(2),
            &p("elsewhere", RunState::Running, 0, 1, 500.0, 300.0),
            None,
        );
        write(
            &shard(3),
            &p("elsewhere", RunState::Failed, 0, 3, 50.0, 40.0),
            Some(false),
        );
        std::fs::create_dir_all(shard(4)).unwrap();
        let s = status(out.path()).unwrap();
        let states: Vec<&str> = s.shard_status.iter().map(|x| x.state.name()).collect();
        assert_eq!(
            states,
            ["done", "running", "stale", "failed", "not started"]
        );
        let running = &s.shard_status[1];
        assert_eq!(running.frames_done, 6);
        assert!((running.fps.unwrap() - 0.5).abs() < 1e-6, "{running:?}");
        assert!((running.eta_s.unwrap() - 8.0).abs() < 1e-6, "{running:?}");
        assert_eq!(s.frames_done, 10 + 6 + 1 + 3);
        assert_eq!(s.frames_planned, None, "shard 4 has no plan yet");
        assert!((s.fps - 0.5).abs() < 1e-6 && !s.complete && !s.merged);
        assert!(
            s.shard_status[3]
                .message
                .as_deref()
                .unwrap()
                .contains("SIGTERM")
        );
        assert!(
            s.shard_status[2]
                .message
                .as_deref()
                .unwrap()
                .contains("no progress")
        );
        let text = render(&s);
        assert!(
            text.contains("shard 2/5  stale") && text.contains("total: 20 / ? frames"),
            "{text}"
        );
        // A run on this host whose process is gone is stale at once.
        let mut gone = p(&progress::host_name(), RunState::Running, 0, 1, 5.0, 1.0);
        gone.pid = u32::MAX - 1;
        write(&shard(1), &gone, None);
        assert_eq!(
            status(out.path()).unwrap().shard_status[1].state,
            ShardState::Stale
        );
        assert!(status(&out.path().join("nothing")).is_err());
    }
}
