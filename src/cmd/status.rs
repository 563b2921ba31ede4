//! `proood status OUT`: where a run (sharded or not) stands, from its output folder alone:
//! per shard frames done of planned, fps, ETA, and failed or stale shards
//! (`proood_pipeline::status`).

use std::path::PathBuf;

use anyhow::Result;

/// Arguments of `proood status`.
#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// The run's output folder (its --out).
    pub out: PathBuf,
    /// Print the status as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Prints the status; fails when the folder is not a run's.
pub fn run(args: StatusArgs) -> Result<()> {
    let s = proood_pipeline::status::status(&args.out).map_err(anyhow::Error::msg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print!("{}", proood_pipeline::status::render(&s));
    }
    Ok(())
}
