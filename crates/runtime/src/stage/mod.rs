//! The stage abstraction: a [`Stage`] is a value that turns one input message per frame (none
//! for a source) into one output message per frame, in two steps so the output can be
//! written straight into transport memory:
//!
//! 1. [`Stage::plan`] looks at the input and says what it will send: the frame ids and the
//!    [`MessageLayout`] (tensor names, dtypes, shapes), from which the message size follows.
//!    A stage may do its heavy work here (keeping the result) or in step 2.
//! 2. The runner loans exactly that many bytes from the output edge (this is where
//!    backpressure waits), writes the header, and calls [`Stage::write`] with a
//!    [`MessageWriter`] over the loaned bytes; the stage fills each tensor in place.
//!
//! [`run_stage`] is the loop around it; a stage never sees which transport it runs on, and
//! tests can drive it over the in-process transport without processes.

mod cpu;
mod profile;
mod run;

pub use profile::{LatencyHistogram, LatencySummary, StageProfile};
pub use run::{
    Flow, FrameErrorPolicy, RunError, RunOptions, StageRunner, run_stage, run_stage_with,
};

use crate::message::{
    FrameMeta, LayoutError, MessageLayout, MessageView, MessageWriter, MissingTensor,
};

/// What a stage sends for one frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OutputPlan {
    /// Frame ids and flags of the output message.
    pub meta: FrameMeta,
    /// Its tensors.
    pub layout: MessageLayout,
}

/// A stage's answer to [`Stage::plan`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Plan {
    /// Send this message (then [`Stage::write`] fills it).
    Send(OutputPlan),
    /// A sink consumed the frame; nothing is sent (only valid without an output edge).
    Done,
    /// A source has no more frames (only valid without an input edge).
    EndOfStream,
}

/// Why a stage could not process a frame.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StageError {
    /// This frame cannot be processed; with [`FrameErrorPolicy::Skip`] a FRAME_FAILED message
    /// with this reason goes downstream and the stream continues.
    #[error("frame failed: {0}")]
    Frame(String),
    /// The stage cannot continue at all.
    #[error("{0}")]
    Fatal(String),
}

impl From<MissingTensor> for StageError {
    fn from(e: MissingTensor) -> StageError {
        StageError::Frame(e.to_string())
    }
}

impl From<LayoutError> for StageError {
    fn from(e: LayoutError) -> StageError {
        StageError::Frame(e.to_string())
    }
}

/// One pipeline stage.
pub trait Stage {
    /// Name, for profiles and errors.
    fn name(&self) -> &str;

    /// Plans the output for the next frame. `input` is the validated input message (never
    /// an end-of-stream or failed frame: the runner forwards those itself), or `None` for a
    /// source stage, which returns [`Plan::EndOfStream`] when it has no more frames.
    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError>;

    /// Writes every tensor of the planned message (same `input` as the `plan` call before).
    /// The header is already written; every byte of every tensor must be written.
    fn write(
        &mut self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError>;

    /// Called once at the end of the stream, before end-of-stream is forwarded.
    fn finish(&mut self) -> Result<(), StageError> {
        Ok(())
    }

    /// Called for every FRAME_FAILED message that arrives from upstream, before the runner
    /// forwards it (a sink records skipped frames here; the runner never passes such
    /// messages to [`Stage::plan`]). Default: nothing.
    fn upstream_failed(&mut self, _sequence: u64, _frame: u64, _reason: &str) {}

    /// The (sequence, frame) a failed [`Stage::plan`] call was for, when the stage knows it
    /// better than the runner. The runner otherwise uses the input's frame; a source has no
    /// input, so without this its failure would carry the previous frame's id. Default:
    /// `None`.
    fn failed_frame(&self) -> Option<(u64, u64)> {
        None
    }
}
