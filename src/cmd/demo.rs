//! `proood demo`: the README's demo.

use anyhow::Result;
use std::path::PathBuf;

/// Arguments of `proood demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the demo writes its dataset and outputs.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let _ = args;
    Ok(())
}
