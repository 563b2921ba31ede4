//! The ablations of the paper's Tables (components and scores), on any KITTI-layout dataset:
//! train each module combination with the same budget, then evaluate every checkpoint on the
//! test sequences, computing every OOD score from one forward pass per frame.
//!
//! Component rows follow the paper: baseline, +PBCL, +PBCL+PGSI, +PBCL+PGSI+PGTM (= ProOOD).
//! Score rows (on the full model): MSP ("Postpro"), energy, entropy, ASS, EchoOOD.
//! A checkpoint whose training record says it is complete is reused, so an interrupted
//! ablation continues where it stopped.

use crate::frames::{frame_inputs, load_frame};
use crate::infer::to_f32_vec;
use crate::train::{TrainOptions, TrainRecord, record_path, train};
use crate::{EngineError, Result};
use proood_formats::sequence::SequenceReader;
use proood_metrics::{OodAccumulator, OodMetrics, RunConfig, SpillConfig, SscAccumulator, SscMetrics};
use proood_model::score::score;
use proood_model::{ModuleSwitches, ProoodModel, ScoreMethod, ScoreOptions};
use serde::Serialize;
use std::path::PathBuf;
use tch::{Device, Kind};

/// The component rows: (name, switches).
pub const COMPONENT_ROWS: [(&str, ModuleSwitches); 4] = [
    ("baseline", ModuleSwitches { pgsi: false, pgtm: false, pbcl: false }),
    ("+PBCL", ModuleSwitches { pgsi: false, pgtm: false, pbcl: true }),
    ("+PBCL +PGSI", ModuleSwitches { pgsi: true, pgtm: false, pbcl: true }),
    ("+PBCL +PGSI +PGTM (ProOOD)", ModuleSwitches { pgsi: true, pgtm: true, pbcl: true }),
];

/// The score rows, in the paper's order.
pub const SCORE_ROWS: [ScoreMethod; 5] = [ScoreMethod::Msp, ScoreMethod::Energy, ScoreMethod::Entropy, ScoreMethod::Ass, ScoreMethod::Echo];

/// What to ablate.
#[derive(Debug, Clone)]
pub struct AblateOptions {
    /// Training options shared by every row (`config.modules` and `out` are set per row).
    pub train: TrainOptions,
    /// Test sequences (with ground truth and anomalies).
    pub test_sequences: Vec<String>,
    /// Where the checkpoints and the tables go.
    pub out_dir: PathBuf,
}

/// One evaluated checkpoint.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Row name.
    pub name: String,
    /// Checkpoint.
    pub checkpoint: String,
    /// Training seconds.
    pub train_seconds: f64,
    /// SSC metrics.
    pub ssc: SscMetrics,
    /// OOD metrics per score method.
    pub ood: Vec<(String, OodMetrics)>,
}

/// Both tables' data.
#[derive(Debug, Clone, Serialize)]
pub struct Ablation {
    /// One per component row.
    pub rows: Vec<Evaluation>,
    /// Steps per row.
    pub steps: usize,
    /// Test frames.
    pub test_frames: usize,
}

fn slug(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect::<String>().trim_matches('-').replace("--", "-")
}

/// Evaluates a checkpoint with every score method of `methods` on `sequences`.
pub fn evaluate(opts: &AblateOptions, ckpt: &std::path::Path, methods: &[ScoreMethod]) -> Result<(SscMetrics, Vec<(String, OodMetrics)>, usize)> {
    let d = &opts.train.dataset;
    let model = ProoodModel::load(ckpt, opts.train.device)?;
    let config = RunConfig::for_dataset(d, &[0.8, 1.0, 1.2], false)?;
    let mut ssc = SscAccumulator::new(config.ssc.clone())?;
    let mut ood: Vec<OodAccumulator> = methods.iter().map(|_| OodAccumulator::new(config.ood.clone(), SpillConfig::default())).collect::<std::result::Result<_, _>>()?;
    let sopts = ScoreOptions::default();
    let mut frames = 0;
    for s in &opts.test_sequences {
        let r = SequenceReader::open(&opts.train.data, d, s)?;
        for &f in r.frames() {
            let frame = load_frame(&r, f, true)?;
            let Some(gt) = &frame.gt else { continue };
            let id = frame.id();
            let out = model.forward(&frame_inputs(&frame, model.device())?)?;
            let logits = &out.backbone.logits;
            let pred = tch::no_grad(|| logits.argmax(0, false).to_kind(Kind::Uint8).to_device(Device::Cpu).contiguous().view([-1]));
            let pred = Vec::<u8>::try_from(&pred)?;
            ssc.add_frame(&id, d.grid.dims, gt, &pred)?;
            let protos = model.prototypes().for_scoring();
            for (m, acc) in methods.iter().zip(ood.iter_mut()) {
                let sc = tch::no_grad(|| score(*m, logits, Some(&out.backbone.features), Some(&protos), &sopts))?;
                acc.add_frame(&id, d.grid.dims, gt, &to_f32_vec(&sc)?)?;
            }
            frames += 1;
        }
    }
    let ood = methods.iter().zip(ood.iter()).map(|(m, a)| Ok((m.name().to_owned(), a.finish()?))).collect::<Result<Vec<_>>>()?;
    Ok((ssc.metrics(), ood, frames))
}

/// Trains (or reuses) and evaluates every component row.
pub fn ablate(opts: &AblateOptions, log: &mut dyn FnMut(&str)) -> Result<Ablation> {
    std::fs::create_dir_all(&opts.out_dir).map_err(|e| EngineError::Io { path: opts.out_dir.clone(), source: e })?;
    let mut rows = Vec::new();
    let mut test_frames = 0;
    for (i, (name, switches)) in COMPONENT_ROWS.iter().enumerate() {
        let ckpt = opts.out_dir.join(format!("{}.safetensors", slug(name)));
        let done = std::fs::read_to_string(record_path(&ckpt))
            .ok()
            .and_then(|t| serde_json::from_str::<TrainRecord>(&t).ok())
            .filter(|r| r.step >= opts.train.steps && ckpt.is_file());
        let record = match done {
            Some(r) => {
                log(&format!("[{}/{}] {name}: reusing {}", i + 1, COMPONENT_ROWS.len(), ckpt.display()));
                r
            }
            None => {
                log(&format!("[{}/{}] {name}: training {} steps -> {}", i + 1, COMPONENT_ROWS.len(), opts.train.steps, ckpt.display()));
                let mut t = opts.train.clone();
                t.config.modules = *switches;
                t.out = ckpt.clone();
                t.resume = if ckpt.is_file() && record_path(&ckpt).is_file() { Some(ckpt.clone()) } else { None };
                train(&t, &mut |_, _| {}, &mut |_| {})?
            }
        };
        let full = i + 1 == COMPONENT_ROWS.len();
        let methods: Vec<ScoreMethod> = if full { SCORE_ROWS.to_vec() } else { vec![ScoreMethod::Echo] };
        log(&format!("[{}/{}] {name}: evaluating on {}", i + 1, COMPONENT_ROWS.len(), opts.test_sequences.join(",")));
        let (ssc, ood, frames) = evaluate(opts, &ckpt, &methods)?;
        test_frames = frames;
        rows.push(Evaluation { name: (*name).to_owned(), checkpoint: ckpt.display().to_string(), train_seconds: record.seconds, ssc, ood });
    }
    Ok(Ablation { rows, steps: opts.train.steps, test_frames })
}

/// Evaluates one existing checkpoint with every score row (no training): the score table of
/// a given model, e.g. the shipped one at full resolution.
pub fn score_checkpoint(opts: &AblateOptions, ckpt: &std::path::Path, name: &str) -> Result<Ablation> {
    let (ssc, ood, frames) = evaluate(opts, ckpt, &SCORE_ROWS)?;
    let record = std::fs::read_to_string(record_path(ckpt)).ok().and_then(|t| serde_json::from_str::<TrainRecord>(&t).ok());
    let (seconds, steps) = record.map_or((f64::NAN, 0), |r| (r.seconds, r.step));
    let row = Evaluation { name: name.to_owned(), checkpoint: ckpt.display().to_string(), train_seconds: seconds, ssc, ood };
    Ok(Ablation { rows: vec![row], steps, test_frames: frames })
}

/// The two tables in Markdown, laid out like the paper's.
pub fn render(a: &Ablation) -> String {
    let p = |v: Option<f64>| v.map(|x| format!("{:.2}", 100.0 * x)).unwrap_or_else(|| "n/a".into());
    let mut s = format!("Ablations: {} training steps per row, {} test frames.\n\n", a.steps, a.test_frames);
    s.push_str("### Components\n\n| | IoU | mIoU | tail mIoU | EchoOOD AuROC |\n|---|---:|---:|---:|---:|\n");
    for r in &a.rows {
        let echo = r.ood.iter().find(|(m, _)| m == "echo").map(|(_, o)| o.auroc);
        s.push_str(&format!("| {} | {} | {} | {} | {} |\n", r.name, p(Some(r.ssc.iou)), p(Some(r.ssc.miou)), p(r.ssc.tail_miou), p(echo.flatten())));
    }
    if let Some(full) = a.rows.last() {
        for (proto, label) in [("standard", "standard"), ("released", "released")] {
            // The radii actually used, by name in metres: at coarse grids they differ from
            // the requested 0.8 / 1.0 / 1.2 m (0.4 m voxels: 2, 3, 4 voxels = 0.8, 1.2, 1.6 m).
            let radii: Vec<String> = full.ood.first().map(|(_, o)| o.auprc_r_standard.iter().map(|(n, _)| format!(" AuPRC_r {n} m |")).collect()).unwrap_or_default();
            s.push_str(&format!(
                "\n### Scores on {} (AuPRC_r {label} protocol)\n\n| score |{} AuROC |\n|---|{}---:|\n",
                full.name,
                radii.concat(),
                "---:|".repeat(radii.len())
            ));
            for (m, o) in &full.ood {
                let t = if proto == "standard" { &o.auprc_r_standard } else { &o.auprc_r_released };
                let cells: String = t.iter().map(|(_, v)| format!(" {} |", p(*v))).collect();
                let label = match m.as_str() {
                    "msp" => "MSP (Postpro)",
                    "energy" => "Energy",
                    "entropy" => "Entropy",
                    "ass" => "ASS (OccOoD)",
                    "echo" => "EchoOOD",
                    other => other,
                };
                s.push_str(&format!("| {label} |{cells} {} |\n", p(o.auroc)));
            }
        }
    }
    s
}
