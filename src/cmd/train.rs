//! `proood train`: train a ProOOD model on a KITTI-layout dataset.

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use proood_model::ModelConfig;
use proood_train::train::{TrainOptions, train};
use std::path::PathBuf;

/// Arguments of `proood train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Dataset root (KITTI layout with labels/ and depth/).
    #[arg(long)]
    pub data: PathBuf,
    /// Dataset descriptor (default: DATA/dataset.toml when present, else semantic-kitti).
    #[arg(long)]
    pub dataset: Option<String>,
    /// Training sequences.
    #[arg(long, default_value = "00,01")]
    pub sequences: String,
    /// Validation sequences (mIoU every --val-every steps); empty for none.
    #[arg(long, default_value = "")]
    pub val_sequences: String,
    /// Validation frames per validation (evenly spaced over the validation sequences).
    #[arg(long, default_value_t = 4)]
    pub val_frames: usize,
    /// The network: a preset (tiny, the CPU model; sgn-dense, the paper's SGN dimensions with dense
    /// 3D convolutions) or a model config file (.toml; `proood model info --config tiny --toml`
    /// prints one to start from). Its grid and classes follow the dataset.
    #[arg(long, default_value = "tiny")]
    pub config: String,
    /// Sets one field of the model config, by its dotted path: e.g. `--set
    /// prototypes.min_quality=0.1`, `--set backbone.head_depth_hits=true`, `--set
    /// modules.pgtm=false`, `--set lift.image_features=all`. Repeatable; applied in order,
    /// after the dataset's grid and classes and the prototype schedule's scaling.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output checkpoint (.safetensors); a .train.json with the training record goes beside it.
    #[arg(long, default_value = "model.safetensors")]
    pub out: PathBuf,
    /// Optimiser steps (one frame each).
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    /// Seed of the initialisation and of the frame order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch intra-op threads.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    /// Peak learning rate (AdamW).
    #[arg(long, default_value_t = 2e-3)]
    pub lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f64,
    /// Linear warm-up steps of the learning rate (default: 5 % of --steps).
    #[arg(long)]
    pub warmup: Option<usize>,
    /// Gradient clipping: maximum global L2 norm.
    #[arg(long, default_value_t = 35.0)]
    pub clip: f64,
    /// Validate every N steps (0: at the end only).
    #[arg(long, default_value_t = 0)]
    pub val_every: usize,
    /// Checkpoint every N steps (0: at the end only).
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// Continue from this checkpoint and its .train.json.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Augmentation of the training images: none, or a comma-separated list of erase (random
    /// erasing: patches of a random colour or noise) and photometric (random brightness,
    /// contrast, saturation and hue); depth and labels are untouched.
    #[arg(long, default_value = "none")]
    pub augment: String,
}

/// The model config of a preset or file adapted to a dataset's grid and classes.
pub fn model_config(
    preset: &str,
    dataset: &proood_formats::dataset::Dataset,
) -> Result<ModelConfig> {
    let base = ModelConfig::preset_or_file(preset)?;
    let label = dataset.grid.dims.map(|d| d as i64);
    // The presets keep their label:feature ratio (2 for tiny and sgn-dense) at any grid.
    let ratio = [0, 1, 2].map(|a| (base.label_grid[a] / base.feature_grid[a]).max(1));
    if (0..3).any(|a| label[a] % ratio[a] != 0) {
        bail!(
            "grid {} is not divisible by the {preset} model's feature stride {ratio:?}",
            dataset.grid.dims_string()
        );
    }
    let feature = [0, 1, 2].map(|a| label[a] / ratio[a]);
    let mut c = base.with_grids(label, feature);
    c.num_classes = dataset.num_classes() as i64;
    c.tail_classes = dataset.tail_ids().into_iter().map(i64::from).collect();
    c.voxel_size = f64::from(dataset.grid.voxel_size);
    c.grid_origin = dataset.grid.origin.map(f64::from);
    c.validate()?;
    Ok(c)
}

/// The library options of these arguments.
pub fn options(args: &TrainArgs) -> Result<TrainOptions> {
    let dataset = super::eval::resolve_dataset(args.dataset.as_deref(), &args.data)?;
    let mut config = model_config(&args.config, &dataset)?;
    let steps = args.steps.max(1);
    // Scale the prototype schedule to short runs, keeping the preset's proportions.
    let (ema, warm) = (
        config.prototypes.ema_start_step,
        config.prototypes.warmup_steps,
    );
    let scale = |v: i64| {
        if (steps as i64) < 2 * warm {
            v * steps as i64 / (2 * warm)
        } else {
            v
        }
    };
    config.prototypes.ema_start_step = scale(ema);
    config.prototypes.warmup_steps = scale(warm);
    for kv in &args.set {
        let Some((key, value)) = kv.split_once('=') else {
            bail!("--set {kv:?}: write KEY=VALUE, e.g. --set prototypes.min_quality=0.1")
        };
        config
            .set(key.trim(), value.trim())
            .with_context(|| format!("--set {kv}"))?;
    }
    config
        .validate()
        .context("the training options give an invalid model configuration")?;
    let sequences = super::parse_list(&args.sequences);
    if sequences.is_empty() {
        bail!("--sequences is empty");
    }
    Ok(TrainOptions {
        data: args.data.clone(),
        dataset,
        sequences,
        val_sequences: super::parse_list(&args.val_sequences),
        val_frames: args.val_frames.max(1),
        config,
        steps,
        seed: args.seed,
        device: proood_config::device::parse_device(&args.device)?,
        threads: args.threads.max(1),
        lr: args.lr,
        weight_decay: args.weight_decay,
        warmup_steps: args.warmup.unwrap_or(steps / 20),
        clip_norm: args.clip,
        val_every: args.val_every,
        checkpoint_every: args.checkpoint_every,
        out: args.out.clone(),
        resume: args.resume.clone(),
        augment: proood_train::augment::Augment::parse(&args.augment).with_context(|| {
            format!(
                "--augment {:?}: use none, erase, photometric or erase,photometric",
                args.augment
            )
        })?,
    })
}

/// Trains with a progress bar.
pub fn run(args: TrainArgs) -> Result<()> {
    let opts = options(&args)?;
    let steps = opts.steps;
    eprintln!(
        "train: {} on {} ({}), {} steps, seed {}, prototypes: EMA from step {}, used from step {}",
        opts.config.name,
        args.data.display(),
        opts.sequences.join(","),
        steps,
        args.seed,
        opts.config.prototypes.ema_start_step,
        opts.config.prototypes.warmup_steps
    );
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} ({eta}) {msg}")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let record = train(
        &opts,
        &mut |log, _| {
            bar.set_position(log.step as u64);
            let msg = format!(
                "loss {:.3} (ssc {:.3} aux {:.3} tail {:.3} proto {:.3} scal {:.3}/{:.3}) lr {:.2e}{}",
                log.total,
                log.ssc,
                log.aux,
                log.tail,
                log.proto,
                log.sem_scal,
                log.geo_scal,
                log.lr,
                if log.prototypes_used { " protos on" } else { "" }
            );
            // Without a terminal the bar is hidden: log a line every 5 % instead.
            if bar.is_hidden() && (log.step % (steps / 20).max(1) == 0 || log.step == steps) {
                eprintln!("step {}/{steps}: {msg}", log.step);
            }
            bar.set_message(msg);
        },
        &mut |v| {
            let line = format!("step {}: validation IoU {:.2} mIoU {:.2}", v.step, 100.0 * v.iou, 100.0 * v.miou);
            // A hidden bar drops what it is asked to print.
            if bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
        },
    )
    .with_context(|| format!("training {}", args.out.display()))?;
    bar.finish_and_clear();
    let last = record.losses.last();
    println!(
        "trained {} steps in {:.0} s; final loss {}; wrote {} and {}",
        record.step,
        started.elapsed().as_secs_f64(),
        last.map(|l| format!("{:.4}", l.total))
            .unwrap_or_else(|| "n/a".into()),
        args.out.display(),
        proood_train::train::record_path(&args.out).display()
    );
    if let Some(v) = record.validations.last() {
        println!(
            "validation after step {}: IoU {:.2} mIoU {:.2}",
            v.step,
            100.0 * v.iou,
            100.0 * v.miou
        );
    }
    Ok(())
}
