//! [`Monitor`]: the orchestrator's view of a running pipeline, built from the stages'
//! [`Event`]s alone (the same for processes and threads): frames finished per stage replica,
//! the last frame of each, the slowest stage, skipped frames, and (for `--profile`) every
//! frame's busy interval per replica.

use std::time::Instant;

use crate::observe::{Event, StageReport};
use proood_config::{StageInstance, StageName};

/// One busy interval of one stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    /// The stage replica (its position in [`Monitor::instances`]).
    pub instance: usize,
    /// Sequence index.
    pub sequence: u64,
    /// Frame index.
    pub frame: u64,
    /// Start, ns since the epoch.
    pub start_ns: u64,
    /// End.
    pub end_ns: u64,
}

/// Progress of one stage replica.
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
    /// Every stage replica, in stream order.
    pub instances: Vec<StageInstance>,
    /// State per stage replica, in the order of `instances`.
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
    /// A monitor of a run of `total_frames` frames over `sequences` by the stage replicas
    /// `instances` (`ResolvedPipeline::instances`).
    pub fn new(
        total_frames: u64,
        sequences: Vec<String>,
        record_spans: bool,
        instances: Vec<StageInstance>,
    ) -> Monitor {
        Monitor {
            stages: vec![StageState::default(); instances.len()],
            instances,
            failed_frames: Vec::new(),
            spans: Vec::new(),
            record_spans,
            total_frames,
            started: None,
            sequences,
        }
    }

    /// Takes one event of the stage replica at position `instance` of `instances`.
    pub fn on_event(&mut self, instance: usize, event: &Event) {
        let stage = self.instances[instance];
        let s = &mut self.stages[instance];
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
                        instance,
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

    /// Frames a stage finished, over its replicas.
    pub fn frames_of(&self, stage: StageName) -> u64 {
        self.of(stage).map(|(_, s)| s.frames).sum()
    }

    /// The replicas of `stage` with their states.
    pub fn of(&self, stage: StageName) -> impl Iterator<Item = (StageInstance, &StageState)> {
        self.instances
            .iter()
            .zip(&self.stages)
            .filter(move |(i, _)| i.name == stage)
            .map(|(i, s)| (*i, s))
    }

    /// Frames through the whole pipeline (finished or failed at the last stage).
    pub fn frames_done(&self) -> u64 {
        self.frames_of(StageName::Metrics) + self.failed_frames.len() as u64
    }

    /// The stage that limits the stream: the largest mean busy time per frame over its
    /// replicas, divided by their number; that time in ms.
    pub fn slowest(&self) -> Option<(StageName, f64)> {
        StageName::ALL
            .iter()
            .filter_map(|&n| {
                let (mut busy, mut frames, mut replicas) = (0u64, 0u64, 0usize);
                for (_, s) in self.of(n) {
                    busy += s.busy_ns;
                    frames += s.frames;
                    replicas += 1;
                }
                (frames > 0).then(|| (n, busy as f64 / frames as f64 / 1e6 / replicas as f64))
            })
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

    fn frame(frame: u64, ms: u64) -> Event {
        Event::Frame {
            sequence: 0,
            frame,
            start_ns: 0,
            end_ns: ms * 1_000_000,
        }
    }

    #[test]
    fn counts_last_frames_and_the_slowest_stage_over_its_replicas() {
        // Every stage once, the score stage twice.
        let instances: Vec<StageInstance> = StageName::ALL
            .into_iter()
            .flat_map(|name| {
                let replicas = if name == StageName::Score { 2 } else { 1 };
                (0..replicas).map(move |replica| StageInstance {
                    name,
                    replica,
                    replicas,
                })
            })
            .collect();
        let at = |name: StageName, replica: usize| {
            instances
                .iter()
                .position(|i| i.name == name && i.replica == replica)
                .unwrap()
        };
        let mut m = Monitor::new(3, vec!["07".into()], true, instances.clone());
        m.on_event(at(StageName::Lift, 0), &frame(4, 30));
        m.on_event(at(StageName::Lift, 0), &frame(5, 10));
        // 30 ms a frame in each of two replicas: 15 ms of the stream's time a frame.
        m.on_event(at(StageName::Score, 0), &frame(4, 30));
        m.on_event(at(StageName::Score, 1), &frame(5, 30));
        m.on_event(
            at(StageName::Depth, 0),
            &Event::Failed {
                sequence: 0,
                frame: 6,
                reason: "no depth".into(),
            },
        );
        assert_eq!(m.stages[at(StageName::Lift, 0)].last_frame, Some((0, 5)));
        assert_eq!(m.stages[at(StageName::Score, 1)].last_frame, Some((0, 5)));
        assert_eq!(m.frames_of(StageName::Score), 2);
        let (slow, ms) = m.slowest().unwrap();
        assert_eq!(slow, StageName::Lift);
        assert!((ms - 20.0).abs() < 1e-9);
        assert_eq!(m.frames_done(), 1);
        assert_eq!(m.frame_id((0, 6)), "07/000006");
        assert_eq!(m.spans.len(), 4);
        assert_eq!(m.failed_frames[0].2, "stage 'depth': no depth");
    }
}
