//! What a running stage tells the orchestrator, and how: [`Event`]s, written by a stage
//! process as one line each on its stdout (`@proood {json}`), or sent over a channel by a
//! stage thread; and [`Observed`], the wrapper around a [`Stage`] that emits a
//! [`Event::Frame`] for every frame it finishes and an [`Event::Failed`] for every frame it
//! fails, so the orchestrator knows progress, the slowest stage, and the last frame of a
//! stage that dies.

use std::time::Duration;

use proood_config::StageName;
pub use proood_runtime::clock::{now_ns, run_started_ns, set_run_started};
use proood_runtime::message::{MessageView, MessageWriter};
use proood_runtime::{Plan, Stage, StageError, StageProfile};
use serde::{Deserialize, Serialize};

/// Prefix of every protocol line on a stage process's stdout.
pub const LINE_PREFIX: &str = "@proood ";

/// What a stage reports at the end of a successful run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// The stage.
    pub stage: StageName,
    /// Which of its replicas (0 when it has one).
    #[serde(default)]
    pub replica: usize,
    /// Its process id (the orchestrator's for `inproc`).
    pub pid: u32,
    /// Peak resident memory of the process (VmHWM), bytes.
    pub peak_rss_bytes: u64,
    /// Counts and times of the stage loop.
    pub profile: StageProfile,
}

/// One message from a stage to the orchestrator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// Set up (model loaded, edges created); waiting for the start signal.
    Ready {
        /// Process id.
        pid: u32,
    },
    /// A frame was finished (output written / consumed) between the two times.
    Frame {
        /// Sequence index.
        sequence: u64,
        /// Frame index.
        frame: u64,
        /// When the stage started on it, ns since the epoch.
        start_ns: u64,
        /// When it finished.
        end_ns: u64,
    },
    /// A frame failed in this stage.
    Failed {
        /// Sequence index.
        sequence: u64,
        /// Frame index.
        frame: u64,
        /// Why.
        reason: String,
    },
    /// The stage finished the stream.
    Done {
        /// Its report.
        report: StageReport,
    },
    /// The stage stopped with an error.
    Error {
        /// The error.
        message: String,
    },
}

impl Event {
    /// The protocol line of the event.
    pub fn to_line(&self) -> String {
        format!(
            "{LINE_PREFIX}{}",
            serde_json::to_string(self).unwrap_or_else(|_| "{}".into())
        )
    }

    /// Parses a protocol line; `None` for any other output.
    pub fn from_line(line: &str) -> Option<Event> {
        serde_json::from_str(line.strip_prefix(LINE_PREFIX)?).ok()
    }
}

/// Peak resident memory of this process (VmHWM of /proc/self/status), bytes; 0 if unknown.
pub fn peak_rss_bytes() -> u64 {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return 0;
    };
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// A test hook: `PROOOD_DEBUG_STAGE_DELAY_MS=lift=200` makes the named stage sleep that long
/// before each frame, so fault tests can stop a run in the middle deterministically.
fn debug_delay(stage: StageName) -> Option<Duration> {
    let v = std::env::var("PROOOD_DEBUG_STAGE_DELAY_MS").ok()?;
    v.split(',').find_map(|kv| {
        let (k, ms) = kv.split_once('=')?;
        (k.trim() == stage.as_str())
            .then(|| ms.trim().parse().ok().map(Duration::from_millis))
            .flatten()
    })
}

/// A [`Stage`] that reports every finished and failed frame (see the module docs).
pub struct Observed<'s> {
    inner: Box<dyn Stage + 's>,
    emit: Box<dyn FnMut(Event) + 's>,
    started_ns: u64,
    current: Option<(u64, u64)>,
    delay: Option<Duration>,
}

impl<'s> Observed<'s> {
    /// Wraps `inner` (stage `name`); `emit` receives the events.
    pub fn new(
        name: StageName,
        inner: Box<dyn Stage + 's>,
        emit: Box<dyn FnMut(Event) + 's>,
    ) -> Observed<'s> {
        Observed {
            inner,
            emit,
            started_ns: 0,
            current: None,
            delay: debug_delay(name),
        }
    }

    fn failed(&mut self, e: &StageError) {
        let (sequence, frame) = self
            .current
            .or_else(|| self.inner.failed_frame())
            .unwrap_or((0, 0));
        (self.emit)(Event::Failed {
            sequence,
            frame,
            reason: e.to_string(),
        });
    }

    fn finished(&mut self) {
        if let Some((sequence, frame)) = self.current {
            (self.emit)(Event::Frame {
                sequence,
                frame,
                start_ns: self.started_ns,
                end_ns: now_ns(),
            });
        }
    }
}

impl Stage for Observed<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        if let Some(d) = self.delay {
            std::thread::sleep(d);
        }
        self.started_ns = now_ns();
        self.current = input.map(|v| (v.sequence(), v.frame()));
        let planned = self.inner.plan(input);
        match &planned {
            Ok(Plan::Send(p)) => self.current = Some((p.meta.sequence, p.meta.frame)),
            Ok(Plan::Done) => self.finished(),
            Ok(Plan::EndOfStream) => {}
            Err(e) => {
                if input.is_none() {
                    self.current = self.inner.failed_frame();
                }
                self.failed(e);
            }
        }
        planned
    }

    fn write(
        &mut self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        let written = self.inner.write(input, out);
        match &written {
            Ok(()) => self.finished(),
            Err(e) => self.failed(e),
        }
        written
    }

    fn finish(&mut self) -> Result<(), StageError> {
        self.inner.finish()
    }

    fn upstream_failed(&mut self, sequence: u64, frame: u64, reason: &str) {
        self.inner.upstream_failed(sequence, frame, reason);
    }

    fn failed_frame(&self) -> Option<(u64, u64)> {
        self.inner.failed_frame()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_round_trip_as_lines_and_other_output_is_ignored() {
        let e = Event::Failed {
            sequence: 1,
            frame: 7,
            reason: "bad \"png\"\nline".into(),
        };
        let line = e.to_line();
        assert!(line.starts_with(LINE_PREFIX) && !line.contains('\n'));
        assert_eq!(Event::from_line(&line), Some(e));
        assert_eq!(Event::from_line("libtorch says hi"), None);
        assert!(peak_rss_bytes() > 0);
    }
}
