//! The sequential reference inference of `proood infer`: one process, one frame at a time,
//! through every part of the model, the chosen OOD score, the per-frame files and the run's
//! metrics (SSC, OOD and ECE, since the probabilities are at hand). The streaming pipeline
//! is compared and checked against this path.

use crate::frames::{Frame, frame_inputs, load_frame};
use crate::outputs::OutputLayout;
use crate::{EngineError, Result};
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_metrics::{FrameInput, RunAccumulator, RunConfig, RunMetrics, SpillConfig, render_markdown};
use proood_model::score::score;
use proood_model::{ProoodModel, ScoreMethod, ScoreOptions};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// What to run.
#[derive(Debug, Clone)]
pub struct InferOptions {
    /// Dataset root.
    pub data: PathBuf,
    /// Its descriptor.
    pub dataset: Dataset,
    /// Sequences, in order.
    pub sequences: Vec<String>,
    /// Checkpoint.
    pub model: PathBuf,
    /// Output root.
    pub out: PathBuf,
    /// The OOD score written to `ood/`.
    pub method: ScoreMethod,
    /// Score options.
    pub score: ScoreOptions,
    /// Device.
    pub device: Device,
    /// libtorch intra-op threads.
    pub threads: i32,
    /// AuPRC_r radii in metres.
    pub radii_m: Vec<f64>,
}

/// Per-frame model outputs reduced to what is written and evaluated.
#[derive(Debug)]
pub struct FrameResult {
    /// Predicted training ids [X*Y*Z].
    pub pred: Vec<u8>,
    /// OOD scores [X*Y*Z].
    pub scores: Vec<f32>,
    /// Softmax probabilities, class-major [K * X*Y*Z].
    pub probs: Vec<f32>,
}

/// Extra facts of a run that the report carries beside the metrics.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    /// "infer" or "pipeline".
    pub mode: String,
    /// Dataset descriptor name.
    pub dataset: String,
    /// Sequences.
    pub sequences: Vec<String>,
    /// Checkpoint path.
    pub model: String,
    /// Score method.
    pub method: String,
    /// Frames written.
    pub frames_written: usize,
    /// Frames without ground truth (written, not evaluated).
    pub frames_without_gt: Vec<String>,
    /// Frames skipped after an error, with the reason.
    pub frames_skipped: Vec<(String, String)>,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Frames per second.
    pub fps: f64,
}

/// Converts a float tensor to a flat Vec<f32> on the CPU.
pub fn to_f32_vec(t: &Tensor) -> Result<Vec<f32>> {
    let flat = t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]);
    Ok(Vec::<f32>::try_from(&flat)?)
}

/// Runs the model, the score and the softmax of one frame.
pub fn run_frame(model: &ProoodModel, frame: &Frame, method: ScoreMethod, opts: &ScoreOptions) -> Result<FrameResult> {
    let inputs = frame_inputs(frame, model.device())?;
    let out = model.forward(&inputs)?;
    tch::no_grad(|| {
        let logits = &out.backbone.logits;
        let protos = model.prototypes().for_scoring();
        let s = score(method, logits, Some(&out.backbone.features), Some(&protos), opts)?;
        let pred = logits.argmax(0, false).to_kind(Kind::Uint8).to_device(Device::Cpu).contiguous().view([-1]);
        let pred = Vec::<u8>::try_from(&pred)?;
        let probs = to_f32_vec(&logits.softmax(0, Kind::Float))?;
        Ok(FrameResult { pred, scores: to_f32_vec(&s)?, probs })
    })
}

/// Writes `report.json` (the metrics, same schema as `proood eval`, plus ECE and `run`) and
/// `report.md`.
pub fn write_report(out: &OutputLayout, metrics: Option<&RunMetrics>, info: &RunInfo) -> Result<()> {
    let mut json = match metrics {
        Some(m) => serde_json::to_value(m).map_err(|e| EngineError::Config(format!("report: {e}")))?,
        None => serde_json::json!({ "frames": 0 }),
    };
    json["run"] = serde_json::to_value(info).map_err(|e| EngineError::Config(format!("report: {e}")))?;
    let text = serde_json::to_string_pretty(&json).map_err(|e| EngineError::Config(format!("report: {e}")))?;
    proood_formats::atomic::write_bytes(&out.report_json(), text.as_bytes())?;
    let mut md = format!(
        "# proood {} report\n\nDataset `{}`, sequences {}, model `{}`, score `{}`: {} frames in {:.1} s ({:.2} fps).\n\n",
        info.mode,
        info.dataset,
        info.sequences.join(", "),
        info.model,
        info.method,
        info.frames_written,
        info.seconds,
        info.fps
    );
    match metrics {
        Some(m) => md.push_str(&render_markdown(m)),
        None => md.push_str("No frame had ground truth: no metrics.\n"),
    }
    if !info.frames_without_gt.is_empty() {
        md.push_str(&format!("\n{} frames had no ground truth and are not in the metrics.\n", info.frames_without_gt.len()));
    }
    if !info.frames_skipped.is_empty() {
        md.push_str("\n## Skipped frames\n\n");
        for (f, why) in &info.frames_skipped {
            md.push_str(&format!("- `{f}`: {why}\n"));
        }
    }
    md.push_str("\nSSC figures leave ground-truth OOD voxels out; AuPRC_r `released` uses the released code's recall denominator (2 x #OOD voxels, recall may exceed 1), `standard` the dilated positives.\n");
    proood_formats::atomic::write_bytes(&out.report_md(), md.as_bytes())?;
    Ok(())
}

/// The whole run: every frame of every sequence, in order.
pub fn infer(opts: &InferOptions, progress: &(dyn Fn(&str, usize, usize) + Sync)) -> Result<(Option<RunMetrics>, RunInfo)> {
    tch::set_num_threads(opts.threads);
    let model = ProoodModel::load(&opts.model, opts.device)?;
    check_model_fits(&model, &opts.dataset, &opts.model)?;
    let out = OutputLayout::new(&opts.out);
    let config = RunConfig::for_dataset(&opts.dataset, &opts.radii_m, true)?;
    let mut acc = RunAccumulator::new(config, SpillConfig::default())?;
    let readers: Vec<SequenceReader> = opts
        .sequences
        .iter()
        .map(|s| SequenceReader::open(&opts.data, &opts.dataset, s))
        .collect::<std::result::Result<_, _>>()?;
    let total: usize = readers.iter().map(|r| r.frames().len()).sum();
    let dims = opts.dataset.grid.dims;
    let started = Instant::now();
    let mut done = 0;
    let mut without_gt = Vec::new();
    for reader in &readers {
        for &f in reader.frames() {
            let frame = load_frame(reader, f, true)?;
            let id = frame.id();
            let r = run_frame(&model, &frame, opts.method, &opts.score).map_err(|e| e.in_frame(&id))?;
            out.write_frame(&opts.dataset, &frame.seq, f, &r.pred, &r.scores)?;
            match &frame.gt {
                Some(gt) => acc
                    .add_frame(&id, FrameInput { dims, gt, pred: &r.pred, scores: &r.scores, probs: Some(&r.probs) })
                    .map_err(|e| EngineError::from(e).in_frame(&id))?,
                None => without_gt.push(id),
            }
            done += 1;
            progress(reader.name(), done, total);
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    let metrics = if acc.frames().next().is_some() { Some(acc.finish()?) } else { None };
    let info = RunInfo {
        mode: "infer".into(),
        dataset: opts.dataset.name.clone(),
        sequences: opts.sequences.clone(),
        model: opts.model.display().to_string(),
        method: opts.method.name().into(),
        frames_written: done,
        frames_without_gt: without_gt,
        frames_skipped: Vec::new(),
        seconds,
        fps: done as f64 / seconds.max(1e-9),
    };
    write_report(&out, metrics.as_ref(), &info)?;
    Ok((metrics, info))
}

/// Checks that a checkpoint's grid and classes fit the dataset, naming both on mismatch.
pub fn check_model_fits(model: &ProoodModel, dataset: &Dataset, path: &Path) -> Result<()> {
    let c = model.config();
    let grid: Vec<i64> = dataset.grid.dims.iter().map(|&d| d as i64).collect();
    if c.label_grid.as_slice() != grid.as_slice() {
        return Err(EngineError::Config(format!(
            "{}: the model predicts a {:?} grid but dataset {} has {}; use a model trained at this grid",
            path.display(),
            c.label_grid,
            dataset.name,
            dataset.grid.dims_string()
        )));
    }
    if c.num_classes as usize != dataset.num_classes() {
        return Err(EngineError::Config(format!(
            "{}: the model has {} classes but dataset {} has {}",
            path.display(),
            c.num_classes,
            dataset.name,
            dataset.num_classes()
        )));
    }
    Ok(())
}
