//! `run_dir/.proood/progress.json`: where a running `proood run` stands, rewritten (atomically)
//! at most once a second while it runs and once at its end, for `proood status` to read
//! without talking to the run: who runs it (host, pid), since when, the frames it plans, kept
//! from an earlier run and finished, and whether it is running, done or failed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::monitor::Monitor;
use proood_config::ResolvedPipeline;

/// How often a running run rewrites its progress file.
const EVERY: Duration = Duration::from_secs(1);

/// The state of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    /// Streaming (or setting up).
    Running,
    /// Finished every frame.
    Done,
    /// Stopped by an error or a signal.
    Failed,
}

/// The content of `progress.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Host of the orchestrator.
    pub host: String,
    /// Its process id.
    pub pid: u32,
    /// When it started, seconds since the epoch.
    pub started_unix_s: f64,
    /// When this file was written.
    pub updated_unix_s: f64,
    /// Frames of the run (or shard).
    pub frames_planned: u64,
    /// Frames complete from an earlier run (`--resume`), not streamed again.
    pub frames_kept: u64,
    /// Frames this run finished (through the last stage, or failed in one).
    pub frames_done: u64,
    /// Running, done or failed.
    pub state: RunState,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

/// Seconds since the epoch, now.
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// This machine's host name.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_default()
}

/// The progress file of a run folder.
pub fn path(run_dir: &Path) -> PathBuf {
    run_dir.join(".proood").join("progress.json")
}

/// Reads a run folder's progress file, if it has a readable one.
pub fn read(run_dir: &Path) -> Option<Progress> {
    let text = std::fs::read_to_string(path(run_dir)).ok()?;
    serde_json::from_str(&text).ok()
}

/// Writes a run's progress file as it goes.
pub struct ProgressWriter {
    path: PathBuf,
    progress: Progress,
    last: Option<Instant>,
}

impl ProgressWriter {
    /// For the run `cfg`, starting now (writes the first version at once).
    pub fn start(cfg: &ResolvedPipeline) -> ProgressWriter {
        let planned = cfg.frames_selected() as u64;
        let now = unix_now();
        let mut w = ProgressWriter {
            path: path(&cfg.run_dir),
            progress: Progress {
                host: host_name(),
                pid: std::process::id(),
                started_unix_s: now,
                updated_unix_s: now,
                frames_planned: planned,
                frames_kept: planned.saturating_sub(cfg.frames_todo() as u64),
                frames_done: 0,
                state: RunState::Running,
                message: None,
            },
            last: None,
        };
        w.write();
        w
    }

    /// After a monitor event: rewrites the file when a second has passed.
    pub fn tick(&mut self, monitor: &Monitor) {
        self.progress.frames_done = monitor.frames_done();
        if self.last.is_none_or(|t| t.elapsed() >= EVERY) {
            self.write();
        }
    }

    /// The run ended: done, or failed with `message`.
    pub fn end(&mut self, frames_done: u64, failure: Option<String>) {
        self.progress.frames_done = frames_done;
        self.progress.state = if failure.is_some() {
            RunState::Failed
        } else {
            RunState::Done
        };
        self.progress.message = failure;
        self.write();
    }

    fn write(&mut self) {
        self.progress.updated_unix_s = unix_now();
        self.last = Some(Instant::now());
        if let Ok(text) = serde_json::to_string_pretty(&self.progress) {
            // A progress file that cannot be written must not stop the run.
            let _ = proood_formats::atomic::write_bytes(&self.path, text.as_bytes());
        }
    }
}
