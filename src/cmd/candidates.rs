//! `proood candidates`: the OOD candidate objects of an existing output folder
//! (`sequences/<seq>/candidates/<frame>.json`, as `proood infer` and `proood run` write
//! them), with their object-level evaluation when the dataset has ground truth. Also the
//! output-folder readers shared by `proood calibrate` and `proood preview`.

use anyhow::{Context, Result, bail};
use proood_formats::dataset::Dataset;
use proood_formats::layout::list_numbered;
use proood_formats::npy::NpyFile;
use proood_formats::sequence::SequenceReader;
use proood_labelling::{CandidateInput, CandidateParams, ObjectCounts, evaluate_frame};
use proood_outputs::OutputLayout;
use std::path::{Path, PathBuf};

/// Arguments of `proood candidates`.
#[derive(Debug, clap::Args)]
pub struct CandidatesArgs {
    /// Dataset root (KITTI layout or .mcap): images, calibration, ground truth.
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder of a run: sequences/<seq>/predictions/<frame>.label and ood/<frame>.npy.
    #[arg(long)]
    pub pred: PathBuf,
    /// Dataset descriptor (default: DATA/dataset.toml when present, else semantic-kitti).
    #[arg(long)]
    pub dataset: Option<String>,
    /// Only these sequences (default: every sequence of the output folder).
    #[arg(long)]
    pub sequences: Option<String>,
    /// Candidate voxels have a score above this (`preview`: for frames without a candidates file).
    #[arg(long, default_value_t = proood_labelling::DEFAULT_THRESHOLD)]
    pub threshold: f32,
    /// Smallest candidate, voxels (26-connected; `preview`: for frames without a candidates file).
    #[arg(long, default_value_t = proood_labelling::DEFAULT_MIN_VOXELS)]
    pub min_voxels: usize,
}

/// Checked candidate parameters of the command line.
pub fn params(threshold: f32, min_voxels: usize) -> Result<CandidateParams> {
    if !threshold.is_finite() {
        bail!("--threshold {threshold}: give a finite score threshold (see `proood calibrate`)");
    }
    if min_voxels == 0 {
        bail!("--min-voxels 0: give at least 1");
    }
    Ok(CandidateParams {
        threshold,
        min_voxels,
    })
}

/// The sequences of an output folder that have OOD maps (`--sequences` filters).
pub fn output_sequences(pred: &Path, only: Option<&str>) -> Result<Vec<String>> {
    let root = pred.join("sequences");
    let list = match only {
        Some(s) => super::parse_list(s),
        None => {
            let mut v = Vec::new();
            for e in std::fs::read_dir(&root).with_context(|| format!("reading the output folder: {} (give --pred OUT of `proood infer` or `proood run`)", root.display()))? {
                let e = e.with_context(|| root.display().to_string())?;
                if e.path().join("ood").is_dir() {
                    v.push(e.file_name().to_string_lossy().into_owned());
                }
            }
            v.sort();
            v
        }
    };
    if list.is_empty() {
        bail!(
            "{}: no sequence with OOD maps (expected <seq>/ood/<frame>.npy)",
            root.display()
        );
    }
    Ok(list)
}

/// Frames of a sequence that have both a prediction and an OOD map.
pub fn output_frames(out: &OutputLayout, seq: &str) -> Result<Vec<u32>> {
    let dir = out.root().join("sequences").join(seq).join("ood");
    let frames: Vec<u32> = list_numbered(&dir, ".npy")
        .with_context(|| format!("sequence {seq}: listing OOD maps"))?
        .into_iter()
        .filter(|&f| out.prediction_path(seq, f).is_file())
        .collect();
    if frames.is_empty() {
        bail!(
            "{}: no frame with both predictions/<frame>.label and ood/<frame>.npy",
            dir.display()
        );
    }
    Ok(frames)
}

/// A frame's prediction (training ids) and OOD scores, checked against the dataset grid.
pub fn read_outputs(
    out: &OutputLayout,
    dataset: &Dataset,
    seq: &str,
    frame: u32,
) -> Result<(Vec<u8>, Vec<f32>)> {
    let dims = dataset.grid.dims;
    let n = dataset.grid.len();
    let ood = out.ood_path(seq, frame);
    let npy = NpyFile::open(&ood)?;
    npy.expect_shape(&dims).with_context(|| {
        format!(
            "{}: OOD map of the wrong grid (dataset {} has {})",
            ood.display(),
            dataset.name,
            dataset.grid.dims_string()
        )
    })?;
    let scores = npy.to_f32()?;
    let label = out.prediction_path(seq, frame);
    let raw = proood_formats::voxels::read_label(&label, n)?;
    let mut pred = Vec::with_capacity(n);
    for (i, &r) in raw.iter().enumerate() {
        match dataset.try_raw_to_train(r) {
            Some(t) => pred.push(t),
            None => bail!(
                "{}: voxel {i} has raw id {r}, which dataset {} does not map",
                label.display(),
                dataset.name
            ),
        }
    }
    Ok((pred, scores))
}

/// A sequence's camera: `P2 @ [Tr; 0 0 0 1]` and the image size of its first frame.
pub fn camera(reader: &SequenceReader) -> Result<(proood_formats::calib::Mat34, (u32, u32))> {
    let first = *reader
        .frames()
        .first()
        .with_context(|| format!("sequence {}: no image", reader.name()))?;
    let img = reader.image(first)?;
    Ok((reader.calib().cam2_from_velo(), (img.width, img.height)))
}

/// Writes the candidates of every frame and prints a summary.
pub fn run(args: CandidatesArgs) -> Result<()> {
    let dataset = super::eval::resolve_dataset(args.dataset.as_deref(), &args.data)?;
    let p = params(args.threshold, args.min_voxels)?;
    let out = OutputLayout::new(&args.pred);
    let mut objects = ObjectCounts::default();
    let (mut frames_total, mut cands_total) = (0usize, 0usize);
    for seq in output_sequences(&args.pred, args.sequences.as_deref())? {
        let reader = SequenceReader::open(&args.data, &dataset, &seq)
            .with_context(|| format!("--data {}: sequence {seq}", args.data.display()))?;
        let (cam, size) = camera(&reader)?;
        let frames = output_frames(&out, &seq)?;
        let mut n = 0;
        for &f in &frames {
            let id = proood_outputs::frame_id(&seq, f);
            let (pred, scores) = read_outputs(&out, &dataset, &seq, f)?;
            let input = CandidateInput {
                frame_id: &id,
                dataset: &dataset,
                scores: &scores,
                pred: &pred,
                camera: Some((&cam, size)),
            };
            let det = proood_labelling::detect_and_write(
                &out.candidates_path(&seq, f),
                &seq,
                f,
                &input,
                &p,
            )?;
            if let Some(gt) = reader.gt(f)? {
                objects.merge(&evaluate_frame(&dataset, &id, &gt, &det)?);
            }
            n += det.candidates.len();
        }
        println!(
            "sequence {seq}: {} frames, {n} candidates -> {}/sequences/{seq}/candidates/",
            frames.len(),
            args.pred.display()
        );
        frames_total += frames.len();
        cands_total += n;
    }
    println!(
        "{frames_total} frames, {cands_total} candidates (score > {}, >= {} voxels)",
        p.threshold, p.min_voxels
    );
    if objects.frames > 0 {
        let f = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |x| format!("{x:.3}"));
        println!(
            "object level over {} frames with ground truth: recall {} ({} of {} GT objects), {} false positives per frame ({} of {} candidates)",
            objects.frames,
            f(objects.recall()),
            objects.gt_recalled,
            objects.gt_objects,
            f(objects.fp_per_frame()),
            objects.false_positives,
            objects.candidates
        );
    }
    Ok(())
}
