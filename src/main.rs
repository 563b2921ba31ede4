//! `proood`: stream driving sequences through a ProOOD model and produce, per frame, a
//! semantic occupancy grid and a voxel-level OOD score map, plus the run's benchmark
//! metrics. This binary is glue: every subcommand is a thin layer over a library crate
//! (see ARCHITECTURE.md).

mod alloc;
mod cmd;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = cmd::Cli::parse();
    match cmd::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // One clear message with its causes; never a panic backtrace.
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(1)
        }
    }
}
