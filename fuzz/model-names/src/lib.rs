//! The score names of `proood-model`, included by path (see Cargo.toml).
#![allow(missing_docs)]

#[path = "../../../crates/model/src/score/names.rs"]
mod names;

pub use names::*;
