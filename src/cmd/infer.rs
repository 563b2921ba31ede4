//! `proood infer [pipeline.toml]`: the stages of `proood run` called in line, one frame at a
//! time, in this one process (`transport = "sequential"`): the same `pipeline.toml`, flags,
//! stage code and outputs as `proood run`, with one frame in flight and every core for
//! libtorch. `proood infer --threads 1` writes the same bytes as `proood run --threads 1`.

use anyhow::{Result, bail};
use proood_config::Transport;

/// Arguments of `proood infer`.
#[derive(Debug, clap::Args)]
pub struct InferArgs {
    /// The pipeline file and its overrides (as for `proood run`).
    #[command(flatten)]
    pub pipeline: super::run::PipelineArgs,
    /// libtorch intra-op threads (default: every core of the machine).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Runs the inference and prints the summary with the headline metrics.
pub fn run(args: InferArgs) -> Result<()> {
    let threads = match args.threads {
        Some(0) => bail!("--threads 0: give at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let run = super::run::RunArgs {
        pipeline: args.pipeline,
        transport: Some(Transport::Sequential),
        threads: Some(threads),
        replicas: Vec::new(),
        profile: false,
        print_config: false,
    };
    let r = super::run::run_pipeline(&run)?;
    super::run::print_summary(&r);
    if let Ok(text) = std::fs::read_to_string(r.config.run_dir.join("report.json"))
        && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
        && v.get("ssc").is_some()
    {
        let md = std::fs::read_to_string(r.config.run_dir.join("report.md")).unwrap_or_default();
        if let Some(i) = md.find("\n## ") {
            print!("{}", &md[i + 1..]);
        }
    }
    Ok(())
}
