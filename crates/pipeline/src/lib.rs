//! `proood-pipeline`: the streaming pipeline of proood (decode -> depth -> lift -> refine ->
//! backbone -> score -> metrics) around the stages in `stages/<name>`.
//!
//! - configuration: [`file`] (`pipeline.toml` as written, unknown keys rejected), [`overrides`]
//!   (command-line flags, the cluster shard), [`resolve`] (parse -> resolve, every check
//!   before a process starts) into [`ResolvedPipeline`] ([`resolved`]), [`limits`] (queue
//!   depth, frame size and shared memory per run, against `/dev/shm`);
//! - data between stages: [`schema`] (what crosses each edge, its largest size) and
//!   [`tensors`] (libtorch tensors in place over message bytes, and written straight into
//!   loans);
//! - running: [`observe`] (what a stage reports), [`child`] (a stage process), [`supervise`]
//!   (stage processes over shared memory, supervision), [`support`] (stage set-up helpers), [`inproc`] (stage threads over
//!   channels), [`orchestrate`] (the run), [`monitor`] (progress), [`profile`] (profile.json,
//!   trace, timeline), [`resume`] (complete frames, configuration fingerprint), [`signals`].

#![deny(missing_docs)]

pub mod child;
pub mod error;
pub mod file;
pub mod inproc;
pub mod limits;
pub mod monitor;
pub mod observe;
pub mod orchestrate;
pub mod overrides;
pub mod profile;
pub mod resolve;
pub mod resolved;
pub mod resume;
pub mod schema;
pub mod signals;
pub mod supervise;
pub mod support;
pub mod tensors;

pub use error::PipelineError;
pub use overrides::Overrides;
pub use resolved::{McapOutput, OnFrameError, ResolvedPipeline, StageName, Transport};
