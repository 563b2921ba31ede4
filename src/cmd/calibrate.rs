//! `proood calibrate`: the candidates' score threshold that reaches a target voxel-level
//! recall or precision on a labelled split (pooled over all frames, ties grouped; see
//! `proood_labelling::calibrate`). Prints it and saves it as JSON.

use anyhow::{Context, Result, bail};
use proood_formats::sequence::SequenceReader;
use proood_labelling::calibrate::{ScorePool, Target, calibrate};
use proood_outputs::OutputLayout;
use std::path::PathBuf;

/// Arguments of `proood calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Labelled dataset root (ground truth with OOD voxels).
    #[arg(long)]
    pub gt: PathBuf,
    /// Output folder of a run on it: sequences/<seq>/ood/<frame>.npy.
    #[arg(long)]
    pub pred: PathBuf,
    /// Reach this voxel-level recall (the highest such threshold).
    #[arg(
        long,
        conflicts_with = "target_precision",
        required_unless_present = "target_precision"
    )]
    pub target_recall: Option<f64>,
    /// Reach this voxel-level precision (the lowest such threshold: the most recall).
    #[arg(long)]
    pub target_precision: Option<f64>,
    /// Where to save the calibration (default: PRED/calibration.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Dataset descriptor (default: GT/dataset.toml when present, else semantic-kitti).
    #[arg(long)]
    pub dataset: Option<String>,
    /// Only these sequences (default: every sequence of the output folder).
    #[arg(long)]
    pub sequences: Option<String>,
}

/// Pools the labelled frames and prints the threshold.
pub fn run(args: CalibrateArgs) -> Result<()> {
    let target = match (args.target_recall, args.target_precision) {
        (Some(r), None) => Target::Recall(r),
        (None, Some(p)) => Target::Precision(p),
        _ => bail!("give one of --target-recall R or --target-precision P"),
    };
    let dataset = super::eval::resolve_dataset(args.dataset.as_deref(), &args.gt)?;
    let out = OutputLayout::new(&args.pred);
    let mut pool = ScorePool::new();
    for seq in super::candidates::output_sequences(&args.pred, args.sequences.as_deref())? {
        let reader = SequenceReader::open(&args.gt, &dataset, &seq)
            .with_context(|| format!("--gt {}: sequence {seq}", args.gt.display()))?;
        for f in super::candidates::output_frames(&out, &seq)? {
            let Some(gt) = reader.gt(f)? else { continue };
            let (_, scores) = super::candidates::read_outputs(&out, &dataset, &seq, f)?;
            pool.add_frame(&dataset, &proood_outputs::frame_id(&seq, f), &gt, &scores)?;
        }
    }
    if pool.frames() == 0 {
        bail!(
            "{}: no frame of the output folder has ground truth under {}",
            args.pred.display(),
            args.gt.display()
        );
    }
    let c = calibrate(&mut pool, target)?;
    println!(
        "threshold {} (candidate voxels: score > {}, i.e. score >= {}): voxel precision {:.4}, recall {:.4} ({} of {} OOD voxels, {} false positives) over {} frames; target {} {}",
        c.threshold,
        c.threshold,
        c.operating_score,
        c.precision,
        c.recall,
        c.true_positives,
        c.positives,
        c.false_positives,
        c.frames,
        c.target,
        c.target_value
    );
    let path = args
        .out
        .clone()
        .unwrap_or_else(|| args.pred.join("calibration.json"));
    let text = serde_json::to_string_pretty(&c)?;
    proood_formats::atomic::write_bytes(&path, text.as_bytes())?;
    println!(
        "wrote {} (use it as [outputs] candidates_threshold = {}, or proood candidates --threshold {})",
        path.display(),
        c.threshold,
        c.threshold
    );
    Ok(())
}
