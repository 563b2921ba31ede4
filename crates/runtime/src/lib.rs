//! Transport layer of the proood streaming pipeline (decode -> depth -> lift -> refine ->
//! backbone -> score -> metrics): how one stage's output frame reaches the next stage.
//! It knows nothing about the model; libtorch appears only as the tensors stages send.
//!
//! - [`message`]: the frame message layout: a `#[repr(C)]` header with a tensor table,
//!   followed by 64-byte-aligned tensor bytes; written in place, validated without panics,
//!   read in place.
//! - [`transport`]: [`Publisher`] / [`Subscriber`] traits with credit-based backpressure and
//!   event-driven waits, implemented over iceoryx2 shared memory between processes
//!   ([`transport::shm`]) and over crossbeam channels between threads
//!   ([`transport::inproc`]); same bytes, same semantics.
//! - [`stage`]: the [`Stage`] trait (plan the output, then write it into the loaned buffer)
//!   and [`run_stage`], the loop that feeds a stage from its input edge to its output edge,
//!   forwards end-of-stream and failed frames and measures a [`StageProfile`].
//! - [`process`]: stages as functions of a frame ([`Source`], [`Process`], [`Sink`]) and their
//!   adapters to [`Stage`], under the output edge's contract (carried and allowed tensors);
//! - [`tensors`]: libtorch tensors in place over message bytes ([`tensors::wrap`]) and what a
//!   stage sends for a frame ([`Outgoing`]);
//! - [`clock`]: the run's start time, shared by the stage processes;
//! - [`testkit`]: synthetic source / forwarder / verifying sink stages used by the tests and
//!   by the `proood-runtime-testpeer` helper binary.

#![deny(missing_docs)]

pub mod aligned;
pub mod clock;
pub mod message;
pub mod process;
pub mod stage;
pub mod tensors;
pub mod testkit;
pub mod transport;

pub use aligned::{AlignedBuf, AllocError};
pub use process::{Contract, Process, ProcessStage, Sink, SinkStage, Source, SourceStage};
pub use stage::{OutputPlan, Plan, Stage, StageError, StageProfile, run_stage};
pub use tensors::{InPlace, Outgoing, wrap};
pub use transport::{
    CancelFlag, EdgeConfig, LoanedMessage, Publisher, ReceivedMessage, Subscriber, TransportError,
    WaitPolicy,
};
