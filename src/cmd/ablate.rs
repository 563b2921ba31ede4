//! `proood ablate`: the paper's two ablation tables (components; scores) on a dataset.

use anyhow::{Context, Result};
use proood_train::ablate::{AblateOptions, ablate, render, score_checkpoint};
use std::path::PathBuf;

/// Arguments of `proood ablate`.
#[derive(Debug, clap::Args)]
pub struct AblateArgs {
    /// Training settings of every row (its --out is ignored: checkpoints go to --out-dir).
    #[command(flatten)]
    pub train: super::train::TrainArgs,
    /// Test sequences (ground truth with anomalies).
    #[arg(long, default_value = "07")]
    pub test_sequences: String,
    /// Checkpoints, ablation.json and ablation.md go here; complete rows are reused.
    #[arg(long, default_value = "out/ablation")]
    pub out_dir: PathBuf,
    /// Train and evaluate every row once per seed (comma-separated, e.g. 0,1,2; default: the
    /// --seed value alone), print each seed's tables and the mean and range over the seeds.
    /// Seed s trains into --out-dir/seed-<s>/ when there are several.
    #[arg(long)]
    pub seeds: Option<String>,
    /// Only the score table of this existing checkpoint (no training): every score row on the
    /// test sequences, written to --out-dir/scores.md and scores.json.
    #[arg(long, value_name = "CHECKPOINT")]
    pub scores_only: Option<PathBuf>,
}

/// Runs the ablation and prints the tables.
pub fn run(args: AblateArgs) -> Result<()> {
    let train = super::train::options(&args.train)?;
    let seeds = match &args.seeds {
        None => vec![train.seed],
        Some(list) => {
            let seeds = super::parse_list(list)
                .iter()
                .map(|v| {
                    v.parse::<u64>().with_context(|| {
                        format!("--seeds {list:?}: {v:?} is not a seed (a non-negative integer)")
                    })
                })
                .collect::<Result<Vec<u64>>>()?;
            if seeds.is_empty() {
                anyhow::bail!("--seeds is empty; give at least one seed, e.g. --seeds 0,1,2");
            }
            let mut seen = std::collections::BTreeSet::new();
            if let Some(d) = seeds.iter().find(|s| !seen.insert(**s)) {
                anyhow::bail!("--seeds {list:?}: seed {d} is listed twice");
            }
            seeds
        }
    };
    let opts = AblateOptions {
        train,
        test_sequences: super::parse_list(&args.test_sequences),
        out_dir: args.out_dir.clone(),
        seeds,
    };
    let started = std::time::Instant::now();
    if let Some(ckpt) = &args.scores_only {
        let a = score_checkpoint(&opts, ckpt, &ckpt.display().to_string())
            .with_context(|| format!("scoring {}", ckpt.display()))?;
        let md = render(&a);
        print!("{md}");
        std::fs::create_dir_all(&args.out_dir)
            .with_context(|| format!("creating {}", args.out_dir.display()))?;
        proood_formats::atomic::write_bytes(&args.out_dir.join("scores.md"), md.as_bytes())?;
        proood_formats::atomic::write_bytes(
            &args.out_dir.join("scores.json"),
            serde_json::to_string_pretty(&a)?.as_bytes(),
        )?;
        println!(
            "\nwrote {0}/scores.md and {0}/scores.json in {1:.0} s",
            args.out_dir.display(),
            started.elapsed().as_secs_f64()
        );
        return Ok(());
    }
    let a = ablate(&opts, &mut |m| {
        eprintln!("ablate: {m} ({:.0} s)", started.elapsed().as_secs_f64())
    })
    .context("ablation")?;
    let md = render(&a);
    print!("{md}");
    proood_formats::atomic::write_bytes(&args.out_dir.join("ablation.md"), md.as_bytes())?;
    proood_formats::atomic::write_bytes(
        &args.out_dir.join("ablation.json"),
        serde_json::to_string_pretty(&a)?.as_bytes(),
    )?;
    println!(
        "\nwrote {0}/ablation.md and {0}/ablation.json in {1:.0} s",
        args.out_dir.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
