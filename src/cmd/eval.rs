//! `proood eval`: SSC and OOD metrics of a prediction folder against ground truth, frame by
//! frame in bounded memory, or the exact merge of per-shard accumulator state files.

use anyhow::{Context, Result, bail};
use proood_formats::dataset::Dataset;
use proood_formats::layout::{KittiLayout, frame_name, list_numbered};
use proood_formats::npy::NpyFile;
use proood_formats::packed::{PackedDataset, is_packed};
use proood_formats::sequence::{SequenceReader, read_gt};
use proood_formats::voxels::read_label;
use proood_metrics::{
    FrameInput, RunAccumulator, RunConfig, RunMetrics, SpillConfig, SscAccumulator, render_markdown,
};
use proood_outputs::OutputLayout;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Arguments of `proood eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Ground-truth dataset root (labels/<seq>/<frame>_1_1.npy, or sequences/<seq>/voxels/*.label + .invalid),
    /// or a packed dataset (`proood mcap pack`, a .mcap file).
    #[arg(long, required_unless_present = "merge")]
    pub gt: Option<PathBuf>,
    /// Prediction root: sequences/<seq>/predictions/<frame>.label (raw ids) and optional ood/<frame>.npy.
    #[arg(long, required_unless_present = "merge")]
    pub pred: Option<PathBuf>,
    /// Dataset descriptor: a built-in name or a .toml. Default: GT/dataset.toml when present
    /// (written by `proood synth`), else semantic-kitti.
    #[arg(long)]
    pub dataset: Option<String>,
    /// Only these sequences (default: every sequence of the prediction folder).
    #[arg(long)]
    pub sequences: Option<String>,
    /// AuPRC_r tolerance radii in metres, scaled to voxels by the grid's voxel size.
    #[arg(long, default_value = "0.8,1.0,1.2")]
    pub radii_m: String,
    /// Write the metrics as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the Markdown tables here (they are always printed).
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Save the accumulator state, to merge shards later with --merge.
    #[arg(long)]
    pub save_state: Option<PathBuf>,
    /// Merge these accumulator state files (from --save-state or a pipeline run) exactly.
    #[arg(long, num_args = 1.., conflicts_with_all = ["gt", "pred", "sequences"])]
    pub merge: Vec<PathBuf>,
    /// Directory for the sorted score runs spilled to disk (default: the system temp dir).
    #[arg(long)]
    pub spill_dir: Option<PathBuf>,
    /// Memory for score runs before they spill to disk, MiB.
    #[arg(long, default_value_t = 256)]
    pub memory_mib: usize,
}

/// Runs the evaluation.
pub fn run(args: EvalArgs) -> Result<()> {
    let spill = SpillConfig {
        memory_budget_bytes: args.memory_mib << 20,
        dir: args.spill_dir.clone(),
        ..SpillConfig::default()
    };
    let (metrics_json, markdown) = if !args.merge.is_empty() {
        let m = merge_states(&args.merge, &spill)?;
        (serde_json::to_value(&m)?, render_markdown(&m))
    } else {
        let (Some(gt), Some(pred)) = (&args.gt, &args.pred) else {
            bail!("give --gt DIR --pred DIR, or --merge FILES")
        };
        evaluate(gt, pred, &args, &spill)?
    };
    print!("{markdown}");
    if let Some(p) = &args.markdown {
        proood_formats::atomic::write_bytes(p, markdown.as_bytes())?;
    }
    if let Some(p) = &args.json {
        proood_formats::atomic::write_bytes(
            p,
            serde_json::to_string_pretty(&metrics_json)?.as_bytes(),
        )?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// The dataset of an evaluation: `--dataset`, else `GT/dataset.toml`, else semantic-kitti.
pub fn resolve_dataset(name: Option<&str>, gt: &Path) -> Result<Dataset> {
    Ok(match name {
        Some(n) => Dataset::by_name_or_path(n)?,
        None if gt.join("dataset.toml").is_file() => Dataset::from_file(&gt.join("dataset.toml"))?,
        // A packed dataset (`proood mcap pack`) carries the folder's dataset.toml.
        None if proood_formats::packed::is_packed(gt)
            && proood_formats::packed::descriptor_text(gt)?.is_some() =>
        {
            Dataset::from_packed(gt)?
        }
        None => Dataset::builtin("semantic-kitti")?,
    })
}

/// The metric configuration of a dataset, with tolerance radii given in metres ("0.8,1.0,1.2").
pub fn run_config(dataset: &Dataset, radii_m: &str, ece: bool) -> Result<RunConfig> {
    let radii = super::parse_list(radii_m)
        .iter()
        .map(|p| {
            p.parse::<f64>()
                .with_context(|| format!("--radii-m: {p:?} is not a number of metres"))
        })
        .collect::<Result<Vec<_>>>()?;
    RunConfig::for_dataset(dataset, &radii, ece).with_context(|| {
        format!(
            "--radii-m {radii_m} at voxels of {} m",
            dataset.grid.voxel_size
        )
    })
}

fn merge_states(files: &[PathBuf], spill: &SpillConfig) -> Result<RunMetrics> {
    let mut acc: Option<RunAccumulator> = None;
    for f in files {
        let part = RunAccumulator::load(f, spill.clone())
            .with_context(|| format!("loading accumulator state {}", f.display()))?;
        match &mut acc {
            None => acc = Some(part),
            Some(a) => a
                .merge(part)
                .with_context(|| format!("merging {}", f.display()))?,
        }
    }
    let acc = acc.context("--merge needs at least one file")?;
    eprintln!(
        "merged {} state files, {} frames",
        files.len(),
        acc.frames().count()
    );
    Ok(acc.finish()?)
}

/// Where the ground truth is read from: a KITTI-layout folder (which need hold only the
/// labels), or a packed `.mcap` dataset, opened once for each evaluated sequence.
enum GtRoot {
    Dir(KittiLayout),
    Packed(PathBuf, HashMap<String, SequenceReader>),
}

impl GtRoot {
    fn open(root: &Path, dataset: &Dataset, sequences: &[String]) -> Result<GtRoot> {
        if !is_packed(root) {
            return Ok(GtRoot::Dir(KittiLayout::new(root, dataset)));
        }
        let packed = PackedDataset::open(root)?;
        let packed_sequences = packed.sequences();
        let mut readers = HashMap::new();
        for seq in sequences {
            if !packed_sequences.contains(seq) {
                bail!(
                    "{}: the packed dataset has no sequence {seq} (it has {})",
                    root.display(),
                    packed_sequences.join(", ")
                );
            }
            readers.insert(
                seq.clone(),
                SequenceReader::open_packed(packed.clone(), dataset, seq)?,
            );
        }
        Ok(GtRoot::Packed(root.to_path_buf(), readers))
    }

    /// Frame `id`'s ground truth; a frame without any is an error naming what was looked for.
    fn read(&self, dataset: &Dataset, id: &str, seq: &str, frame: u32) -> Result<Vec<u8>> {
        match self {
            GtRoot::Dir(layout) => read_gt(layout, dataset, seq, frame)?.with_context(|| {
                format!(
                    "no ground truth for frame {id}: expected {} or {}",
                    layout.label_npy_path(seq, frame, "1_1").display(),
                    layout.voxels_path(seq, frame, "label").display()
                )
            }),
            GtRoot::Packed(root, readers) => readers[seq].gt(frame)?.with_context(|| {
                format!("no ground truth for frame {id} in {}: it packs no labels or voxels for that frame", root.display())
            }),
        }
    }
}

/// One frame to evaluate.
struct FrameRef {
    seq: String,
    frame: u32,
}

fn evaluate(
    gt_root: &Path,
    pred_root: &Path,
    args: &EvalArgs,
    spill: &SpillConfig,
) -> Result<(serde_json::Value, String)> {
    let dataset = resolve_dataset(args.dataset.as_deref(), gt_root)?;
    let outputs = OutputLayout::new(pred_root);
    let pred_seq_root = pred_root.join("sequences");
    let sequences = match &args.sequences {
        Some(s) => super::parse_list(s),
        None => {
            let mut v = Vec::new();
            for e in std::fs::read_dir(&pred_seq_root)
                .with_context(|| format!("reading predictions: {}", pred_seq_root.display()))?
            {
                let e = e?;
                if e.path().join("predictions").is_dir() {
                    v.push(e.file_name().to_string_lossy().into_owned());
                }
            }
            v.sort();
            v
        }
    };
    if sequences.is_empty() {
        bail!(
            "no predictions found: expected {}/<seq>/predictions/<frame>.label",
            pred_seq_root.display()
        );
    }
    let mut frames = Vec::new();
    let mut with_ood = 0usize;
    for seq in &sequences {
        let dir = pred_seq_root.join(seq).join("predictions");
        let list = list_numbered(&dir, ".label")
            .with_context(|| format!("listing predictions of sequence {seq}"))?;
        if list.is_empty() {
            bail!("{}: no <frame>.label predictions", dir.display());
        }
        for f in list {
            if outputs.ood_path(seq, f).is_file() {
                with_ood += 1;
            }
            frames.push(FrameRef {
                seq: seq.clone(),
                frame: f,
            });
        }
    }
    let ood = match with_ood {
        0 => false,
        n if n == frames.len() => true,
        n => bail!(
            "{n} of {} frames have an OOD map under {}/<seq>/ood/: give one for every frame or none",
            frames.len(),
            pred_seq_root.display()
        ),
    };
    let gt_source = GtRoot::open(gt_root, &dataset, &sequences)?;
    let config = run_config(&dataset, &args.radii_m, false)?;
    let n = dataset.grid.len();
    let dims = dataset.grid.dims;
    let mut run_acc = if ood {
        Some(RunAccumulator::new(config.clone(), spill.clone())?)
    } else {
        None
    };
    let mut ssc_acc = if ood {
        None
    } else {
        Some(SscAccumulator::new(config.ssc.clone())?)
    };
    let started = std::time::Instant::now();
    for (i, fr) in frames.iter().enumerate() {
        let id = format!("{}/{}", fr.seq, frame_name(fr.frame));
        let gt = gt_source.read(&dataset, &id, &fr.seq, fr.frame)?;
        let pred_path = outputs.prediction_path(&fr.seq, fr.frame);
        let raw = read_label(&pred_path, n)?;
        let mut pred = Vec::with_capacity(n);
        for (v, &r) in raw.iter().enumerate() {
            match dataset.try_raw_to_train(r) {
                Some(t) if usize::from(t) < dataset.num_classes() => pred.push(t),
                _ => bail!(
                    "{}: raw label {r} at voxel {v} is not a {} class",
                    pred_path.display(),
                    dataset.name
                ),
            }
        }
        if let Some(acc) = &mut run_acc {
            let path = outputs.ood_path(&fr.seq, fr.frame);
            let f = NpyFile::open(&path)?;
            if f.shape() != dims.as_slice() && f.shape() != [n] {
                bail!(
                    "{}: OOD map of shape {:?}, expected {:?} like the ground truth",
                    path.display(),
                    f.shape(),
                    dims
                );
            }
            let scores = f.to_f32()?;
            acc.add_frame(
                &id,
                FrameInput {
                    dims,
                    gt: &gt,
                    pred: &pred,
                    scores: &scores,
                    ece: None,
                },
            )
            .with_context(|| format!("frame {id}"))?;
        } else if let Some(acc) = &mut ssc_acc {
            acc.add_frame(&id, dims, &gt, &pred)
                .with_context(|| format!("frame {id}"))?;
        }
        eprint!("\reval: {}/{} frames", i + 1, frames.len());
    }
    eprintln!(" in {:.1} s", started.elapsed().as_secs_f64());
    if let (Some(p), Some(acc)) = (&args.save_state, &run_acc) {
        acc.save(p)?;
        eprintln!("saved accumulator state {}", p.display());
    } else if args.save_state.is_some() {
        bail!("--save-state needs OOD maps (the state file holds SSC and OOD accumulators)");
    }
    if let Some(acc) = run_acc {
        let m = acc.finish()?;
        Ok((serde_json::to_value(&m)?, render_markdown(&m)))
    } else {
        let acc = ssc_acc.context("internal: no accumulator")?;
        let m = acc.metrics();
        let json = serde_json::json!({ "ssc": m, "frames": frames.len() });
        let md = format!(
            "Frames: {} (no OOD maps: SSC only)\n\n{}",
            frames.len(),
            ssc_markdown(&json)
        );
        Ok((json, md))
    }
}

fn ssc_markdown(json: &serde_json::Value) -> String {
    let ssc = &json["ssc"];
    let f = |v: &serde_json::Value| {
        v.as_f64()
            .map(|x| format!("{:.2}", 100.0 * x))
            .unwrap_or_else(|| "n/a".into())
    };
    let mut s = String::from("| IoU | mIoU | tail mIoU |\n|---:|---:|---:|\n");
    s.push_str(&format!(
        "| {} | {} | {} |\n",
        f(&ssc["iou"]),
        f(&ssc["miou"]),
        f(&ssc["tail_miou"])
    ));
    s
}
