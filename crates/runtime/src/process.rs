//! Stages as functions of a frame. A stage crate implements one of three small traits and the
//! runtime does the rest (plan, loan, write, send; end of stream; failed frames):
//!
//! - [`Source`]: no input; [`Source::next`] gives the next frame's tensors, or `None` at the
//!   end of the stream;
//! - [`Process`]: [`Process::process`] turns one input frame into the tensors to send;
//! - [`Sink`]: [`Sink::consume`] takes one input frame and sends nothing.
//!
//! [`ProcessStage`], [`SourceStage`] and [`SinkStage`] adapt them to the runtime's [`Stage`].
//! The edge contract decides two things the stage does not write itself: the tensors the
//! adapter carries on unchanged from the input to the output ([`Contract::carried`]: the side
//! channels such as ground truth), and the tensors the output may hold at all
//! ([`Contract::allowed`]): a stage that sends a tensor its output edge does not declare fails
//! at once, naming it, instead of sizing shared memory wrongly.

use crate::message::{FrameMeta, MessageView, MessageWriter};
use crate::stage::{OutputPlan, Plan, Stage, StageError};
use crate::tensors::{Outgoing, strides_name};

/// A source stage (the first of a pipeline).
pub trait Source {
    /// Name, for profiles and errors.
    fn name(&self) -> &str;
    /// The next frame's ids and tensors; `None` at the end of the stream.
    fn next(&mut self) -> Result<Option<(FrameMeta, Outgoing<'static>)>, StageError>;
    /// The (sequence, frame) the last [`Source::next`] call was about, for its error.
    fn position(&self) -> Option<(u64, u64)>;
}

/// A stage between two edges.
pub trait Process {
    /// Name, for profiles and errors.
    fn name(&self) -> &str;
    /// The tensors to send for one input frame (never an end-of-stream or failed frame: the
    /// runtime forwards those). Tensors the contract carries are added by the runtime.
    /// Tensors wrapped in place over the input ([`crate::tensors::wrap`]) may be sent or
    /// computed from: the runtime writes the output before it releases the input.
    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError>;
    /// Called once at the end of the stream.
    fn finish(&mut self) -> Result<(), StageError> {
        Ok(())
    }
}

/// The last stage of a pipeline.
pub trait Sink {
    /// Name, for profiles and errors.
    fn name(&self) -> &str;
    /// Takes one input frame.
    fn consume(&mut self, input: &MessageView<'_>) -> Result<(), StageError>;
    /// Called for every frame that failed upstream.
    fn upstream_failed(&mut self, _sequence: u64, _frame: u64, _reason: &str) {}
    /// Called once at the end of the stream.
    fn finish(&mut self) -> Result<(), StageError> {
        Ok(())
    }
}

/// What the edge contract says of a stage's output edge.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Contract {
    /// Name of the output edge, for errors.
    pub edge: String,
    /// Tensors passed on unchanged from the input when the input holds them.
    pub carried: Vec<String>,
    /// Every tensor the output may hold (carried ones included); their `.strides`
    /// companions are allowed too.
    pub allowed: Vec<String>,
}

impl Contract {
    /// Checks that `out` holds only tensors the contract allows.
    fn check(&self, stage: &str, out: &Outgoing<'_>) -> Result<(), StageError> {
        for name in out.made() {
            let base = name.strip_suffix(".strides").unwrap_or(name);
            if !self
                .allowed
                .iter()
                .any(|a| a == base || strides_name(a) == name)
            {
                return Err(StageError::Fatal(format!(
                    "stage '{stage}' sends `{name}`, which the contract of edge {} does not declare (it declares {}); add it to the edge contract",
                    self.edge,
                    self.allowed.join(", ")
                )));
            }
        }
        Ok(())
    }
}

/// A [`Process`] as a [`Stage`].
pub struct ProcessStage<P> {
    inner: P,
    contract: Contract,
    pending: Option<Outgoing<'static>>,
}

impl<P: Process> ProcessStage<P> {
    /// `inner` under its output edge's contract.
    pub fn new(inner: P, contract: Contract) -> ProcessStage<P> {
        ProcessStage {
            inner,
            contract,
            pending: None,
        }
    }
}

impl<P: Process> Stage for ProcessStage<P> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| {
            StageError::Fatal(format!("stage '{}' needs an input edge", self.inner.name()))
        })?;
        let mut out = self.inner.process(input)?;
        for name in &self.contract.carried {
            out = out.pass(input, name);
        }
        self.contract.check(self.inner.name(), &out)?;
        let layout = out.layout()?;
        self.pending = Some(out);
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(input.sequence(), input.frame()),
            layout,
        }))
    }

    fn write(
        &mut self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        let pending = self
            .pending
            .take()
            .ok_or_else(|| StageError::Fatal("write without a planned frame".into()))?;
        pending.write(input, out)
    }

    fn finish(&mut self) -> Result<(), StageError> {
        self.pending = None;
        self.inner.finish()
    }
}

/// A [`Source`] as a [`Stage`].
pub struct SourceStage<S> {
    inner: S,
    contract: Contract,
    pending: Option<Outgoing<'static>>,
}

impl<S: Source> SourceStage<S> {
    /// `inner` under its output edge's contract.
    pub fn new(inner: S, contract: Contract) -> SourceStage<S> {
        SourceStage {
            inner,
            contract,
            pending: None,
        }
    }
}

impl<S: Source> Stage for SourceStage<S> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn plan(&mut self, _input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let Some((meta, out)) = self.inner.next()? else {
            return Ok(Plan::EndOfStream);
        };
        self.contract.check(self.inner.name(), &out)?;
        let layout = out.layout()?;
        self.pending = Some(out);
        Ok(Plan::Send(OutputPlan { meta, layout }))
    }

    fn write(
        &mut self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        let pending = self
            .pending
            .take()
            .ok_or_else(|| StageError::Fatal("write without a planned frame".into()))?;
        pending.write(input, out)
    }

    fn failed_frame(&self) -> Option<(u64, u64)> {
        self.inner.position()
    }
}

/// A [`Sink`] as a [`Stage`].
pub struct SinkStage<S> {
    inner: S,
}

impl<S: Sink> SinkStage<S> {
    /// `inner` as a stage.
    pub fn new(inner: S) -> SinkStage<S> {
        SinkStage { inner }
    }

    /// The sink itself.
    pub fn inner_mut(&mut self) -> &mut S {
        &mut self.inner
    }
}

impl<S: Sink> Stage for SinkStage<S> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| {
            StageError::Fatal(format!("stage '{}' needs an input edge", self.inner.name()))
        })?;
        self.inner.consume(input)?;
        Ok(Plan::Done)
    }

    fn write(
        &mut self,
        _input: Option<&MessageView<'_>>,
        _out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        Err(StageError::Fatal(format!(
            "stage '{}' sends nothing",
            self.inner.name()
        )))
    }

    fn upstream_failed(&mut self, sequence: u64, frame: u64, reason: &str) {
        self.inner.upstream_failed(sequence, frame, reason);
    }

    fn finish(&mut self) -> Result<(), StageError> {
        self.inner.finish()
    }
}
