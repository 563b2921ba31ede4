//! `proood-config`: the typed configuration of a run, resolved and checked before any process
//! starts, and the contract of what crosses each edge between the stages.
//!
//! - [`file`]: `pipeline.toml` as written (serde, unknown keys rejected, enums typed);
//! - [`overrides`] and [`score_flags`]: command-line flags over the file (one clap group for
//!   the score flags of every command that scores), the cluster shard from the environment;
//! - [`resolve`]: parse -> resolve, one module per section, into [`ResolvedPipeline`]
//!   ([`resolved`]), which every stage receives;
//! - [`edges`]: the edge contract (tensors, shapes, who makes and who carries them), from which
//!   the edges' sizes, the stages' pass-through and the docs' edge table derive;
//! - [`limits`]: queue depth, message size and shared memory of a run against `/dev/shm`;
//! - [`fingerprint`]: what must be equal for `--resume`;
//! - [`shipped`]: the shipped checkpoint and default `pipeline.toml`, built into the binary;
//! - [`device`]: libtorch devices by name.

#![deny(missing_docs)]

pub mod device;
pub mod edges;
pub mod error;
pub mod file;
pub mod fingerprint;
pub mod limits;
pub mod overrides;
pub mod resolve;
pub mod resolved;
pub mod score_flags;
pub mod shard_plan;
pub mod shipped;

pub use error::ConfigError;
pub use overrides::Overrides;
pub use resolved::{
    DepthSettings, DepthSource, McapOutput, OnFrameError, OutputSettings, ResolvedPipeline,
    SequencePlan, Shard, StageInstance, StageName, StageSettings, Transport,
};
pub use score_flags::ScoreFlags;
