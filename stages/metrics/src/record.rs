//! The run's MCAP recording (`[outputs] mcap = true` or `proood run --mcap FILE`), written
//! from the metrics stage: the sink already holds every frame's predictions and scores, it is
//! far from the slowest stage, and recording here leaves the score stage and every other
//! output untouched (byte-identical runs with and without a recording).
//!
//! Per frame the stage only copies the prediction (1 byte a voxel), the score map (4 bytes a
//! voxel) and the ground truth, reads the image's PNG bytes and takes the boxes of the OOD
//! candidates the stage found for the frame's evaluation (`proood-labelling`, the run's
//! `[outputs]` threshold and size; found once per frame); the per-frame metrics, the point
//! clouds, protobuf encoding and zstd level-1 compression run on the recorder's own thread
//! (`proood_mcap::BackgroundRecorder`). A recording opens at a sequence's first frame of this
//! run, so a run that computes no frame (a resumed run with nothing left, a partial report)
//! writes none.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use proood_config::{McapOutput, ResolvedPipeline};
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_labelling::Detection;
use proood_mcap::{
    BackgroundRecorder, CandidateBox, FrameRecord, McapError, RecordingInfo, frame_metrics,
};
use proood_runtime::StageError;

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

/// Frames waiting for the writer thread at most (each holds about 6 bytes a voxel).
const QUEUE: usize = 2;

/// The recordings of one run.
pub struct RunRecording {
    output: McapOutput,
    writer: Option<BackgroundRecorder>,
    opened: BTreeSet<usize>,
    metadata: BTreeMap<String, String>,
    attachments: Vec<(String, String, Vec<u8>)>,
}

fn mcap_err(e: McapError) -> StageError {
    fatal(format!("MCAP recording: {e}"))
}

/// The boxes of a frame's candidates as the recording draws them.
fn candidate_boxes(detection: &Detection) -> Vec<CandidateBox> {
    detection
        .candidates
        .iter()
        .map(|c| CandidateBox {
            id: c.id,
            min: c.box_m.min,
            max: c.box_m.max,
            label: format!(
                "#{} {} max {:.2}, {} voxels",
                c.id, c.class_name, c.max_score, c.voxels
            ),
            score: f64::from(c.max_score),
        })
        .collect()
}

/// The writer thread's work before a frame is written: its metrics.
fn prepare(dataset: &Dataset, seq: &str, f: &mut FrameRecord) -> proood_mcap::Result<()> {
    let is_ood = |l: u8| dataset.is_ood_id(l);
    let gt = f.gt.take();
    f.metrics = frame_metrics(
        seq,
        f.frame,
        &dataset.class_names(),
        &f.pred,
        &f.scores,
        f.candidates.len(),
        gt.as_deref().map(|g| (g, &is_ood as &dyn Fn(u8) -> bool)),
    );
    Ok(())
}

impl RunRecording {
    /// The recording settings of `cfg`, or `None` when the run records nothing.
    pub fn new(cfg: &ResolvedPipeline) -> Result<Option<RunRecording>, StageError> {
        let Some(output) = cfg.mcap.clone() else {
            return Ok(None);
        };
        let params = cfg.outputs.candidate_params();
        let mut metadata = BTreeMap::new();
        metadata.insert("tool".to_owned(), "proood".to_owned());
        metadata.insert(
            "tool_version".to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        );
        metadata.insert("model".to_owned(), cfg.checkpoint_display.clone());
        metadata.insert(
            "model_sha256".to_owned(),
            proood_mcap::hash::sha256_file(&cfg.checkpoint).map_err(mcap_err)?,
        );
        metadata.insert("model_config".to_owned(), cfg.model.name.clone());
        metadata.insert("dataset".to_owned(), cfg.dataset_name.clone());
        metadata.insert(
            "dataset_path".to_owned(),
            cfg.dataset_root.display().to_string(),
        );
        for (k, v) in cfg.score.describe() {
            metadata.insert(k.to_owned(), v);
        }
        let ood_points = if cfg.score.needs_hits() {
            "voxels the scores saw occupied (predicted class != 0, or occupied by the depth-conflict rule) with their score"
        } else {
            "occupied voxels (predicted class != 0) with their score"
        };
        metadata.insert("ood_points".to_owned(), ood_points.to_owned());
        metadata.insert(
            "candidate_threshold".to_owned(),
            params.threshold.to_string(),
        );
        metadata.insert(
            "candidate_min_voxels".to_owned(),
            params.min_voxels.to_string(),
        );
        if let Some(s) = cfg.shard {
            metadata.insert("shard".to_owned(), format!("{}/{}", s.index, s.count));
        }
        let mut attachments = Vec::new();
        if let Some(src) = &cfg.source {
            let bytes = std::fs::read(src).map_err(|e| fatal(format!("{}: {e}", src.display())))?;
            attachments.push((
                "pipeline.toml".to_owned(),
                "application/toml".to_owned(),
                bytes,
            ));
        }
        let resolved =
            serde_json::to_vec_pretty(cfg).map_err(|e| fatal(format!("resolved pipeline: {e}")))?;
        attachments.push((
            "pipeline.resolved.json".to_owned(),
            "application/json".to_owned(),
            resolved,
        ));
        Ok(Some(RunRecording {
            output,
            writer: None,
            opened: BTreeSet::new(),
            metadata,
            attachments,
        }))
    }

    /// Queues one frame of sequence `index` (opening its recording at its first frame).
    #[allow(clippy::too_many_arguments)]
    pub fn frame(
        &mut self,
        cfg: &ResolvedPipeline,
        dataset: &Dataset,
        reader: &SequenceReader,
        index: usize,
        frame: u32,
        (pred, scored_pred): (&[u8], Option<&[u8]>),
        scores: &[f32],
        gt: Option<&[u8]>,
        detection: &Detection,
    ) -> Result<(), StageError> {
        let seq = reader.name().to_owned();
        if self.writer.is_none() {
            let ds = dataset.clone();
            self.writer = Some(
                BackgroundRecorder::start_with(QUEUE, move |key, f| prepare(&ds, key, f))
                    .map_err(mcap_err)?,
            );
        }
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| fatal("MCAP recorder not started"))?;
        if self.opened.insert(index) {
            let plan = cfg
                .sequences
                .get(index)
                .ok_or_else(|| fatal(format!("no sequence {index} in the run")))?;
            let calib = reader.calib();
            let mut metadata = self.metadata.clone();
            metadata.insert("sequence".to_owned(), seq.clone());
            let info = RecordingInfo {
                sequence: seq.clone(),
                calib: calib.clone(),
                image_size: plan.image_size,
                grid: dataset.grid,
                colors: (0..dataset.num_classes())
                    .map(|c| dataset.class_rgb(c as u8))
                    .collect(),
                times_s: reader.times().map_err(fatal)?,
                attachments: self.attachments.clone(),
                metadata,
            };
            writer
                .open(&seq, self.output.path(&seq, cfg.shard), info)
                .map_err(mcap_err)?;
        }
        let png = reader.image_png(frame).map_err(fatal)?;
        let record = FrameRecord {
            frame,
            png,
            pred: pred.to_vec(),
            scored_pred: scored_pred.map(<[u8]>::to_vec),
            scores: scores.to_vec(),
            gt: gt.map(<[u8]>::to_vec),
            candidates: candidate_boxes(detection),
            ..FrameRecord::default()
        };
        writer.frame(&seq, record).map_err(mcap_err)
    }

    /// Finishes every recording; returns their paths.
    pub fn finish(&mut self) -> Result<Vec<PathBuf>, StageError> {
        match self.writer.take() {
            Some(w) => w.finish().map_err(mcap_err),
            None => Ok(Vec::new()),
        }
    }
}
