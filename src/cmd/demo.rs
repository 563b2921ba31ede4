//! `proood demo`: the README's demo. Synthesises a small OOD sequence (planted anomalies,
//! a seed the shipped model never saw), runs the shipped model over it through the
//! seven-process pipeline, and prints where the predictions, OOD maps, report and profile
//! are, with the headline metrics.
//!
//! The demo scores with EchoOOD's local logit cue in the paper's form (`class-mean`), not the
//! released one that `proood run` / `infer` / `score` default to: the released cue is
//! 1 - cos(l_i, 1), the angle of a voxel's logits to the all-ones direction, which the
//! cross-entropy never trains (softmax ignores a common shift of the logits), so where it puts
//! anomalies depends on the seed (docs/results.md, "The released and the paper's logit cue").

use anyhow::{Context, Result, bail};
use std::path::PathBuf;

/// Arguments of `proood demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the demo writes its dataset and outputs.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Frames of the synthetic OOD sequence.
    #[arg(long, default_value_t = 6)]
    pub frames: usize,
    /// Checkpoint (default: the shipped tiny model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// libtorch intra-op threads of each model stage.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// The score options. The demo's own defaults: EchoOOD with the paper's logit cue
    /// (class-mean), the unseen space floored, depth conflicts of 5 points occupied;
    /// `--logit-cue voxel --unseen keep --depth-conflict 0` scores as published.
    #[command(flatten)]
    pub score: proood_config::ScoreFlags,
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let options = args.score.apply(&proood_model::ScoreOptions::demo(), 0.2)?;
    if let Some(m) = &args.model
        && !m.is_file()
    {
        bail!(
            "--model {}: no such checkpoint (leave --model out for the shipped tiny model)",
            m.display()
        );
    }
    let model_name = args.model.as_ref().map_or_else(
        || proood_config::shipped::TINY_DISPLAY.to_owned(),
        |m| m.display().to_string(),
    );
    let data = args.out.join("data");
    let outputs = args.out.join("run");
    println!(
        "1/2 synthesising an OOD sequence with planted anomalies -> {}",
        data.display()
    );
    let synth = super::synth::SynthArgs {
        out: data.clone(),
        sequences: "07".into(),
        frames: args.frames.max(1),
        ood_sequences: "07".into(),
        seed: 2026,
        grid: "256,256,32".into(),
        image: "1226x370".into(),
        gt_every: 1,
        right_camera: true,
    };
    super::synth::run(synth)?;
    println!(
        "2/2 running {model_name} through the seven-stage pipeline -> {}",
        outputs.display()
    );
    // An empty pipeline file: every setting is a built-in default or one of these flags,
    // never the working folder's pipeline.toml.
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let empty = args.out.join("demo-pipeline.toml");
    std::fs::write(
        &empty,
        "# The demo's settings are all flags of `proood demo`.\n",
    )
    .with_context(|| format!("writing {}", empty.display()))?;
    let run = super::run::RunArgs {
        pipeline: super::run::PipelineArgs {
            pipeline: Some(empty),
            data: Some(data.clone()),
            sequences: Some("07".into()),
            out: Some(outputs.clone()),
            model: args.model.clone(),
            score: proood_config::ScoreFlags::of(&options),
            mcap: Some(outputs.join("mcap/07.mcap")),
            ..Default::default()
        },
        threads: Some(args.threads.max(1)),
        ..Default::default()
    };
    let started = std::time::Instant::now();
    super::run::run_pipeline(&run)
        .with_context(|| format!("running {model_name} on {}", data.display()))?;
    let seconds = started.elapsed().as_secs_f64();
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(outputs.join("report.json")).context("reading the run's report.json")?,
    )?;
    let profile: serde_json::Value = serde_json::from_slice(
        &std::fs::read(outputs.join("profile.json")).context("reading the run's profile.json")?,
    )?;
    let frames = report["frames"].as_u64().unwrap_or(0);
    println!("\n{frames} frames in {seconds:.1} s");
    let f = |v: &serde_json::Value| {
        v.as_f64()
            .map(|x| format!("{:.2}", 100.0 * x))
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "SSC: IoU {}  mIoU {}  tail mIoU {}",
        f(&report["ssc"]["iou"]),
        f(&report["ssc"]["miou"]),
        f(&report["ssc"]["tail_miou"])
    );
    let r = &report["ood"]["auprc_r_standard"];
    let unseen = if options.needs_seen() {
        format!("unseen space floored beyond {} m", options.unseen_margin)
    } else {
        "unseen space kept".to_owned()
    };
    let conflict = if options.needs_hits() {
        format!(
            ", depth conflicts of {} points occupied",
            options.depth_conflict
        )
    } else {
        String::new()
    };
    println!(
        "OOD ({}, {} logit cue, {} cue normalisation, {unseen}{conflict}): AuROC {}  AuPRC_r 0.8/1.0/1.2 m (standard) {} / {} / {}",
        options.primary(),
        options.logit_cue.name(),
        options.cue_norm.name(),
        f(&report["ood"]["auroc"]),
        f(&r["0.8"]),
        f(&r["1.0"]),
        f(&r["1.2"])
    );
    let pids: std::collections::BTreeSet<u64> = profile["stages"]
        .as_array()
        .map(|a| a.iter().filter_map(|s| s["pid"].as_u64()).collect())
        .unwrap_or_default();
    println!("pipeline: {} stage processes (profile.json)", pids.len());
    println!("\noutputs:");
    println!(
        "  predictions  {}/sequences/07/predictions/<frame>.label",
        outputs.display()
    );
    println!(
        "  OOD maps     {}/sequences/07/ood/<frame>.npy",
        outputs.display()
    );
    println!(
        "  report       {}/report.json, {}/report.md",
        outputs.display(),
        outputs.display()
    );
    println!("  profile      {}/profile.json", outputs.display());
    println!(
        "  candidates   {}/sequences/07/candidates/<frame>.json",
        outputs.display()
    );
    println!(
        "  MCAP         {}/mcap/07.mcap (open it in Foxglove; `proood mcap info` summarises it)",
        outputs.display()
    );
    let previews = super::candidates::CandidatesArgs {
        data: data.clone(),
        pred: outputs.clone(),
        dataset: None,
        sequences: Some("07".into()),
        threshold: proood_labelling::DEFAULT_THRESHOLD,
        min_voxels: proood_labelling::DEFAULT_MIN_VOXELS,
    };
    super::preview::run(previews).context("drawing the previews")?;
    println!(
        "  previews     {}/previews/07/<frame>.png, contact-sheet.png",
        outputs.display()
    );
    println!(
        "  camera images of the input: {}/sequences/07/image_2/",
        data.display()
    );
    Ok(())
}
