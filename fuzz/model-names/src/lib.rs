//! The score names and the precision of `proood-model`, included by path (see Cargo.toml).
#![allow(missing_docs)]

#[path = "../../../crates/model/src/score/names.rs"]
mod names;

pub use names::*;

#[path = "../../../crates/model/src/precision.rs"]
mod precision;

pub use precision::Precision;
