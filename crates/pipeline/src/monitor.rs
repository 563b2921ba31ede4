//! [`Monitor`]: the orchestrator's view of a running pipeline, built from the stages'
//! [`Event`]s alone (the same for processes and threads): frames finished per stage, the
//! last frame of each stage, the slowest stage, skipped frames, and (for `--profile`) every
//! frame's busy interval per stage.

use std::time::Instant;

use crate::observe::{Event, StageReport};
use proood_config::StageName;

/// One busy interval of one stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    /// The stage.
    pub stage: StageName,
    /// Sequence index.
    pub sequence: u64,
    /// Frame index.
    pub frame: u64,
    /// Start, ns since the epoch.
    pub start_ns: u64,
    /// End.
    pub end_ns: u64,
}

/// Per-stage progress.
#[derive(Debug, Clone, Default)]
pub struct StageState {
    /// Process id, once ready.
    pub pid: Option<u32>,
    /// Ready for the start signal.
    pub ready: bool,
    /// Frames finished.
    pub frames: u64,
    /// Frames failed here.
    pub failed: u64,
    /// The last frame finished (sequence, frame).
    pub last_frame: Option<(u64, u64)>,
    /// Sum of busy time, ns.
    pub busy_ns: u64,
    /// Final report.
    pub report: Option<StageReport>,
    /// The error it stopped with.
    pub error: Option<String>,
}

/// The orchestrator's view of a run.
#[derive(Debug)]
pub struct Monitor {
    /// State per stage, in stream order.
    pub stages: Vec<StageState>,
    /// Frames failed in some stage: (sequence, frame, reason), first report per frame.
    pub failed_frames: Vec<(u64, u64, String)>,
    /// Busy intervals (kept only when `record_spans`).
    pub spans: Vec<Span>,
    /// Whether to keep the spans.
    pub record_spans: bool,
    /// Frames the run streams.
    pub total_frames: u64,
    /// When streaming started.
    pub started: Option<Instant>,
    /// Sequence names, for frame ids.
    pub sequences: Vec<String>,
}

impl Monitor {
    /// A monitor of a run of `total_frames` frames over `sequences`.
    pub fn new(total_frames: u64, sequences: Vec<String>, record_spans: bool) -> Monitor {
        Monitor {
            stages: vec![StageState::default(); StageName::ALL.len()],
            failed_frames: Vec::new(),
            spans: Vec::new(),
            record_spans,
            total_frames,
            started: None,
            sequences,
        }
    }

    /// Takes one event of `stage`.
    pub fn on_event(&mut self, stage: StageName, event: &Event) {
        let s = &mut self.stages[stage.index()];
        match event {
            Event::Ready { pid } => {
                s.pid = Some(*pid);
                s.ready = true;
            }
            Event::Frame {
                sequence,
                frame,
                start_ns,
                end_ns,
            } => {
                s.frames += 1;
                s.last_frame = Some((*sequence, *frame));
                s.busy_ns += end_ns.saturating_sub(*start_ns);
                if self.record_spans {
                    self.spans.push(Span {
                        stage,
                        sequence: *sequence,
                        frame: *frame,
                        start_ns: *start_ns,
                        end_ns: *end_ns,
                    });
                }
            }
            Event::Failed {
                sequence,
                frame,
                reason,
            } => {
                s.failed += 1;
                if !self
                    .failed_frames
                    .iter()
                    .any(|(a, b, _)| (a, b) == (sequence, frame))
                {
                    self.failed_frames.push((
                        *sequence,
                        *frame,
                        format!("stage '{stage}': {reason}"),
                    ));
                }
            }
            Event::Done { report } => s.report = Some(report.clone()),
            Event::Error { message } => s.error = Some(message.clone()),
        }
    }

    /// Frames through the whole pipeline (finished or failed at the last stage).
    pub fn frames_done(&self) -> u64 {
        let m = &self.stages[StageName::Metrics.index()];
        m.frames + self.failed_frames.len() as u64
    }

    /// The stage with the largest mean busy time per frame, and that time in ms.
    pub fn slowest(&self) -> Option<(StageName, f64)> {
        StageName::ALL
            .iter()
            .zip(&self.stages)
            .filter(|(_, s)| s.frames > 0)
            .map(|(n, s)| (*n, s.busy_ns as f64 / s.frames as f64 / 1e6))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// "07/000012" for a frame.
    pub fn frame_id(&self, (sequence, frame): (u64, u64)) -> String {
        let seq = self
            .sequences
            .get(sequence as usize)
            .cloned()
            .unwrap_or_else(|| format!("#{sequence}"));
        format!("{seq}/{frame:06}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_last_frames_and_the_slowest_stage() {
        let mut m = Monitor::new(3, vec!["07".into()], true);
        m.on_event(
            StageName::Lift,
            &Event::Frame {
                sequence: 0,
                frame: 4,
                start_ns: 0,
                end_ns: 30_000_000,
            },
        );
        m.on_event(
            StageName::Lift,
            &Event::Frame {
                sequence: 0,
                frame: 5,
                start_ns: 0,
                end_ns: 10_000_000,
            },
        );
        m.on_event(
            StageName::Score,
            &Event::Frame {
                sequence: 0,
                frame: 4,
                start_ns: 0,
                end_ns: 5_000_000,
            },
        );
        m.on_event(
            StageName::Depth,
            &Event::Failed {
                sequence: 0,
                frame: 6,
                reason: "no depth".into(),
            },
        );
        assert_eq!(m.stages[StageName::Lift.index()].last_frame, Some((0, 5)));
        let (slow, ms) = m.slowest().unwrap();
        assert_eq!(slow, StageName::Lift);
        assert!((ms - 20.0).abs() < 1e-9);
        assert_eq!(m.frames_done(), 1);
        assert_eq!(m.frame_id((0, 6)), "07/000006");
        assert_eq!(m.spans.len(), 3);
    }
}
