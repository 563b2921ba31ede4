//! The ablations of the paper's Tables (components and scores), on any KITTI-layout dataset:
//! train each module combination with the same budget, then evaluate every checkpoint on the
//! test sequences, computing every OOD score from one forward pass per frame.
//!
//! Component rows follow the paper: baseline, +PBCL, +PBCL+PGSI, +PBCL+PGSI+PGTM (= ProOOD).
//! Score rows (on the full model): MSP ("Postpro"), energy, entropy, ASS, EchoOOD, and EchoOOD
//! with the paper's form of its logit cue (Eq. 15, `class-mean`) beside the released one.
//! With several seeds every row is trained once per seed (`seed-<s>/`), each seed's tables are
//! printed, then the mean with the range over the seeds and, per score, in how many seeds it
//! has the best AuPRC_r at the smallest radius.
//! A checkpoint whose training record says it is complete is reused, so an interrupted
//! ablation continues where it stopped.

use crate::frames::{frame_inputs, load_frame, to_f32_vec};
use crate::train::{TrainOptions, TrainRecord, record_path, train};
use crate::{Result, TrainError};
use proood_formats::sequence::SequenceReader;
use proood_metrics::{
    OodAccumulator, OodMetrics, RunConfig, SpillConfig, SscAccumulator, SscMetrics,
};
use proood_model::score::{DEMO_DEPTH_CONFLICT, ScoreInputs, predicted_classes, score_frame};
use proood_model::{
    CueNorm, LogitCue, ModuleSwitches, ProoodModel, ScoreMethod, ScoreOptions, Unseen,
};
use serde::Serialize;
use std::path::PathBuf;
use tch::{Device, Kind};

mod tables;

pub use tables::render;

/// The component rows: (name, switches).
pub const COMPONENT_ROWS: [(&str, ModuleSwitches); 4] = [
    (
        "baseline",
        ModuleSwitches {
            pgsi: false,
            pgtm: false,
            pbcl: false,
        },
    ),
    (
        "+PBCL",
        ModuleSwitches {
            pgsi: false,
            pgtm: false,
            pbcl: true,
        },
    ),
    (
        "+PBCL +PGSI",
        ModuleSwitches {
            pgsi: true,
            pgtm: false,
            pbcl: true,
        },
    ),
    (
        "+PBCL +PGSI +PGTM (ProOOD)",
        ModuleSwitches {
            pgsi: true,
            pgtm: true,
            pbcl: true,
        },
    ),
];

/// One score row: its key in `ablation.json`, its label in the tables, the score method and
/// the options it is computed under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScoreRow {
    /// Key in the JSON (`ood[i][0]`).
    pub key: &'static str,
    /// Label in the Markdown tables.
    pub label: &'static str,
    /// The score (EchoOOD, one of its cues alone, or a baseline).
    pub method: ScoreMethod,
    /// EchoOOD's local logit cue (ignored by the baselines).
    pub logit_cue: LogitCue,
    /// EchoOOD's cue normalisation (ignored by the baselines).
    pub cue_norm: CueNorm,
    /// The rule for voxels the camera did not see (`ScoreOptions::unseen`, default margin).
    pub unseen: Unseen,
    /// The depth-conflict rule's depth points (`ScoreOptions::depth_conflict`, default
    /// height; 0 = off).
    pub depth_conflict: u8,
}

impl ScoreRow {
    /// The score options of this row, its method alone.
    pub fn options(&self) -> ScoreOptions {
        ScoreOptions {
            methods: vec![self.method],
            logit_cue: self.logit_cue,
            cue_norm: self.cue_norm,
            unseen: self.unseen,
            depth_conflict: self.depth_conflict,
            ..ScoreOptions::default()
        }
    }
}

const fn row(key: &'static str, label: &'static str, method: ScoreMethod) -> ScoreRow {
    ScoreRow {
        key,
        label,
        method,
        logit_cue: LogitCue::Voxel,
        cue_norm: CueNorm::Released,
        unseen: Unseen::Keep,
        depth_conflict: 0,
    }
}

const fn echo_row(
    key: &'static str,
    label: &'static str,
    logit_cue: LogitCue,
    cue_norm: CueNorm,
) -> ScoreRow {
    ScoreRow {
        key,
        label,
        method: ScoreMethod::Echo,
        logit_cue,
        cue_norm,
        unseen: Unseen::Keep,
        depth_conflict: 0,
    }
}

/// The score rows, in the paper's order, then EchoOOD with the paper's logit cue, then
/// EchoOOD as the paper writes it (that cue and the paper's per-scene normalisation), then
/// each cue of EchoOOD as released alone (the fusion's empty-voxel rule applied to it), then
/// EchoOOD with the paper's logit cue and the voxels the camera did not see floored (`unseen =
/// "floor"`, not the paper's), then the demo's form: the same with the depth conflicts
/// occupied (`depth_conflict = 5`, not the paper's).
pub const SCORE_ROWS: [ScoreRow; 12] = [
    row("msp", "MSP (Postpro)", ScoreMethod::Msp),
    row("energy", "Energy", ScoreMethod::Energy),
    row("entropy", "Entropy", ScoreMethod::Entropy),
    row("ass", "ASS (OccOoD)", ScoreMethod::Ass),
    echo_row("echo", "EchoOOD", LogitCue::Voxel, CueNorm::Released),
    echo_row(
        "echo-class-mean",
        "EchoOOD, paper's logit cue (class-mean)",
        LogitCue::ClassMean,
        CueNorm::Released,
    ),
    echo_row(
        "echo-paper",
        "EchoOOD, paper's form (class-mean cue, scene normalisation)",
        LogitCue::ClassMean,
        CueNorm::Scene,
    ),
    row(
        "echo-global",
        "EchoOOD's global prototype cue alone",
        ScoreMethod::EchoGlobal,
    ),
    row(
        "echo-local-proto",
        "EchoOOD's local prototype cue alone",
        ScoreMethod::EchoLocalProto,
    ),
    row(
        "echo-local-logit",
        "EchoOOD's local logit cue alone",
        ScoreMethod::EchoLocalLogit,
    ),
    ScoreRow {
        unseen: Unseen::Floor,
        ..echo_row(
            "echo-class-mean-floor",
            "EchoOOD, class-mean cue, unseen voxels floored",
            LogitCue::ClassMean,
            CueNorm::Released,
        )
    },
    ScoreRow {
        unseen: Unseen::Floor,
        depth_conflict: DEMO_DEPTH_CONFLICT,
        ..echo_row(
            "echo-class-mean-floor-conflict",
            "EchoOOD, class-mean cue, unseen floored, depth conflicts occupied (the demo's)",
            LogitCue::ClassMean,
            CueNorm::Released,
        )
    },
];

/// The row the component table reports (EchoOOD as released).
const ECHO: ScoreRow = SCORE_ROWS[4];

fn label_of(key: &str) -> &str {
    SCORE_ROWS
        .iter()
        .find(|r| r.key == key)
        .map_or(key, |r| r.label)
}

/// What to ablate.
#[derive(Debug, Clone)]
pub struct AblateOptions {
    /// Training options shared by every row (`config.modules` and `out` are set per row).
    pub train: TrainOptions,
    /// Test sequences (with ground truth and anomalies).
    pub test_sequences: Vec<String>,
    /// Where the checkpoints and the tables go.
    pub out_dir: PathBuf,
    /// Seeds; each row is trained once per seed (`train.seed` is replaced). With more than
    /// one, seed `s` trains into `out_dir/seed-<s>/`.
    pub seeds: Vec<u64>,
}

/// One evaluated checkpoint.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Row name.
    pub name: String,
    /// Training seed (from the training record; `None` when it has none).
    pub seed: Option<u64>,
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
    /// One per component row and seed, seed by seed.
    pub rows: Vec<Evaluation>,
    /// Steps per row.
    pub steps: usize,
    /// Test frames.
    pub test_frames: usize,
}

fn slug(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect::<String>()
        .trim_matches('-')
        .replace("--", "-")
}

/// A checkpoint's SSC metrics, its OOD metrics per score row (by key) and the frames evaluated.
pub type Scored = (SscMetrics, Vec<(String, OodMetrics)>, usize);

/// The rows grouped by their options less the method: each group is scored by one
/// [`score_frame`] call a frame (EchoOOD's components computed once for the fused score and
/// its cues alone). Returns (options with the group's methods, the rows' indices).
fn groups(rows: &[ScoreRow]) -> Vec<(ScoreOptions, Vec<usize>)> {
    let mut groups: Vec<(ScoreOptions, Vec<usize>)> = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let o = r.options();
        match groups.iter_mut().find(|(g, _)| {
            ScoreOptions {
                methods: o.methods.clone(),
                ..g.clone()
            } == o
                && !g.methods.contains(&r.method)
        }) {
            Some((g, members)) => {
                g.methods.push(r.method);
                members.push(i);
            }
            None => groups.push((o, vec![i])),
        }
    }
    groups
}

/// Evaluates a checkpoint with every score row of `methods` on the test sequences.
pub fn evaluate(
    opts: &AblateOptions,
    ckpt: &std::path::Path,
    methods: &[ScoreRow],
) -> Result<Scored> {
    let d = &opts.train.dataset;
    let model = ProoodModel::load(ckpt, opts.train.device)?;
    let config = RunConfig::for_dataset(d, &[0.8, 1.0, 1.2], false)?;
    let mut ssc = SscAccumulator::new(config.ssc.clone())?;
    let mut ood: Vec<OodAccumulator> = methods
        .iter()
        .map(|_| OodAccumulator::new(config.ood.clone(), SpillConfig::default()))
        .collect::<std::result::Result<_, _>>()?;
    let groups = groups(methods);
    let protos = model.prototypes().for_scoring();
    let voxel_size = model.config().voxel_size;
    let mut frames = 0;
    for s in &opts.test_sequences {
        let r = SequenceReader::open(&opts.train.data, d, s)?;
        for &f in r.frames() {
            let frame = load_frame(&r, f, true)?;
            let Some(gt) = &frame.gt else { continue };
            let id = frame.id();
            let inputs = frame_inputs(&frame, model.device())?;
            let out = model.forward(&inputs)?;
            let seen = if groups.iter().any(|(o, _)| o.needs_seen()) {
                Some(
                    model
                        .lift()
                        .seen_space(&inputs, proood_model::seen::DEFAULT_MARGIN)?,
                )
            } else {
                None
            };
            let hits = match (
                &out.lift.label_hits,
                groups.iter().any(|(o, _)| o.needs_hits()),
            ) {
                (_, false) => None,
                (Some(h), true) => Some(h.shallow_clone()),
                (None, true) => Some(model.lift().label_hit_counts(&inputs)?),
            };
            let logits = &out.backbone.logits;
            let classes = tch::no_grad(|| predicted_classes(logits));
            let pred = Vec::<u8>::try_from(
                &classes
                    .to_kind(Kind::Uint8)
                    .to_device(Device::Cpu)
                    .contiguous()
                    .view([-1]),
            )?;
            ssc.add_frame(&id, d.grid.dims, gt, &pred)?;
            for (options, members) in &groups {
                let inputs = ScoreInputs {
                    logits,
                    classes: None,
                    features: Some(&out.backbone.features),
                    prototypes: Some(&protos),
                    hits: hits.as_ref(),
                    seen: seen.as_ref(),
                    voxel_size,
                };
                let scored = score_frame(&inputs, options)?;
                for (&row, (_, s)) in members.iter().zip(&scored.scores) {
                    ood[row].add_frame(&id, d.grid.dims, gt, &to_f32_vec(s)?)?;
                }
            }
            frames += 1;
        }
    }
    let ood = methods
        .iter()
        .zip(ood.iter())
        .map(|(m, a)| Ok((m.key.to_owned(), a.finish()?)))
        .collect::<Result<Vec<_>>>()?;
    Ok((ssc.metrics(), ood, frames))
}

/// Trains (or reuses) and evaluates every component row, for every seed.
pub fn ablate(opts: &AblateOptions, log: &mut dyn FnMut(&str)) -> Result<Ablation> {
    let seeds = if opts.seeds.is_empty() {
        vec![opts.train.seed]
    } else {
        opts.seeds.clone()
    };
    let mut rows = Vec::new();
    let mut test_frames = 0;
    let total = COMPONENT_ROWS.len() * seeds.len();
    for (si, &seed) in seeds.iter().enumerate() {
        let dir = if seeds.len() == 1 {
            opts.out_dir.clone()
        } else {
            opts.out_dir.join(format!("seed-{seed}"))
        };
        std::fs::create_dir_all(&dir).map_err(|e| TrainError::Io {
            path: dir.clone(),
            source: e,
        })?;
        for (i, (name, switches)) in COMPONENT_ROWS.iter().enumerate() {
            let n = si * COMPONENT_ROWS.len() + i + 1;
            let tag = if seeds.len() == 1 {
                format!("[{n}/{total}] {name}")
            } else {
                format!("[{n}/{total}] seed {seed}, {name}")
            };
            let ckpt = dir.join(format!("{}.safetensors", slug(name)));
            // A checkpoint of this seed is reused when complete and continued when not; one of
            // another seed is trained over.
            let earlier = std::fs::read_to_string(record_path(&ckpt))
                .ok()
                .and_then(|t| serde_json::from_str::<TrainRecord>(&t).ok())
                .filter(|r| r.seed == seed && ckpt.is_file());
            let record = match earlier {
                Some(r) if r.step >= opts.train.steps => {
                    log(&format!("{tag}: reusing {}", ckpt.display()));
                    r
                }
                _ => {
                    log(&format!(
                        "{tag}: training {} steps -> {}",
                        opts.train.steps,
                        ckpt.display()
                    ));
                    let mut t = opts.train.clone();
                    t.seed = seed;
                    t.config.modules = *switches;
                    t.out = ckpt.clone();
                    t.resume = earlier.is_some().then(|| ckpt.clone());
                    train(&t, &mut |_, _| {}, &mut |_| {})?
                }
            };
            let full = i + 1 == COMPONENT_ROWS.len();
            let methods: Vec<ScoreRow> = if full {
                SCORE_ROWS.to_vec()
            } else {
                vec![ECHO]
            };
            log(&format!(
                "{tag}: evaluating on {}",
                opts.test_sequences.join(",")
            ));
            let (ssc, ood, frames) = evaluate(opts, &ckpt, &methods)?;
            test_frames = frames;
            rows.push(Evaluation {
                name: (*name).to_owned(),
                seed: Some(seed),
                checkpoint: ckpt.display().to_string(),
                train_seconds: record.seconds,
                ssc,
                ood,
            });
        }
    }
    Ok(Ablation {
        rows,
        steps: opts.train.steps,
        test_frames,
    })
}

/// Evaluates one existing checkpoint with every score row (no training): the score table of
/// a given model, e.g. the shipped one at full resolution.
pub fn score_checkpoint(
    opts: &AblateOptions,
    ckpt: &std::path::Path,
    name: &str,
) -> Result<Ablation> {
    let (ssc, ood, frames) = evaluate(opts, ckpt, &SCORE_ROWS)?;
    let record = std::fs::read_to_string(record_path(ckpt))
        .ok()
        .and_then(|t| serde_json::from_str::<TrainRecord>(&t).ok());
    let (seconds, steps, seed) =
        record.map_or((f64::NAN, 0, None), |r| (r.seconds, r.step, Some(r.seed)));
    let row = Evaluation {
        name: name.to_owned(),
        seed,
        checkpoint: ckpt.display().to_string(),
        train_seconds: seconds,
        ssc,
        ood,
    };
    Ok(Ablation {
        rows: vec![row],
        steps,
        test_frames: frames,
    })
}
