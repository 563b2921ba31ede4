//! `proood-pipeline`: the orchestrator of `proood run` and `proood infer`. It takes a
//! [`ResolvedPipeline`](proood_config::ResolvedPipeline) and runs its seven stages (built by a
//! factory the binary gives, from `stages/<name>`) on one of three executors:
//!
//! - [`supervise`] and [`child`]: one OS process per stage over iceoryx2 shared memory
//!   (`transport = "shm"`), with readiness, supervision and cleanup;
//! - [`inproc`]: one thread per stage over crossbeam channels (`"inproc"`);
//! - [`sequential`]: the stages called in line, one frame at a time, in one thread
//!   (`"sequential"`, `proood infer`).
//!
//! Around them: [`orchestrate`] (the run: output folder, fingerprint, the executor, the
//! profile), [`observe`] (what a stage reports), [`monitor`] (progress), [`profile`]
//! (`profile.json`, trace, timeline), [`progress`] (the progress file) and [`status`]
//! (`proood status`), [`slurm`] (batch scripts), [`signals`]. No stage depends on this crate.

#![deny(missing_docs)]

pub mod child;
pub mod error;
pub mod inproc;
pub mod monitor;
pub mod observe;
pub mod orchestrate;
pub mod profile;
pub mod progress;
pub mod sequential;
pub mod signals;
pub mod slurm;
pub mod status;
pub mod supervise;

pub use error::PipelineError;
