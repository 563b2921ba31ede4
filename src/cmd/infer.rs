//! `proood infer`: the single-process reference inference.

use anyhow::{Context, Result, bail};
use proood_engine::infer::{InferOptions, infer};
use proood_model::{CueNorm, LogitCue, ScoreMethod, ScoreOptions, Unseen};
use std::path::PathBuf;

/// Arguments of `proood infer`.
#[derive(Debug, clap::Args)]
pub struct InferArgs {
    /// Dataset root (KITTI layout).
    #[arg(long)]
    pub data: PathBuf,
    /// Dataset descriptor (default: DATA/dataset.toml when present, else semantic-kitti).
    #[arg(long)]
    pub dataset: Option<String>,
    /// Sequences to run.
    #[arg(long, default_value = "07")]
    pub sequences: String,
    /// Checkpoint (.safetensors).
    #[arg(long, default_value = "models/tiny.safetensors")]
    pub model: PathBuf,
    /// Output root: sequences/<seq>/predictions/, sequences/<seq>/ood/, report.json, report.md.
    #[arg(long)]
    pub out: PathBuf,
    /// OOD score: echo, msp, maxlogit, entropy, energy or ass.
    #[arg(long, default_value = "echo")]
    pub method: String,
    /// EchoOOD's form.
    #[command(flatten)]
    pub echo: EchoArgs,
    /// What the map says about space the camera did not see.
    #[command(flatten)]
    pub unseen: UnseenArgs,
    /// What the map says about objects the depth map sees and the network does not.
    #[command(flatten)]
    pub depth_conflict: DepthConflictArgs,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch intra-op threads.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    /// OOD candidates (sequences/<seq>/candidates/<frame>.json): voxels with score above this.
    #[arg(long, default_value_t = proood_engine::labelling::DEFAULT_THRESHOLD)]
    pub candidates_threshold: f32,
    /// Smallest OOD candidate, voxels (26-connected).
    #[arg(long, default_value_t = proood_engine::labelling::DEFAULT_MIN_VOXELS)]
    pub candidates_min_voxels: usize,
    /// Also write previews/<seq>/<frame>.png and a contact sheet per sequence.
    #[arg(long)]
    pub previews: bool,
}

/// EchoOOD's form on the command line of `proood infer` and `proood score`.
#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// EchoOOD's local logit cue: voxel (as released) or class-mean (the paper's equation).
    #[arg(long, default_value = "voxel")]
    pub logit_cue: String,
    /// EchoOOD's cue normalisation: released (global and logit cues over the grid, local
    /// prototype cue per class) or scene (the paper's text: each cue over the predicted-occupied
    /// voxels).
    #[arg(long, default_value = "released")]
    pub cue_norm: String,
}

impl EchoArgs {
    /// The score options these name.
    pub fn score_options(&self) -> Result<ScoreOptions> {
        let (cue, norm) = (&self.logit_cue, &self.cue_norm);
        let Some(logit_cue) = LogitCue::parse(cue) else { bail!("--logit-cue {cue:?}: use voxel or class-mean") };
        let Some(cue_norm) = CueNorm::parse(norm) else { bail!("--cue-norm {norm:?}: use released or scene") };
        Ok(ScoreOptions { logit_cue, cue_norm, ..ScoreOptions::default() })
    }
}

/// The rule for unseen voxels on the command line of `proood infer` (`proood run` and
/// `proood demo` take the same two flags).
#[derive(Debug, clap::Args)]
pub struct UnseenArgs {
    /// Voxels the camera did not see in the frame (outside the image, or deeper than
    /// --unseen-margin behind the depth surface): keep their scores (as published) or floor
    /// them to the grid's minimum.
    #[arg(long, default_value = "keep", value_parser = clap::builder::PossibleValuesParser::new(Unseen::NAMES))]
    pub unseen: String,
    /// Metres behind the depth surface still counted as seen.
    #[arg(long, default_value_t = proood_model::seen::DEFAULT_MARGIN)]
    pub unseen_margin: f64,
}

impl UnseenArgs {
    /// `opts` with this rule.
    pub fn apply(&self, opts: ScoreOptions) -> Result<ScoreOptions> {
        let Some(unseen) = Unseen::parse(&self.unseen) else { bail!("--unseen {:?}: use keep or floor", self.unseen) };
        if !(self.unseen_margin.is_finite() && self.unseen_margin >= 0.0) {
            bail!("--unseen-margin {}: give a depth in metres >= 0", self.unseen_margin);
        }
        Ok(ScoreOptions { unseen, unseen_margin: self.unseen_margin, ..opts })
    }
}

/// The depth-conflict rule on the command line of `proood infer` (`proood run` and `proood demo`
/// take the same two flags).
#[derive(Debug, clap::Args)]
pub struct DepthConflictArgs {
    /// Score a voxel the network predicts empty as occupied (by its best non-empty class) when
    /// the depth map puts at least this many points in it and it stands just above the ground
    /// predicted in its column: objects the network missed. 0: off (as published).
    #[arg(long, default_value_t = 0)]
    pub depth_conflict: u8,
    /// The rule's highest voxel above the column's ground, metres.
    #[arg(long, default_value_t = proood_model::score::DEFAULT_DEPTH_CONFLICT_HEIGHT)]
    pub depth_conflict_height: f64,
}

impl DepthConflictArgs {
    /// `opts` with this rule, on a grid of `voxel_size` metres.
    pub fn apply(&self, opts: ScoreOptions, voxel_size: f64) -> Result<ScoreOptions> {
        if !proood_model::score::DepthConflict::height_is_valid(self.depth_conflict_height, voxel_size) {
            bail!("--depth-conflict-height {}: give a height of at least one voxel ({voxel_size} m), e.g. 0.8", self.depth_conflict_height);
        }
        Ok(ScoreOptions { depth_conflict: self.depth_conflict, depth_conflict_height: self.depth_conflict_height, ..opts })
    }
}

/// Runs the inference and prints the headline metrics.
pub fn run(args: InferArgs) -> Result<()> {
    let dataset = super::eval::resolve_dataset(args.dataset.as_deref(), &args.data)?;
    let voxel_size = f64::from(dataset.grid.voxel_size);
    let method: ScoreMethod = args.method.parse()?;
    if !args.model.is_file() {
        bail!("--model {}: no such checkpoint (train one with `proood train`, or use the shipped models/tiny.safetensors)", args.model.display());
    }
    let opts = InferOptions {
        data: args.data.clone(),
        dataset,
        sequences: super::parse_list(&args.sequences),
        model: args.model.clone(),
        out: args.out.clone(),
        method,
        score: args.depth_conflict.apply(args.unseen.apply(args.echo.score_options()?)?, voxel_size)?,
        device: proood_engine::parse_device(&args.device)?,
        threads: args.threads.max(1),
        radii_m: vec![0.8, 1.0, 1.2],
        candidates: super::candidates::params(args.candidates_threshold, args.candidates_min_voxels)?,
        previews: args.previews,
    };
    let (metrics, info) = infer(&opts, &|seq, done, total| {
        eprint!("\rinfer: {seq}: {done}/{total} frames   ");
        if done == total {
            eprintln!();
        }
    })
    .with_context(|| format!("inference of {} with {}", args.data.display(), args.model.display()))?;
    println!("{} frames in {:.1} s ({:.2} fps)", info.frames_written, info.seconds, info.fps);
    if let Some(m) = metrics {
        print!("{}", proood_metrics::render_markdown(&m));
    }
    println!("wrote {}/sequences/*/{{predictions,ood}}, {}/report.json, report.md", args.out.display(), args.out.display());
    Ok(())
}
