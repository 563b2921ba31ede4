//! `proood-bench`: the measurements behind `proood bench`. Every figure is a
//! ratio against a baseline measured in the same run, with min / median / max over
//! repetitions, written to `bench.json` (schema [`report::SCHEMA`]) and `bench.md`.
//!
//! | section | what | baseline |
//! |---|---|---|
//! | [`transport`] | 1 / 16 / 128 MiB through iceoryx2 between two processes: GB/s, latency | in-process memcpy |
//! | [`pipeline`] `pipeline` | `proood run` fps (tiny model, synthetic frames) | its slowest stage (profile.json busy time); `proood infer --threads 1` |
//! | [`pipeline`] `transports` | `proood run --transport shm` fps | `--transport inproc` |
//! | [`pipeline`] `memory` | peak RSS of every stage for 10 N frames of small grids | the same for N frames |
//! | [`metrics`] | RunAccumulator frames/s; whole-run AuROC + 3 AuPRC_r time | [`naive`]: global sort + running count (values asserted equal) |
//! | [`model`] | ms per frame of lift / refine / backbone / score, GFLOP/s (analytic FLOPs) | libtorch conv3d GFLOP/s of this CPU |
//! | [`passthrough`] | S stage processes moving M MiB frames: fps, GB/s, time to first frame | the same touches in one thread |
//!
//! The stage processes of `transport` and `passthrough` are `proood bench-child` ([`child`]).
//! Sections that start processes need the `proood` executable ([`Ctx::exe`]).

#![deny(missing_docs)]

pub mod chain;
pub mod child;
pub mod data;
pub mod error;
pub mod metrics;
pub mod model;
pub mod naive;
pub mod passthrough;
pub mod pipeline;
pub mod report;
pub mod stats;
pub mod sys;
pub mod transport;

use std::path::PathBuf;
use std::time::Instant;

pub use error::{BenchError, Result};
pub use report::{BenchReport, Machine, SCHEMA, Section};
pub use stats::{Better, Figure, Summary};

/// The sections of `proood bench all`, in order.
pub const ALL: [&str; 7] = [
    "transport",
    "passthrough",
    "metrics",
    "model",
    "pipeline",
    "transports",
    "memory",
];

/// What every section needs.
#[derive(Clone, Debug)]
pub struct Ctx {
    /// The `proood` executable (stage processes, `proood run`, `proood synth`, ...).
    pub exe: PathBuf,
    /// Scratch folder (datasets, runs); removed by the caller.
    pub work: PathBuf,
    /// Small sizes and one or two repetitions: checks the machinery, not figures.
    pub quick: bool,
    /// Also the slow cases (the `sgn-dense` model: about 40 s a frame on a 2-core CPU).
    pub full: bool,
    /// The full-size `tiny` checkpoint (256 x 256 x 32).
    pub model: PathBuf,
    /// Settings of the pass-through section.
    pub passthrough: passthrough::PassthroughSpec,
}

/// Runs the named sections (`all` expands to [`ALL`]) and returns the report.
pub fn run(ctx: &Ctx, sections: &[String], progress: &mut dyn FnMut(&str)) -> Result<BenchReport> {
    let mut names: Vec<&str> = Vec::new();
    for s in sections {
        match s.as_str() {
            "all" => names.extend(ALL),
            n if ALL.contains(&n) => names.push(ALL[ALL.iter().position(|a| *a == n).unwrap_or(0)]),
            other => {
                return Err(BenchError::Option {
                    option: "SECTION".into(),
                    problem: format!("{other:?} is not one of all, {}", ALL.join(", ")),
                });
            }
        }
    }
    names.dedup();
    std::fs::create_dir_all(&ctx.work).map_err(error::io(&ctx.work))?;
    let mut report = BenchReport {
        schema: SCHEMA.to_owned(),
        version: env!("CARGO_PKG_VERSION").to_owned(),
        started_unix_s: sys::unix_s(),
        quick: ctx.quick,
        machine: Machine::detect(),
        load_before: sys::load_average(),
        load_after: [0.0; 3],
        sections: Vec::new(),
    };
    let mut pipeline_runs = None;
    for name in names {
        progress(name);
        let l0 = sys::load_average()[0];
        let t0 = Instant::now();
        let mut sec = match name {
            "transport" => transport::run(ctx)?,
            "passthrough" => passthrough::run(ctx, &ctx.passthrough)?,
            "metrics" => metrics::run(ctx)?,
            "model" => model::run(ctx)?,
            "pipeline" | "transports" => {
                if pipeline_runs.is_none() {
                    pipeline_runs = Some(pipeline::measure(ctx)?);
                }
                let runs = pipeline_runs
                    .as_ref()
                    .ok_or_else(|| error::measurement("pipeline", "no runs"))?;
                if name == "pipeline" {
                    pipeline::pipeline_section(runs)
                } else {
                    pipeline::transports_section(runs)
                }
            }
            "memory" => pipeline::memory(ctx)?,
            _ => continue,
        };
        sec.elapsed_s = t0.elapsed().as_secs_f64();
        sec.load = [l0, sys::load_average()[0]];
        report.sections.push(sec);
    }
    report.load_after = sys::load_average();
    Ok(report)
}
