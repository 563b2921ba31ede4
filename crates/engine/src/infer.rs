//! The sequential reference inference of `proood infer`: one process, one frame at a time,
//! through every part of the model, the chosen OOD score, the per-frame files and the run's
//! metrics (SSC, OOD and ECE, since the probabilities are at hand), the OOD candidate objects
//! of every frame with their object-level evaluation, and optionally the preview pictures.
//! The streaming pipeline is compared and checked against this path.

use crate::frames::{Frame, frame_inputs, load_frame};
use crate::outputs::OutputLayout;
use crate::{EngineError, Result};
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_labelling::{CandidateInput, CandidateParams, CandidateReport, Detection, ObjectCounts};
use proood_metrics::{FrameInput, RunAccumulator, RunConfig, RunMetrics, SpillConfig, render_markdown};
use proood_model::score::{floor_unseen, occupy_depth_conflicts, predicted_classes, score};
use proood_model::{FrameInputs, ModelOutputs, ProoodModel, ScoreMethod, ScoreOptions, Unseen};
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
    /// How the OOD candidates written to `candidates/` are found.
    pub candidates: CandidateParams,
    /// Also write `previews/<seq>/<frame>.png` and a contact sheet per sequence.
    pub previews: bool,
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

/// The logits the scores see under `opts`' depth-conflict rule: the network's own, or with the
/// rule's voxels occupied. `pred` are their predicted classes
/// ([`proood_model::score::predicted_classes`]); the depth points are the SSC head's hits when
/// it takes them, else counted from the frame's inputs.
pub fn logits_for_scores(model: &ProoodModel, inputs: &FrameInputs, out: &ModelOutputs, pred: &Tensor, opts: &ScoreOptions) -> Result<Tensor> {
    let logits = &out.backbone.logits;
    let rule = opts.depth_conflict_rule(model.config().voxel_size);
    if !rule.is_on() {
        return Ok(logits.shallow_clone());
    }
    let hits = match &out.lift.label_hits {
        Some(h) => h.shallow_clone(),
        None => model.lift().label_hit_counts(inputs)?,
    };
    Ok(tch::no_grad(|| occupy_depth_conflicts(logits, pred, &hits, &rule))?.0)
}

/// Runs the model, the score (with the options' rules for depth conflicts and unseen voxels)
/// and the softmax of one frame.
pub fn run_frame(model: &ProoodModel, frame: &Frame, method: ScoreMethod, opts: &ScoreOptions) -> Result<FrameResult> {
    let inputs = frame_inputs(frame, model.device())?;
    let out = model.forward(&inputs)?;
    tch::no_grad(|| {
        let logits = &out.backbone.logits;
        let protos = model.prototypes().for_scoring();
        let classes = predicted_classes(logits);
        let scored = logits_for_scores(model, &inputs, &out, &classes, opts)?;
        let mut s = score(method, &scored, Some(&out.backbone.features), Some(&protos), opts)?;
        if opts.unseen == Unseen::Floor {
            s = floor_unseen(&s, &model.lift().seen_space(&inputs, opts.unseen_margin)?)?;
        }
        let pred = Vec::<u8>::try_from(&classes.to_kind(Kind::Uint8).to_device(Device::Cpu).contiguous().view([-1]))?;
        let probs = to_f32_vec(&logits.softmax(0, Kind::Float))?;
        Ok(FrameResult { pred, scores: to_f32_vec(&s)?, probs })
    })
}

/// Writes `report.json` (the metrics, same schema as `proood eval`, plus ECE, `candidates`
/// and `run`) and `report.md`.
pub fn write_report(out: &OutputLayout, metrics: Option<&RunMetrics>, candidates: Option<&CandidateReport>, info: &RunInfo) -> Result<()> {
    let mut json = match metrics {
        Some(m) => serde_json::to_value(m).map_err(|e| EngineError::Config(format!("report: {e}")))?,
        None => serde_json::json!({ "frames": 0 }),
    };
    if let Some(c) = candidates {
        json["candidates"] = serde_json::to_value(c).map_err(|e| EngineError::Config(format!("report: {e}")))?;
    }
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
    if let Some(c) = candidates {
        md.push_str(&c.render_markdown());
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
    let mut objects = ObjectCounts::default();
    for reader in &readers {
        for &f in reader.frames() {
            let frame = load_frame(reader, f, true)?;
            let id = frame.id();
            let r = run_frame(&model, &frame, opts.method, &opts.score).map_err(|e| e.in_frame(&id))?;
            let camera = frame.calib.cam2_from_velo();
            let size = (frame.image.width, frame.image.height);
            let detection =
                write_candidates(&out, &opts.dataset, &frame.seq, f, &r.pred, &r.scores, (&camera, size), &opts.candidates)?;
            if let Some(gt) = &frame.gt {
                objects.merge(&proood_labelling::evaluate_frame(&opts.dataset, &id, gt, &detection)?);
            }
            if opts.previews {
                let p = PreviewFrame { image: &frame.image, image_from_velo: &camera, pred: &r.pred, scores: &r.scores, gt: frame.gt.as_deref() };
                write_preview(&out, &opts.dataset, &frame.seq, f, &p, &detection, &opts.candidates)?;
            }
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
    let sheets = if opts.previews { write_contact_sheets(&out, &opts.sequences)? } else { Vec::new() };
    let report = CandidateReport::new(&opts.candidates, (objects.frames > 0).then_some(objects), sheets);
    write_report(&out, metrics.as_ref(), Some(&report), &info)?;
    Ok((metrics, info))
}

/// Finds and writes a frame's OOD candidates (`candidates/<frame>.json`, before the frame's
/// prediction and OOD map, so a complete frame has them); `camera` is `P2 @ [Tr; 0 0 0 1]`
/// and the image size. Shared by `proood infer` and the pipeline's score stage.
#[allow(clippy::too_many_arguments)]
pub fn write_candidates(
    out: &OutputLayout,
    dataset: &Dataset,
    seq: &str,
    frame: u32,
    pred: &[u8],
    scores: &[f32],
    camera: (&proood_formats::calib::Mat34, (u32, u32)),
    params: &CandidateParams,
) -> Result<Detection> {
    let id = crate::frames::frame_id(seq, frame);
    let input = CandidateInput { frame_id: &id, dataset, scores, pred, camera: Some(camera) };
    Ok(proood_labelling::detect_and_write(&out.candidates_path(seq, frame), seq, frame, &input, params)?)
}

/// What a preview picture is drawn from.
#[derive(Debug, Clone, Copy)]
pub struct PreviewFrame<'a> {
    /// Camera-2 image.
    pub image: &'a proood_formats::image::RgbImage,
    /// `P2 @ [Tr; 0 0 0 1]`.
    pub image_from_velo: &'a proood_formats::calib::Mat34,
    /// Predicted training ids.
    pub pred: &'a [u8],
    /// OOD scores.
    pub scores: &'a [f32],
    /// Ground truth (training ids), when present.
    pub gt: Option<&'a [u8]>,
}

/// Draws and writes `previews/<seq>/<frame>.png`; voxels above the candidates' threshold and
/// the frame's brightest 1 % of predicted-occupied voxels are overlaid on the camera image.
pub fn write_preview(
    out: &OutputLayout,
    dataset: &Dataset,
    seq: &str,
    frame: u32,
    p: &PreviewFrame<'_>,
    detection: &Detection,
    params: &CandidateParams,
) -> Result<()> {
    let id = crate::frames::frame_id(seq, frame);
    let input = proood_labelling::preview::PreviewInput {
        frame_id: &id,
        dataset,
        image: p.image,
        image_from_velo: p.image_from_velo,
        pred: p.pred,
        scores: p.scores,
        gt: p.gt,
        candidates: &detection.candidates,
        overlay_threshold: params.threshold,
    };
    let img = proood_labelling::preview::render(&input)?;
    proood_labelling::preview::write_preview(&out.preview_path(seq, frame), &img)?;
    Ok(())
}

/// Writes the contact sheet of every sequence that has previews; returns their paths
/// relative to the output root (`previews/<seq>/contact-sheet.png`).
pub fn write_contact_sheets(out: &OutputLayout, sequences: &[String]) -> Result<Vec<String>> {
    let mut made = Vec::new();
    for seq in sequences {
        let dir = out.preview_dir(seq);
        if dir.is_dir() {
            proood_labelling::sheet::write_contact_sheet(&dir)?;
            made.push(format!("previews/{seq}/{}", proood_labelling::sheet::SHEET_NAME));
        }
    }
    Ok(made)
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
