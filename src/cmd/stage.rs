//! `proood stage <name> --replica K --run-id ID --config FILE` (hidden): one stage replica
//! of a `proood run` as its own process. `proood run` spawns one of these per replica; the stage's code lives in
//! `stages/<name>`, the process protocol (ready, start signal, events, exit codes) in
//! `proood_pipeline::child`.

use anyhow::{Context, Result};
use proood_config::{ResolvedPipeline, StageInstance, StageName};
use proood_pipeline::child;
use proood_pipeline::observe::Event;
use proood_runtime::{Stage, StageError};
use std::path::PathBuf;

/// Arguments of `proood stage`.
#[derive(Debug, clap::Args)]
pub struct StageArgs {
    /// decode, depth, lift, refine, backbone, score or metrics.
    pub name: String,
    /// Which of the stage's replicas (from 0).
    #[arg(long, default_value_t = 0)]
    pub replica: usize,
    /// The run id (names the run's shared memory).
    #[arg(long)]
    pub run_id: String,
    /// The resolved pipeline written by `proood run`.
    #[arg(long)]
    pub config: PathBuf,
}

/// The stage value of `name` for the run `cfg` (the same for every executor).
pub fn build(cfg: &ResolvedPipeline, name: StageName) -> Result<Box<dyn Stage>, StageError> {
    Ok(match name {
        StageName::Decode => Box::new(proood_stage_decode::Decode::stage(cfg)?),
        StageName::Depth => Box::new(proood_stage_depth::Depth::stage(cfg)?),
        StageName::Lift => Box::new(proood_stage_lift::LiftStage::stage(cfg)?),
        StageName::Refine => Box::new(proood_stage_refine::RefineStage::stage(cfg)?),
        StageName::Backbone => Box::new(proood_stage_backbone::BackboneStage::stage(cfg)?),
        StageName::Score => Box::new(proood_stage_score::ScoreStage::stage(cfg)?),
        StageName::Metrics => Box::new(proood_stage_metrics::MetricsStage::stage(cfg)?),
    })
}

/// Runs one stage process; exits with the stage's exit code.
pub fn run(args: StageArgs) -> Result<()> {
    let name: StageName = args.name.parse()?;
    let cfg = ResolvedPipeline::load(&args.config).with_context(|| format!("stage {name}"))?;
    tch::set_num_threads(cfg.stage(name).threads.max(1) as i32);
    let stage = match build(&cfg, name) {
        Ok(s) => s,
        Err(e) => {
            let message = format!("set-up failed: {e}");
            eprintln!("proood stage {name}: {message}");
            child::emit(&Event::Error { message });
            child::exit_now(child::EXIT_STAGE_FAILED)
        }
    };
    let replicas = cfg.replicas(name);
    if args.replica >= replicas {
        anyhow::bail!(
            "stage {name}: --replica {} is not below the stage's {replicas} replica(s)",
            args.replica
        );
    }
    let me = StageInstance {
        name,
        replica: args.replica,
        replicas,
    };
    let code = child::run(&cfg, me, &args.run_id, stage);
    child::exit_now(code)
}
