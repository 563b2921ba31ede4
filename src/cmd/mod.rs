//! The subcommands of `proood`, one module each.

mod ablate;
mod bench;
mod calibrate;
mod candidates;
mod datasets;
mod demo;
mod depth;
mod eval;
mod infer;
mod mcap;
mod merge;
mod model;
mod preview;
pub mod run;
mod score;
mod slurm;
mod stage;
mod status;
mod synth;
mod train;

use clap::{Parser, Subcommand};

/// Stream KITTI-format driving sequences through a ProOOD model: semantic occupancy,
/// voxel OOD scores and the benchmark metrics of the run.
#[derive(Debug, Parser)]
#[command(name = "proood", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generate the synthetic VAA-KITTI-style benchmark (SemanticKITTI layout, planted anomalies).
    Synth(synth::SynthArgs),
    /// Depth maps from the stereo pair (image_2 + image_3), written as depth/sequences/<seq>/<frame>.npy for later runs.
    Depth(depth::DepthArgs),
    /// Compute SSC and OOD metrics of predictions against ground truth, or merge shard accumulators.
    Eval(eval::EvalArgs),
    /// Train a ProOOD model (AdamW, cosine schedule, prototype warm-up, checkpoints).
    Train(train::TrainArgs),
    /// The paper's ablation tables (components, scores): trains and evaluates each row.
    Ablate(ablate::AblateArgs),
    /// Single-process reference inference: predictions, OOD maps and the run report.
    Infer(infer::InferArgs),
    /// One OOD score of saved logits / features / prototypes (.npy in, .npy out).
    Score(score::ScoreArgs),
    /// Model facts: parameters and FLOPs per part.
    Model(model::ModelArgs),
    /// List the built-in dataset descriptors, or show one.
    Datasets(datasets::DatasetsArgs),
    /// Run the demo: synthesise a small OOD sequence and evaluate it end to end.
    Demo(demo::DemoArgs),
    /// MCAP: pack a KITTI-layout sequence into one .mcap, or summarise an MCAP file.
    Mcap(mcap::McapArgs),
    /// The streaming pipeline: seven stage processes over shared memory (pipeline.toml).
    Run(run::RunArgs),
    /// The report of a sharded run: checks that every shard is there once, of one configuration, and complete, then merges them.
    Merge(merge::MergeArgs),
    /// Where a run stands, from its output folder: per shard frames done, fps, ETA, failed or stale shards.
    Status(status::StatusArgs),
    /// Slurm: submit a sharded run as a job array with a merge job, or resubmit its failed shards.
    Slurm(slurm::SlurmArgs),
    /// Throughput, latency and memory figures against baselines of the same run (bench.json, bench.md).
    Bench(bench::BenchArgs),
    /// One process of the transport / pass-through benchmarks (started by `proood bench`).
    #[command(hide = true)]
    BenchChild(bench::BenchChildArgs),
    /// OOD candidate objects of an output folder (connected high-score voxels, 3D and 2D boxes).
    Candidates(candidates::CandidatesArgs),
    /// The candidates' score threshold for a target voxel recall or precision on a labelled split.
    Calibrate(calibrate::CalibrateArgs),
    /// Preview pictures of an output folder: camera + OOD overlay, bird's-eye views, contact sheets.
    Preview(preview::PreviewArgs),
    /// One stage of a `proood run` as its own process (started by `proood run`).
    #[command(hide = true)]
    Stage(stage::StageArgs),
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Synth(a) => synth::run(a),
        Command::Depth(a) => depth::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Train(a) => train::run(a),
        Command::Ablate(a) => ablate::run(a),
        Command::Infer(a) => infer::run(a),
        Command::Score(a) => score::run(a),
        Command::Model(a) => model::run(a),
        Command::Datasets(a) => datasets::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Mcap(a) => mcap::run(a),
        Command::Run(a) => run::run(a),
        Command::Merge(a) => merge::run(a),
        Command::Status(a) => status::run(a),
        Command::Slurm(a) => slurm::run(a),
        Command::Stage(a) => stage::run(a),
        Command::Candidates(a) => candidates::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Preview(a) => preview::run(a),
        Command::Bench(a) => bench::run(a),
        Command::BenchChild(a) => bench::run_child(a),
    }
}

/// Parses "00,01,07" into sequence names (whitespace trimmed, empties dropped).
pub fn parse_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .map(str::to_owned)
        .collect()
}
