//! [`run_stage`]: the loop that feeds one stage from its input edge and sends its output.
//!
//! Per input message: receive (time counted as waiting for input) -> validate ->
//! end-of-stream: `finish`, forward it, wait until the consumer released everything, stop;
//! failed frame: forward the failure, continue; otherwise `plan` -> loan (time counted as
//! waiting for output space) -> write header -> `write` -> send -> release the input.
//! A source stage (no input edge) is asked to `plan` until it says end of stream.

use std::time::{Duration, Instant};

use super::profile::{LatencyHistogram, StageProfile};
use super::{OutputPlan, Plan, Stage, StageError};
use crate::message::{FrameMeta, MessageLayout, MessageView, ParseError};
use crate::transport::{Publisher, ReceivedMessage, Subscriber, TransportError};

/// What to do when a stage fails on one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameErrorPolicy {
    /// Send a FRAME_FAILED message downstream and go on with the next frame.
    #[default]
    Skip,
    /// Stop the stage with an error.
    Abort,
}

/// Options of [`run_stage_with`].
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Per-frame failure handling.
    pub on_frame_error: FrameErrorPolicy,
}

/// Why a stage loop stopped before the end of the stream.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// The input or output edge failed.
    #[error("stage '{stage}': {source} (last frame {last_frame:?})")]
    Transport {
        /// Stage.
        stage: String,
        /// Last (sequence, frame) handled.
        last_frame: Option<(u64, u64)>,
        /// Cause.
        source: Box<TransportError>,
    },
    /// The input message is not a valid frame message.
    #[error("stage '{stage}': invalid input message after frame {last_frame:?}: {source}")]
    BadInput {
        /// Stage.
        stage: String,
        /// Last (sequence, frame) handled.
        last_frame: Option<(u64, u64)>,
        /// Cause.
        source: ParseError,
    },
    /// The stage failed (fatally, or on a frame with [`FrameErrorPolicy::Abort`]).
    #[error("stage '{stage}' failed on frame {frame:?}: {source}")]
    Stage {
        /// Stage.
        stage: String,
        /// The frame (sequence, frame), if known.
        frame: Option<(u64, u64)>,
        /// Cause.
        source: StageError,
    },
    /// The input edge ended without an end-of-stream message (upstream stopped early).
    #[error(
        "stage '{stage}': the input edge '{edge}' closed without END_OF_STREAM after frame {last_frame:?}; the upstream stage stopped early"
    )]
    UnexpectedEnd {
        /// Stage.
        stage: String,
        /// Input edge.
        edge: String,
        /// Last (sequence, frame) handled.
        last_frame: Option<(u64, u64)>,
    },
    /// The stage answered in a way its edges do not allow.
    #[error("stage '{stage}': {problem}")]
    Protocol {
        /// Stage.
        stage: String,
        /// What happened.
        problem: String,
    },
}

/// Runs `stage` with default options (failed frames are skipped). See [`run_stage_with`].
pub fn run_stage(
    stage: &mut dyn Stage,
    input: Option<Box<dyn Subscriber + '_>>,
    output: Option<Box<dyn Publisher + '_>>,
) -> Result<StageProfile, RunError> {
    run_stage_with(stage, input, output, &RunOptions::default())
}

/// Runs `stage` until the end of the stream: `input` is `None` for a source, `output` is
/// `None` for a sink. Returns the stage's profile. The output edge is finished (every message
/// released by the consumer) before this returns `Ok`.
pub fn run_stage_with(
    stage: &mut dyn Stage,
    mut input: Option<Box<dyn Subscriber + '_>>,
    mut output: Option<Box<dyn Publisher + '_>>,
    options: &RunOptions,
) -> Result<StageProfile, RunError> {
    let mut r = StageRunner::new(stage.name(), options);
    let result = (|| {
        r.connect(input.as_deref_mut(), output.as_deref_mut())?;
        loop {
            let received = match input.as_deref_mut() {
                Some(inp) => Some(r.receive(inp)?),
                None => None,
            };
            if r.step(stage, received, output.as_deref_mut())? == Flow::Ended {
                if let Some(out) = output.as_deref_mut() {
                    r.finish_output(out)?;
                }
                return Ok(());
            }
        }
    })();
    let profile = r.into_profile();
    result.map(|()| profile)
}

/// After one [`StageRunner::step`]: more to come, or the stream ended (end-of-stream sent).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// The next message.
    Continue,
    /// The stage finished and forwarded end-of-stream; finish the output edge.
    Ended,
}

/// The stage loop one message at a time: [`run_stage_with`] drives it over a transport, and
/// an executor that runs every stage in line in one thread drives each stage's runner itself.
pub struct StageRunner {
    name: String,
    profile: StageProfile,
    latency: LatencyHistogram,
    busy: Duration,
    wait_input: Duration,
    wait_output: Duration,
    last: Option<(u64, u64)>,
    options: RunOptions,
    started: Instant,
    cpu_started: Option<Duration>,
}

impl StageRunner {
    /// A runner for the stage called `name`.
    pub fn new(name: &str, options: &RunOptions) -> StageRunner {
        StageRunner {
            name: name.to_owned(),
            profile: StageProfile {
                stage: name.to_owned(),
                ..StageProfile::default()
            },
            latency: LatencyHistogram::default(),
            busy: Duration::ZERO,
            wait_input: Duration::ZERO,
            wait_output: Duration::ZERO,
            last: None,
            options: options.clone(),
            started: Instant::now(),
            cpu_started: super::cpu::process_cpu_time(),
        }
    }

    /// Completes both edges' handshakes.
    pub fn connect(
        &mut self,
        input: Option<&mut (dyn Subscriber + '_)>,
        output: Option<&mut (dyn Publisher + '_)>,
    ) -> Result<(), RunError> {
        if let Some(out) = output {
            out.connect().map_err(|e| self.transport(e))?;
        }
        if let Some(inp) = input {
            inp.connect().map_err(|e| self.transport(e))?;
        }
        Ok(())
    }

    /// Receives the next input message (the time counts as waiting for input).
    pub fn receive(
        &mut self,
        input: &mut (dyn Subscriber + '_),
    ) -> Result<ReceivedMessage, RunError> {
        let t = Instant::now();
        let m = input.recv().map_err(|e| self.transport(e))?;
        self.wait_input += t.elapsed();
        m.ok_or_else(|| RunError::UnexpectedEnd {
            stage: self.name.clone(),
            edge: input.edge().to_owned(),
            last_frame: self.last,
        })
    }

    /// Waits until the consumer has released every message sent.
    pub fn finish_output(&mut self, out: &mut (dyn Publisher + '_)) -> Result<(), RunError> {
        let t = Instant::now();
        out.finish().map_err(|e| self.transport(e))?;
        self.wait_output += t.elapsed();
        Ok(())
    }

    /// The stage's profile.
    pub fn into_profile(mut self) -> StageProfile {
        self.profile.wall_s = self.started.elapsed().as_secs_f64();
        self.profile.process_cpu_s = self
            .cpu_started
            .zip(super::cpu::process_cpu_time())
            .map(|(a, b)| b.saturating_sub(a).as_secs_f64());
        self.profile.busy_s = self.busy.as_secs_f64();
        self.profile.wait_input_s = self.wait_input.as_secs_f64();
        self.profile.wait_output_s = self.wait_output.as_secs_f64();
        self.profile.latency = self.latency.summary();
        self.profile
    }

    fn transport(&self, source: TransportError) -> RunError {
        RunError::Transport {
            stage: self.name.clone(),
            last_frame: self.last,
            source: Box::new(source),
        }
    }

    fn protocol(&self, problem: String) -> RunError {
        RunError::Protocol {
            stage: self.name.clone(),
            problem,
        }
    }

    /// Handles one input message (`None` for a source: asks it for its next frame): validate
    /// -> end-of-stream: `finish`, forward it ([`Flow::Ended`]); failed frame: forward the
    /// failure; otherwise `plan` -> loan (time counted as waiting for output space) -> write
    /// header -> `write` -> send, then release the input.
    pub fn step(
        &mut self,
        stage: &mut dyn Stage,
        received: Option<ReceivedMessage>,
        mut output: Option<&mut (dyn Publisher + '_)>,
    ) -> Result<Flow, RunError> {
        let is_source = received.is_none();
        let frame_start = Instant::now();
        let view = match &received {
            Some(m) => Some(MessageView::parse(m).map_err(|source| RunError::BadInput {
                stage: self.name.clone(),
                last_frame: self.last,
                source,
            })?),
            None => None,
        };
        if let Some(v) = &view {
            self.profile.messages_in += 1;
            self.profile.bytes_in += v.as_bytes().len() as u64;
            if v.is_end_of_stream() {
                let eos = FrameMeta::end_of_stream(v.sequence(), v.frame());
                self.end(stage, output, eos)?;
                return Ok(Flow::Ended);
            }
            self.last = Some((v.sequence(), v.frame()));
            if v.is_failed() {
                self.profile.frames_failed_upstream += 1;
                stage.upstream_failed(v.sequence(), v.frame(), v.failure_reason().unwrap_or(""));
                let meta =
                    FrameMeta::failed(v.sequence(), v.frame(), v.failure_reason().unwrap_or(""));
                if let Some(out) = output {
                    self.send_control(out, &meta)?;
                }
                return Ok(Flow::Continue);
            }
        }

        let t = Instant::now();
        let planned = stage.plan(view.as_ref());
        self.busy += t.elapsed();
        let plan = match planned {
            Ok(Plan::Send(plan)) => plan,
            Ok(Plan::Done) => {
                if output.is_some() {
                    return Err(self.protocol(format!(
                        "plan() returned Done for frame {:?}, but the stage has an output edge and must send one message per frame",
                        self.last
                    )));
                }
                self.profile.frames += 1;
                self.latency.record(frame_start.elapsed());
                return Ok(Flow::Continue);
            }
            Ok(Plan::EndOfStream) => {
                if !is_source {
                    return Err(self.protocol("plan() returned EndOfStream, but only a source stage (no input edge) may end the stream".into()));
                }
                let (s, f) = self.last.unwrap_or((0, 0));
                self.end(stage, output, FrameMeta::end_of_stream(s, f))?;
                return Ok(Flow::Ended);
            }
            Err(e) => {
                let frame = if is_source {
                    stage.failed_frame().or(self.last)
                } else {
                    self.last
                };
                self.frame_failed(output, e, frame)?;
                return Ok(Flow::Continue);
            }
        };
        if is_source {
            self.last = Some((plan.meta.sequence, plan.meta.frame));
        }
        let Some(out) = output.as_deref_mut() else {
            return Err(self.protocol(format!(
                "plan() returned a message to send for frame {:?}, but the stage has no output edge (a sink returns Done)",
                self.last
            )));
        };
        match self.send_frame(stage, view.as_ref(), out, &plan)? {
            Ok(()) => {
                self.profile.frames += 1;
                self.latency.record(frame_start.elapsed());
            }
            Err(e) => {
                let frame = Some((plan.meta.sequence, plan.meta.frame));
                self.frame_failed(Some(out), e, frame)?;
            }
        }
        // The input is released here, after the output that may have read it in place.
        drop(view);
        drop(received);
        Ok(Flow::Continue)
    }

    /// Loans, writes and sends one planned frame. The outer error stops the loop; the inner
    /// one is the stage's own failure on this frame.
    fn send_frame(
        &mut self,
        stage: &mut dyn Stage,
        input: Option<&MessageView<'_>>,
        out: &mut (dyn Publisher + '_),
        plan: &OutputPlan,
    ) -> Result<Result<(), StageError>, RunError> {
        let len = plan.layout.total_len();
        let t = Instant::now();
        let mut loan = out.loan(len).map_err(|e| self.transport(e))?;
        self.wait_output += t.elapsed();
        let t = Instant::now();
        let written = match plan.layout.write(&plan.meta, &mut loan[..]) {
            Ok(mut writer) => stage.write(input, &mut writer),
            Err(e) => Err(StageError::from(e)),
        };
        self.busy += t.elapsed();
        if let Err(e) = written {
            // Dropping the loan gives memory and credit back.
            return Ok(Err(e));
        }
        out.send(loan).map_err(|e| self.transport(e))?;
        self.profile.messages_out += 1;
        self.profile.bytes_out += len as u64;
        Ok(Ok(()))
    }

    fn frame_failed(
        &mut self,
        output: Option<&mut (dyn Publisher + '_)>,
        error: StageError,
        frame: Option<(u64, u64)>,
    ) -> Result<(), RunError> {
        let fatal = matches!(error, StageError::Fatal(_))
            || self.options.on_frame_error == FrameErrorPolicy::Abort;
        if fatal {
            return Err(RunError::Stage {
                stage: self.name.clone(),
                frame,
                source: error,
            });
        }
        self.profile.frames_failed += 1;
        let (s, f) = frame.unwrap_or((0, 0));
        let reason = format!("stage '{}': {error}", self.name);
        if let Some(out) = output {
            self.send_control(out, &FrameMeta::failed(s, f, &reason))?;
        }
        Ok(())
    }

    fn send_control(
        &mut self,
        out: &mut (dyn Publisher + '_),
        meta: &FrameMeta,
    ) -> Result<(), RunError> {
        let layout = MessageLayout::control();
        let t = Instant::now();
        let mut loan = out
            .loan(layout.total_len())
            .map_err(|e| self.transport(e))?;
        self.wait_output += t.elapsed();
        layout
            .write(meta, &mut loan[..])
            .map_err(|e| self.protocol(format!("writing a control message failed: {e}")))?;
        out.send(loan).map_err(|e| self.transport(e))?;
        self.profile.messages_out += 1;
        self.profile.bytes_out += layout.total_len() as u64;
        Ok(())
    }

    fn end(
        &mut self,
        stage: &mut dyn Stage,
        output: Option<&mut (dyn Publisher + '_)>,
        eos: FrameMeta,
    ) -> Result<(), RunError> {
        let t = Instant::now();
        let finished = stage.finish();
        self.busy += t.elapsed();
        finished.map_err(|source| RunError::Stage {
            stage: self.name.clone(),
            frame: None,
            source,
        })?;
        if let Some(out) = output {
            self.send_control(out, &eos)?;
        }
        Ok(())
    }
}
