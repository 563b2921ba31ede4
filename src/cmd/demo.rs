//! `proood demo`: the README's demo. Synthesises a small OOD sequence (planted anomalies,
//! a seed the shipped model never saw), runs the shipped model over it through the
//! seven-process pipeline, and prints where the predictions, OOD maps, report and profile
//! are, with the headline metrics.
//!
//! The demo scores with EchoOOD's local logit cue in the paper's form (`class-mean`), not the
//! released one that `proood run` / `infer` / `score` default to: the released cue is
//! 1 - cos(l_i, 1), the angle of a voxel's logits to the all-ones direction, which the
//! cross-entropy never trains (softmax ignores a common shift of the logits), so where it puts
//! anomalies depends on the seed (models/README.md, "The released logit cue").

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// Arguments of `proood demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the demo writes its dataset and outputs.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Frames of the synthetic OOD sequence.
    #[arg(long, default_value_t = 6)]
    pub frames: usize,
    /// Checkpoint (default: the shipped models/tiny.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// libtorch intra-op threads of each model stage.
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
    /// EchoOOD's local logit cue: class-mean (the paper's equation; the demo's default) or
    /// voxel (as released; the default of `proood run`, `infer` and `score`).
    #[arg(long, default_value = "class-mean", value_parser = clap::builder::PossibleValuesParser::new(proood_model::LogitCue::NAMES))]
    pub logit_cue: String,
    /// EchoOOD's cue normalisation: released (the default here as in `proood run`, `infer`
    /// and `score`) or scene (the paper's text: each cue min-max over the predicted-occupied
    /// voxels).
    #[arg(long, default_value = "released", value_parser = clap::builder::PossibleValuesParser::new(proood_model::CueNorm::NAMES))]
    pub cue_norm: String,
    /// Voxels the camera did not see in the frame: floor (the demo's default: the OOD maps and
    /// candidates claim only what the camera saw) or keep (scores as published; the default
    /// of `proood run` and `infer`).
    #[arg(long, default_value = "floor", value_parser = clap::builder::PossibleValuesParser::new(proood_model::Unseen::NAMES))]
    pub unseen: String,
    /// Metres behind the depth surface still counted as seen.
    #[arg(long, default_value_t = proood_model::seen::DEFAULT_MARGIN)]
    pub unseen_margin: f64,
    /// Score predicted-empty voxels holding at least this many depth points just above the
    /// predicted ground as occupied: the objects the network missed (the demo's default 5; 0,
    /// the default of `proood run` and `infer`, scores as published).
    #[arg(long, default_value_t = proood_engine::ablate::DEMO_DEPTH_CONFLICT)]
    pub depth_conflict: u8,
    /// The depth-conflict rule's highest voxel above the ground, metres.
    #[arg(long, default_value_t = proood_model::score::DEFAULT_DEPTH_CONFLICT_HEIGHT)]
    pub depth_conflict_height: f64,
}

/// The shipped checkpoint: `models/tiny.safetensors` under the working directory, else
/// beside the sources this binary was built from.
pub fn shipped_model() -> PathBuf {
    let local = PathBuf::from("models/tiny.safetensors");
    if local.is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/tiny.safetensors")
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let model = args.model.clone().unwrap_or_else(shipped_model);
    if !model.is_file() {
        bail!("the demo needs a trained checkpoint: {} does not exist (see models/README.md)", model.display());
    }
    let data = args.out.join("data");
    let outputs = args.out.join("run");
    println!("1/2 synthesising an OOD sequence with planted anomalies -> {}", data.display());
    let synth = super::synth::SynthArgs {
        out: data.clone(),
        sequences: "07".into(),
        frames: args.frames.max(1),
        ood_sequences: "07".into(),
        seed: 2026,
        grid: "256,256,32".into(),
        image: "1226x370".into(),
        gt_every: 1,
    };
    super::synth::run(synth)?;
    println!("2/2 running {} through the seven-stage pipeline -> {}", model.display(), outputs.display());
    let run = super::run::RunArgs {
        data: Some(data.clone()),
        sequences: Some("07".into()),
        out: Some(outputs.clone()),
        model: Some(model.clone()),
        method: Some("echo".into()),
        logit_cue: Some(args.logit_cue.clone()),
        cue_norm: Some(args.cue_norm.clone()),
        unseen: Some(args.unseen.clone()),
        unseen_margin: Some(args.unseen_margin),
        depth_conflict: Some(i64::from(args.depth_conflict)),
        depth_conflict_height: Some(args.depth_conflict_height),
        threads: Some(args.threads.max(1) as usize),
        mcap: Some(outputs.join("mcap/07.mcap")),
        ..Default::default()
    };
    let started = std::time::Instant::now();
    super::run::run_pipeline(&run).with_context(|| format!("running {} on {}", model.display(), data.display()))?;
    let seconds = started.elapsed().as_secs_f64();
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(outputs.join("report.json")).context("reading the run's report.json")?)?;
    let profile: serde_json::Value = serde_json::from_slice(&std::fs::read(outputs.join("profile.json")).context("reading the run's profile.json")?)?;
    let frames = report["frames"].as_u64().unwrap_or(0);
    println!("\n{frames} frames in {seconds:.1} s");
    let f = |v: &serde_json::Value| v.as_f64().map(|x| format!("{:.2}", 100.0 * x)).unwrap_or_else(|| "n/a".into());
    println!("SSC: IoU {}  mIoU {}  tail mIoU {}", f(&report["ssc"]["iou"]), f(&report["ssc"]["miou"]), f(&report["ssc"]["tail_miou"]));
    let r = &report["ood"]["auprc_r_standard"];
    let unseen = if args.unseen == proood_model::Unseen::Floor.name() { format!("unseen space floored beyond {} m", args.unseen_margin) } else { "unseen space kept".to_owned() };
    let conflict = if args.depth_conflict > 0 { format!(", depth conflicts of {} points occupied", args.depth_conflict) } else { String::new() };
    println!("OOD (EchoOOD, {} logit cue, {} cue normalisation, {unseen}{conflict}): AuROC {}  AuPRC_r 0.8/1.0/1.2 m (standard) {} / {} / {}", args.logit_cue, args.cue_norm, f(&report["ood"]["auroc"]), f(&r["0.8"]), f(&r["1.0"]), f(&r["1.2"]));
    let pids: std::collections::BTreeSet<u64> = profile["stages"].as_array().map(|a| a.iter().filter_map(|s| s["pid"].as_u64()).collect()).unwrap_or_default();
    println!("pipeline: {} stage processes (profile.json)", pids.len());
    println!("\noutputs:");
    println!("  predictions  {}/sequences/07/predictions/<frame>.label", outputs.display());
    println!("  OOD maps     {}/sequences/07/ood/<frame>.npy", outputs.display());
    println!("  report       {}/report.json, {}/report.md", outputs.display(), outputs.display());
    println!("  profile      {}/profile.json", outputs.display());
    println!("  candidates   {}/sequences/07/candidates/<frame>.json", outputs.display());
    println!("  MCAP         {}/mcap/07.mcap (open it in Foxglove; `proood mcap info` summarises it)", outputs.display());
    let previews = super::candidates::CandidatesArgs {
        data: data.clone(),
        pred: outputs.clone(),
        dataset: None,
        sequences: Some("07".into()),
        threshold: proood_engine::labelling::DEFAULT_THRESHOLD,
        min_voxels: proood_engine::labelling::DEFAULT_MIN_VOXELS,
    };
    super::preview::run(previews).context("drawing the previews")?;
    println!("  previews     {}/previews/07/<frame>.png, contact-sheet.png", outputs.display());
    println!("  camera images of the input: {}/sequences/07/image_2/", data.display());
    Ok(())
}
