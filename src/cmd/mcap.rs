//! `proood mcap pack | info`: a KITTI-layout sequence packed into one MCAP file (which
//! `--data` / `dataset.path` then accept in place of the folder), and the summary of any MCAP
//! file (a run's recording or a packed dataset).

use anyhow::{Context, Result, bail};
use std::path::PathBuf;

/// Arguments of `proood mcap`.
#[derive(Debug, clap::Args)]
pub struct McapArgs {
    #[command(subcommand)]
    command: McapCommand,
}

#[derive(Debug, clap::Subcommand)]
enum McapCommand {
    /// Pack sequences of a KITTI-layout dataset (images, calibration, poses, depth, GT) into one .mcap.
    Pack(PackArgs),
    /// Summary of an MCAP file: channels, schemas, encodings, message counts, time range, attachments, metadata.
    Info(InfoArgs),
}

/// Arguments of `proood mcap pack`.
#[derive(Debug, clap::Args)]
struct PackArgs {
    /// Dataset root (KITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// Sequences to pack, comma-separated.
    #[arg(long, default_value = "07")]
    sequence: String,
    /// Dataset descriptor (default: DATA/dataset.toml when present, else semantic-kitti); sets the folder layout.
    #[arg(long)]
    dataset: Option<String>,
    /// Frame range START..END (END excluded).
    #[arg(long, default_value = "..")]
    frames: String,
    /// The .mcap to write.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `proood mcap info`.
#[derive(Debug, clap::Args)]
struct InfoArgs {
    /// The MCAP file.
    file: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

fn parse_range(s: &str) -> Option<(Option<u32>, Option<u32>)> {
    let (a, b) = s.split_once("..")?;
    let side = |t: &str| {
        if t.trim().is_empty() {
            Some(None)
        } else {
            t.trim().parse().ok().map(Some)
        }
    };
    Some((side(a)?, side(b)?))
}

/// Runs `proood mcap ...`.
pub fn run(args: McapArgs) -> Result<()> {
    match args.command {
        McapCommand::Pack(a) => {
            let dataset = super::eval::resolve_dataset(a.dataset.as_deref(), &a.data)?;
            let Some(frames) = parse_range(&a.frames) else {
                bail!(
                    "--frames {:?}: write START..END with END excluded, e.g. 0..100",
                    a.frames
                )
            };
            if a.out
                .extension()
                .is_none_or(|e| !e.eq_ignore_ascii_case("mcap"))
            {
                bail!(
                    "--out {}: give a file name ending in .mcap (readers recognise packed datasets by it)",
                    a.out.display()
                );
            }
            let opts = proood_mcap::PackOptions {
                data: a.data.clone(),
                dataset,
                sequences: super::parse_list(&a.sequence),
                frames,
                out: a.out.clone(),
            };
            let s = proood_mcap::pack(&opts).with_context(|| {
                format!("packing {} into {}", a.data.display(), a.out.display())
            })?;
            let seqs: Vec<String> = s
                .frames
                .iter()
                .map(|(k, n)| format!("{k} ({n} frames)"))
                .collect();
            println!(
                "wrote {} ({} messages, {:.1} MB): sequences {}",
                s.path.display(),
                s.messages,
                s.bytes as f64 / 1e6,
                seqs.join(", ")
            );
            Ok(())
        }
        McapCommand::Info(a) => {
            let info = proood_mcap::info(&a.file)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{info}");
            }
            Ok(())
        }
    }
}
