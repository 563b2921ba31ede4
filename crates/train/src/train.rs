//! The training loop of `proood train`: AdamW, linear warm-up then cosine decay, gradient
//! clipping, the prototype warm-up of the model config, periodic validation (mIoU) and
//! checkpoints (safetensors: weights + prototype buffers + config, and a `.train.json`
//! beside it with the step, seed and loss history for `--resume`).
//!
//! Deterministic on CPU for a seed: `tch::manual_seed`, a fixed thread count and a frame
//! order drawn from the seed.

use crate::augment::Augment;
use crate::frames::{
    Frame, frame_inputs, frame_inputs_with_image, labels_tensor, load_frame, to_f32_vec,
};
use crate::schedule::learning_rate;
use crate::{Result, TrainError};
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_metrics::{RunConfig, SscAccumulator};
use proood_model::losses::LossValues;
use proood_model::{ClassWeights, ModelConfig, ProoodModel, TrainBatch};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::nn::OptimizerConfig;
use tch::{Device, Kind};

/// Everything `proood train` is told.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Dataset root.
    pub data: PathBuf,
    /// Its descriptor.
    pub dataset: Dataset,
    /// Training sequences.
    pub sequences: Vec<String>,
    /// Validation sequences (may be empty).
    pub val_sequences: Vec<String>,
    /// Frames of the validation sequences used per validation (evenly spaced).
    pub val_frames: usize,
    /// The network (grids and classes already set for the dataset).
    pub config: ModelConfig,
    /// Optimiser steps (one frame each, batch 1 as in the paper).
    pub steps: usize,
    /// Seed of the initialisation and the frame order.
    pub seed: u64,
    /// Device.
    pub device: Device,
    /// libtorch intra-op threads.
    pub threads: i32,
    /// Peak learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Linear warm-up steps.
    pub warmup_steps: usize,
    /// Gradient clipping (max global L2 norm).
    pub clip_norm: f64,
    /// Validate every this many steps (0: only at the end).
    pub val_every: usize,
    /// Write the checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Output checkpoint.
    pub out: PathBuf,
    /// Continue from this checkpoint (and its `.train.json`).
    pub resume: Option<PathBuf>,
    /// Augmentation of the training images.
    pub augment: Augment,
}

/// One logged step.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StepLog {
    /// Step (1-based).
    pub step: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Loss terms.
    pub ssc: f64,
    /// Aux occupancy BCE.
    pub aux: f64,
    /// L_tail.
    pub tail: f64,
    /// L_proto.
    pub proto: f64,
    /// Semantic scene-class affinity loss (absent in records written before it existed).
    #[serde(default)]
    pub sem_scal: f64,
    /// Geometric scene-class affinity loss.
    #[serde(default)]
    pub geo_scal: f64,
    /// Weighted total.
    pub total: f64,
    /// Whether the prototypes were mature (used by PGSI/PGTM) in this step.
    pub prototypes_used: bool,
}

/// One validation.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ValLog {
    /// After this step.
    pub step: usize,
    /// Geometry IoU.
    pub iou: f64,
    /// mIoU.
    pub miou: f64,
}

/// The training record saved beside the checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainRecord {
    /// Steps done.
    pub step: usize,
    /// Total steps planned.
    pub steps: usize,
    /// Seed.
    pub seed: u64,
    /// Training sequences.
    pub sequences: Vec<String>,
    /// Seconds of training (all runs of it, resumes included).
    pub seconds: f64,
    /// Losses every `log_every` steps.
    pub losses: Vec<StepLog>,
    /// Validations.
    pub validations: Vec<ValLog>,
    /// Augmentation of the training images (records before it have none).
    #[serde(default)]
    pub augment: Augment,
}

/// `model.safetensors` -> `model.train.json`.
pub fn record_path(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension("train.json")
}

/// SplitMix64: the frame order of each epoch.
fn shuffled(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut state = seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    order
}

/// Loads every frame of `sequences` that has ground truth (in parallel).
pub fn load_labelled_frames(
    data: &Path,
    dataset: &Dataset,
    sequences: &[String],
    limit: Option<usize>,
) -> Result<Vec<Frame>> {
    let mut jobs = Vec::new();
    for s in sequences {
        let r = SequenceReader::open(data, dataset, s)?;
        let frames: Vec<u32> = r
            .frames()
            .iter()
            .copied()
            .filter(|&f| r.gt_source(f).is_some())
            .collect();
        if frames.is_empty() {
            return Err(TrainError::Config(format!(
                "sequence {s} under {} has no frame with ground truth",
                data.display()
            )));
        }
        let picked: Vec<u32> = match limit {
            Some(k) if k < frames.len() => (0..k).map(|i| frames[i * frames.len() / k]).collect(),
            _ => frames,
        };
        for f in picked {
            jobs.push((r.clone(), f));
        }
    }
    jobs.par_iter()
        .map(|(r, f)| load_frame(r, *f, true))
        .collect()
}

/// SSC class weights 1 / ln(count) from the label counts of the training frames (ignore and
/// OOD ids not counted; absent classes count as 2).
pub fn class_weights(frames: &[Frame], num_classes: usize) -> Result<ClassWeights> {
    let mut counts = vec![0f64; num_classes];
    for f in frames {
        if let Some(gt) = &f.gt {
            let mut c = vec![0u64; 256];
            for &l in gt {
                c[usize::from(l)] += 1;
            }
            for k in 0..num_classes {
                counts[k] += c[k] as f64;
            }
        }
    }
    // A class absent from the training frames gets the weight of a class seen twice (the
    // largest weight); 1 / ln(count) is undefined at 0 and 1.
    let counts: Vec<f64> = counts.into_iter().map(|c| c.max(2.0)).collect();
    Ok(ClassWeights::from_frequencies(&counts)?)
}

/// Geometry IoU and mIoU of the model on `frames`.
pub fn validate(model: &ProoodModel, frames: &[Frame], dataset: &Dataset) -> Result<(f64, f64)> {
    let config = RunConfig::for_dataset(dataset, &[0.8], false)?;
    let mut acc = SscAccumulator::new(config.ssc)?;
    for f in frames {
        let Some(gt) = &f.gt else { continue };
        let out = model.forward(&frame_inputs(f, model.device())?)?;
        let pred = tch::no_grad(|| {
            proood_model::score::predicted_classes(&out.backbone.logits)
                .to_kind(Kind::Uint8)
                .to_device(Device::Cpu)
                .contiguous()
                .view([-1])
        });
        let pred = Vec::<u8>::try_from(&pred)?;
        acc.add_frame(&f.id(), dataset.grid.dims, gt, &pred)?;
    }
    let m = acc.metrics();
    Ok((m.iou, m.miou))
}

/// Trains; `on_step` sees every step's log (for the progress bar), `on_val` every validation.
pub fn train(
    opts: &TrainOptions,
    on_step: &mut dyn FnMut(&StepLog, usize),
    on_val: &mut dyn FnMut(&ValLog),
) -> Result<TrainRecord> {
    // The checkpoint's folder is made before the first step, not found missing at the first
    // checkpoint.
    if let Some(dir) = opts.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::Io {
            path: dir.to_path_buf(),
            source: e,
        })?;
    }
    tch::set_num_threads(opts.threads);
    tch::manual_seed(opts.seed as i64);
    let (mut model, mut record) = match &opts.resume {
        Some(ckpt) => {
            let model = ProoodModel::load(ckpt, opts.device)?;
            let text = std::fs::read_to_string(record_path(ckpt)).map_err(|e| TrainError::Io {
                path: record_path(ckpt),
                source: e,
            })?;
            let record: TrainRecord = serde_json::from_str(&text)
                .map_err(|e| TrainError::Config(format!("{}: {e}", record_path(ckpt).display())))?;
            if record.augment != opts.augment {
                return Err(TrainError::Config(format!(
                    "{}: trained with --augment {} but resumed with --augment {}; resume with the same",
                    record_path(ckpt).display(),
                    record.augment.name(),
                    opts.augment.name()
                )));
            }
            (model, record)
        }
        None => (
            ProoodModel::new(&opts.config, opts.device)?,
            TrainRecord {
                step: 0,
                steps: opts.steps,
                seed: opts.seed,
                sequences: opts.sequences.clone(),
                seconds: 0.0,
                losses: Vec::new(),
                validations: Vec::new(),
                augment: opts.augment,
            },
        ),
    };
    let frames = load_labelled_frames(&opts.data, &opts.dataset, &opts.sequences, None)?;
    let val = load_labelled_frames(
        &opts.data,
        &opts.dataset,
        &opts.val_sequences,
        Some(opts.val_frames),
    )?;
    model.set_class_weights(class_weights(&frames, opts.dataset.num_classes())?)?;
    let dims = opts.dataset.grid.dims;
    let mut opt = tch::nn::AdamW {
        wd: opts.weight_decay,
        ..Default::default()
    }
    .build(model.var_store(), opts.lr)?;
    let started = Instant::now();
    let n = frames.len();
    let log_every = (opts.steps / 200).max(1);
    while record.step < opts.steps {
        let step = record.step;
        let epoch = (step / n) as u64;
        let frame = &frames[shuffled(n, opts.seed, epoch)[step % n]];
        let lr = learning_rate(opts.lr, step, opts.steps, opts.warmup_steps, 0.01);
        opt.set_lr(lr);
        let gt = frame.gt.as_deref().ok_or_else(|| {
            TrainError::Config(format!("frame {} has no ground truth", frame.id()))
        })?;
        let image = opts.augment.apply(&frame.image, opts.seed, step);
        let batch = TrainBatch {
            inputs: frame_inputs_with_image(frame, &image, opts.device)?,
            labels: labels_tensor(gt, dims, opts.device),
        };
        let (outputs, losses) = model
            .forward_train(&batch)
            .map_err(|e| TrainError::from(e).in_frame(&frame.id()))?;
        let v: LossValues = losses.values();
        if !v.total.is_finite() {
            return Err(TrainError::Config(format!(
                "step {}: the loss is {} on frame {}; lower --lr",
                step + 1,
                v.total,
                frame.id()
            )));
        }
        opt.backward_step_clip_norm(&losses.total, opts.clip_norm);
        record.step += 1;
        let log = StepLog {
            step: record.step,
            lr,
            ssc: v.ssc,
            aux: v.aux,
            tail: v.tail,
            proto: v.proto,
            sem_scal: v.sem_scal,
            geo_scal: v.geo_scal,
            total: v.total,
            prototypes_used: outputs.refine.prototypes_used,
        };
        on_step(&log, opts.steps);
        if record.step % log_every == 0 || record.step == opts.steps {
            record.losses.push(log);
        }
        let last = record.step == opts.steps;
        if !val.is_empty() && (last || (opts.val_every > 0 && record.step % opts.val_every == 0)) {
            let (iou, miou) = validate(&model, &val, &opts.dataset)?;
            let v = ValLog {
                step: record.step,
                iou,
                miou,
            };
            on_val(&v);
            record.validations.push(v);
        }
        if last || (opts.checkpoint_every > 0 && record.step % opts.checkpoint_every == 0) {
            record.seconds += started.elapsed().as_secs_f64();
            save(&model, &record, &opts.out)?;
            record.seconds -= started.elapsed().as_secs_f64();
        }
    }
    record.seconds += started.elapsed().as_secs_f64();
    save(&model, &record, &opts.out)?;
    let _ = to_f32_vec;
    Ok(record)
}

fn save(model: &ProoodModel, record: &TrainRecord, out: &Path) -> Result<()> {
    model.save(out)?;
    let text =
        serde_json::to_string_pretty(record).map_err(|e| TrainError::Config(e.to_string()))?;
    proood_formats::atomic::write_bytes(&record_path(out), text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_order_is_a_seeded_permutation() {
        let a = shuffled(50, 7, 0);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
        assert_eq!(a, shuffled(50, 7, 0));
        assert_ne!(a, shuffled(50, 7, 1));
        assert_ne!(a, shuffled(50, 8, 0));
    }
}
