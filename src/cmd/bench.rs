//! `proood bench [SECTION...] [--quick] [--full] [--out DIR]`: throughput, latency and
//! memory figures of the transport, the pipeline, the metrics and the model, each against
//! a baseline measured in the same run (crates/bench); writes `DIR/bench.json` and
//! `DIR/bench.md`. `proood bench-child` is the hidden stage-process role of the transport
//! and pass-through sections.

use anyhow::{Context, Result};
use std::path::PathBuf;

/// Arguments of `proood bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Sections: all, transport, pipeline, transports, memory, metrics, model, passthrough (several may be given).
    #[arg(default_value = "all", num_args = 0..)]
    pub sections: Vec<String>,
    /// Small sizes and one or two repetitions: checks the machinery, the figures are not for the record.
    #[arg(long)]
    pub quick: bool,
    /// Also the slow cases (the sgn-dense model, about 40 s a frame on 2 CPU cores).
    #[arg(long)]
    pub full: bool,
    /// Folder of bench.json and bench.md (and the scratch folder `work/`, removed at the end).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// The full-size tiny checkpoint (default: the shipped one).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// passthrough: stage processes in the chain (source, forwarders, sink).
    #[arg(long, default_value_t = 3)]
    pub stages: usize,
    /// passthrough: MiB per frame.
    #[arg(long, default_value_t = 16)]
    pub frame_mib: u64,
    /// passthrough: frames per run.
    #[arg(long, default_value_t = 200)]
    pub frames: u64,
    /// Keep the scratch folder (datasets and runs) for inspection.
    #[arg(long)]
    pub keep_work: bool,
}

/// Arguments of the hidden `proood bench-child ROLE --option value ...`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchChildArgs {
    /// The role and its options (see crates/bench/src/child.rs).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

/// Runs `proood bench`.
pub fn run(a: BenchArgs) -> Result<()> {
    let exe = std::env::current_exe()
        .context("locating the proood binary to start the benchmark processes")?;
    let work = a.out.join("work");
    let ctx = proood_bench::Ctx {
        exe,
        work: work.clone(),
        quick: a.quick,
        full: a.full,
        model: match &a.model {
            Some(m) => m.clone(),
            None => proood_config::shipped::tiny_checkpoint(&|k| std::env::var(k).ok())?,
        },
        passthrough: proood_bench::passthrough::PassthroughSpec {
            stages: a.stages,
            frame_mib: a.frame_mib,
            frames: a.frames,
        },
    };
    let result = proood_bench::run(&ctx, &a.sections, &mut |s| {
        eprintln!("proood bench: {s} ...")
    });
    if !a.keep_work {
        let _ = std::fs::remove_dir_all(&work);
    }
    let report = result?;
    report.write(&a.out)?;
    println!("{}", report.to_markdown());
    eprintln!(
        "proood bench: wrote {} and {}",
        a.out.join("bench.json").display(),
        a.out.join("bench.md").display()
    );
    Ok(())
}

/// Runs one `proood bench-child` role.
pub fn run_child(a: BenchChildArgs) -> Result<()> {
    Ok(proood_bench::child::child_main(&a.args)?)
}
