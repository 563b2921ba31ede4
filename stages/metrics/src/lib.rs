//! Stage `metrics`, the sink: the run's SSC, OOD and ECE metrics (as `proood infer`:
//! `proood_metrics::RunAccumulator` with probabilities), and at the end `report.json` /
//! `report.md` (`proood_outputs::write_report`; `run.mode` is `"infer"` when the stages run in
//! line, else `"pipeline"`) and `metrics.state` (for `proood eval --merge` of shards).
//!
//! Every frame with ground truth is first accumulated on its own and saved as
//! `metrics/frames/<seq>/<frame>.state`, then merged into the run's accumulator; merges are
//! exact, so the run's metrics do not depend on how frames were grouped. A resumed run merges
//! the saved contributions of the frames completed before, and its report equals an
//! uninterrupted run's. Frames that failed upstream are listed as skipped.
//!
//! The OOD candidates' object-level evaluation (recall of GT anomaly objects, false
//! positives per frame; `proood_labelling::evaluate`) is computed here from the frame's
//! `pred` and `scores` with the run's `[outputs]` parameters (the same candidates the score
//! stage wrote) and saved beside the frame's contribution as `<frame>.objects.json` (before
//! the `.state`, which marks the frame complete), so a resumed run's `candidates` section
//! equals an uninterrupted run's too. With `[outputs] previews = true` the contact sheets are
//! made at the end and linked from `report.md`.
//!
//! In: `pred` u8, `scores` f32, `scored_pred` u8 (`[score] depth_conflict` > 0: the MCAP's OOD
//! points are the voxels it holds occupied), `ece_bins` u8 (the score stage's ECE bins of a frame with ground truth), `gt` u8?
//! Out: none.

use std::collections::BTreeSet;
use std::time::Instant;

use proood_config::edges::{ECE_BINS, GT, PRED, SCORED_PRED, SCORES};
use proood_config::{ResolvedPipeline, Transport};
use proood_formats::sequence::SequenceReader;
use proood_metrics::{EceFrame, EceInput, FrameInput, RunAccumulator, RunConfig, SpillConfig};
use proood_outputs::{RunInfo, frame_id, write_report};
use proood_runtime::clock::{now_ns, run_started_ns};
use proood_runtime::message::MessageView;
use proood_runtime::{Sink, SinkStage, StageError};

pub mod record;

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

/// The metrics stage.
pub struct MetricsStage {
    cfg: ResolvedPipeline,
    readers: Vec<SequenceReader>,
    config: RunConfig,
    run: RunAccumulator,
    skipped: Vec<(String, String)>,
    frames_this_run: u64,
    first_input: Option<Instant>,
    /// The run's MCAP recording, when asked for ([`record`]).
    recording: Option<record::RunRecording>,
    /// Writing the partial report of a stopped run (no metrics.state, `complete: false`): why
    /// it stopped.
    stopped: Option<String>,
    /// Object-level counts of the candidates of this run's frames with ground truth.
    objects: proood_labelling::ObjectCounts,
    /// Frames complete on disk, counted by `finish`.
    frames_written: usize,
    /// Writing the report of merged shards: its wall time (the longest shard's).
    merged_seconds: Option<f64>,
}

impl MetricsStage {
    /// An empty accumulator for the run's dataset.
    pub fn new(cfg: &ResolvedPipeline) -> Result<MetricsStage, StageError> {
        let dataset = cfg.dataset().map_err(fatal)?;
        let readers = cfg
            .sequences
            .iter()
            .map(|s| SequenceReader::open(&cfg.dataset_root, &dataset, &s.name).map_err(fatal))
            .collect::<Result<_, _>>()?;
        let config = RunConfig::for_dataset(&dataset, &cfg.radii_m, true).map_err(fatal)?;
        let run = RunAccumulator::new(config.clone(), SpillConfig::default()).map_err(fatal)?;
        Ok(MetricsStage {
            cfg: cfg.clone(),
            readers,
            config,
            run,
            skipped: Vec::new(),
            frames_this_run: 0,
            first_input: None,
            recording: record::RunRecording::new(cfg)?,
            stopped: None,
            objects: Default::default(),
            frames_written: 0,
            merged_seconds: None,
        })
    }

    /// The stage (a sink: no output edge).
    pub fn stage(cfg: &ResolvedPipeline) -> Result<SinkStage<MetricsStage>, StageError> {
        Ok(SinkStage::new(MetricsStage::new(cfg)?))
    }

    fn sequence_name(&self, index: u64) -> Result<&str, StageError> {
        self.cfg.sequence_name(index).ok_or_else(|| {
            failed(format!(
                "sequence index {index} is not in the run ({} sequences)",
                self.cfg.sequences.len()
            ))
        })
    }

    /// The frame's OOD candidates, found once for both the object-level evaluation and the
    /// recording (`None` when neither needs them: no ground truth and no recording).
    fn candidates(
        &self,
        input: &MessageView<'_>,
    ) -> Result<Option<proood_labelling::Detection>, StageError> {
        if self.recording.is_none() && input.tensor(GT).is_none() {
            return Ok(None);
        }
        let seq = self.sequence_name(input.sequence())?;
        let frame_no = u32::try_from(input.frame()).map_err(failed)?;
        let id = frame_id(seq, frame_no);
        let (pred, scores) = (
            input.require_as::<u8>(PRED)?,
            input.require_as::<f32>(SCORES)?,
        );
        let dataset = self
            .readers
            .first()
            .map(|r| r.dataset())
            .ok_or_else(|| fatal("no sequence"))?;
        let input = proood_labelling::CandidateInput {
            frame_id: &id,
            dataset,
            scores,
            pred,
            camera: None,
        };
        proood_labelling::find_candidates(&input, &self.cfg.outputs.candidate_params())
            .map(Some)
            .map_err(failed)
    }

    /// Queues the frame for the MCAP recording, if the run records one.
    fn record(
        &mut self,
        input: &MessageView<'_>,
        detection: Option<&proood_labelling::Detection>,
    ) -> Result<(), StageError> {
        let Some(rec) = self.recording.as_mut() else {
            return Ok(());
        };
        let detection = detection.ok_or_else(|| fatal("a recorded frame without candidates"))?;
        let index = input.sequence() as usize;
        let reader = self
            .readers
            .get(index)
            .ok_or_else(|| failed("unknown sequence index"))?;
        let frame_no = u32::try_from(input.frame()).map_err(failed)?;
        let (pred, scores) = (
            input.require_as::<u8>(PRED)?,
            input.require_as::<f32>(SCORES)?,
        );
        let gt = input.tensor(GT).and_then(|t| t.as_slice::<u8>());
        let scored_pred = input.tensor(SCORED_PRED).and_then(|t| t.as_slice::<u8>());
        rec.frame(
            &self.cfg,
            reader.dataset(),
            reader,
            index,
            frame_no,
            (pred, scored_pred),
            scores,
            gt,
            detection,
        )
    }

    /// Accumulates one frame: on its own, saved, then merged into the run.
    fn add(
        &mut self,
        input: &MessageView<'_>,
        detection: Option<&proood_labelling::Detection>,
    ) -> Result<(), StageError> {
        let seq = self.sequence_name(input.sequence())?.to_owned();
        let frame_no = u32::try_from(input.frame()).map_err(failed)?;
        let id = frame_id(&seq, frame_no);
        let Some(gt) = input.tensor(GT) else {
            return Ok(());
        };
        let gt = gt.as_slice::<u8>().ok_or_else(|| failed("gt is not u8"))?;
        let (pred, scores) = (
            input.require_as::<u8>(PRED)?,
            input.require_as::<f32>(SCORES)?,
        );
        let bins = EceFrame::from_bytes(input.require_as::<u8>(ECE_BINS)?).ok_or_else(|| {
            failed(format!(
                "{id}: `{ECE_BINS}` is not the {} bytes of a frame's ECE bins",
                EceFrame::BYTES
            ))
        })?;
        let frame_input = FrameInput {
            dims: self.cfg.grid,
            gt,
            pred,
            scores,
            ece: Some(EceInput::Bins(&bins)),
        };
        let mut one =
            RunAccumulator::new(self.config.clone(), SpillConfig::default()).map_err(fatal)?;
        one.add_frame(&id, frame_input).map_err(failed)?;
        let dataset = self
            .readers
            .first()
            .map(|r| r.dataset())
            .ok_or_else(|| fatal("no sequence"))?;
        let detection =
            detection.ok_or_else(|| fatal("a frame with ground truth without candidates"))?;
        let counts =
            proood_labelling::evaluate_frame(dataset, &id, gt, detection).map_err(failed)?;
        let layout = self.cfg.output_layout();
        let path = layout.frame_state_path(&seq, frame_no);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| failed(format!("{}: {e}", dir.display())))?;
        }
        let text = serde_json::to_string(&counts).map_err(failed)?;
        proood_formats::atomic::write_bytes(
            &layout.frame_objects_path(&seq, frame_no),
            text.as_bytes(),
        )
        .map_err(failed)?;
        one.save(&path).map_err(failed)?;
        self.objects.merge(&counts);
        self.run.merge(one).map_err(fatal)
    }
}

impl Sink for MetricsStage {
    fn name(&self) -> &str {
        "metrics"
    }

    fn consume(&mut self, input: &MessageView<'_>) -> Result<(), StageError> {
        self.first_input.get_or_insert_with(Instant::now);
        let detection = self.candidates(input);
        if let Ok(d) = &detection {
            self.record(input, d.as_ref())?;
        }
        if let Err(e) = detection.and_then(|d| self.add(input, d.as_ref())) {
            let id = self
                .cfg
                .sequence_name(input.sequence())
                .map(|s| format!("{s}/{:06}", input.frame()))
                .unwrap_or_default();
            self.skipped.push((id, format!("stage 'metrics': {e}")));
            return Err(e);
        }
        self.frames_this_run += 1;
        Ok(())
    }

    fn upstream_failed(&mut self, sequence: u64, frame_no: u64, reason: &str) {
        let seq = self.cfg.sequence_name(sequence).unwrap_or("?");
        self.skipped
            .push((format!("{seq}/{frame_no:06}"), reason.to_owned()));
    }

    /// Merges the frames completed by an earlier run, then writes the report and the state.
    fn finish(&mut self) -> Result<(), StageError> {
        if let Some(rec) = self.recording.as_mut() {
            rec.finish()?;
        }
        let mut frames_written = 0;
        let mut without_gt = Vec::new();
        for (plan, reader) in self.cfg.sequences.iter().zip(&self.readers) {
            let todo: BTreeSet<u32> = plan.todo.iter().copied().collect();
            for &f in &plan.selected {
                let has_gt = reader.gt_source(f).is_some();
                if !self.cfg.frame_complete(&plan.name, f, has_gt) {
                    continue;
                }
                frames_written += 1;
                if !has_gt {
                    without_gt.push(frame_id(&plan.name, f));
                } else if !todo.contains(&f) {
                    let layout = self.cfg.output_layout();
                    let earlier = RunAccumulator::load(
                        &layout.frame_state_path(&plan.name, f),
                        SpillConfig::default(),
                    )
                    .map_err(fatal)?;
                    self.run.merge(earlier).map_err(fatal)?;
                    let objects = layout.frame_objects_path(&plan.name, f);
                    let text = proood_formats::atomic::read_text(&objects).map_err(fatal)?;
                    let counts: proood_labelling::ObjectCounts = serde_json::from_str(&text)
                        .map_err(|e| {
                            fatal(format!(
                                "{}: {e}; delete the frame's files to recompute it",
                                objects.display()
                            ))
                        })?;
                    self.objects.merge(&counts);
                }
            }
        }
        let metrics = if self.run.frames().next().is_some() {
            Some(self.run.finish().map_err(fatal)?)
        } else {
            None
        };
        std::fs::create_dir_all(&self.cfg.run_dir)
            .map_err(|e| fatal(format!("{}: {e}", self.cfg.run_dir.display())))?;
        let run_layout = self.cfg.run_layout();
        if self.stopped.is_none() {
            self.run.save(&run_layout.metrics_state()).map_err(fatal)?;
        }
        let seconds = match (self.merged_seconds, run_started_ns()) {
            (Some(s), _) => s,
            (None, Some(t0)) => now_ns().saturating_sub(t0) as f64 / 1e9,
            (None, None) => self.first_input.map_or(0.0, |t| t.elapsed().as_secs_f64()),
        };
        let frames_run = if self.merged_seconds.is_some() {
            frames_written as u64
        } else {
            self.frames_this_run
        };
        let info = RunInfo {
            mode: if self.merged_seconds.is_some() {
                "merge"
            } else if self.cfg.transport == Transport::Sequential {
                "infer"
            } else {
                "pipeline"
            }
            .into(),
            dataset: self.cfg.dataset_name.clone(),
            sequences: self.cfg.sequences.iter().map(|s| s.name.clone()).collect(),
            model: self.cfg.checkpoint_display.clone(),
            method: self.cfg.primary_method().name().to_owned(),
            frames_written,
            frames_without_gt: without_gt,
            frames_skipped: std::mem::take(&mut self.skipped),
            seconds,
            fps: frames_run as f64 / seconds.max(1e-9),
            complete: self.stopped.is_none(),
            frames_selected: self.cfg.frames_selected(),
            stopped: self.stopped.clone(),
        };
        let mut sheets = Vec::new();
        if self.cfg.outputs.previews {
            let names: Vec<String> = self.cfg.sequences.iter().map(|s| s.name.clone()).collect();
            sheets = proood_outputs::write_contact_sheets(&self.cfg.output_layout(), &names)
                .map_err(fatal)?;
            if self.cfg.run_dir != self.cfg.out {
                sheets = sheets.into_iter().map(|p| format!("../{p}")).collect();
            }
        }
        let objects = (self.objects.frames > 0).then_some(self.objects);
        let candidates = proood_labelling::CandidateReport::new(
            &self.cfg.outputs.candidate_params(),
            objects,
            sheets,
        );
        write_report(&run_layout, metrics.as_ref(), Some(&candidates), &info).map_err(fatal)?;
        self.frames_written = frames_written;
        Ok(())
    }
}

/// The report of a sharded run's shards merged (`proood merge`): `cfg` is the whole run
/// (every shard's frames, none left to do, `run_dir` its output root), whose frames are all
/// on disk. Their saved contributions merge exactly, in stream order, as a resumed run's do,
/// so `report.json`'s metrics and `metrics.state` equal an uninterrupted single run's; `run`
/// says `"mode": "merge"`, with the longest shard's `seconds`. Returns the frames complete.
pub fn write_merged_report(cfg: &ResolvedPipeline, seconds: f64) -> Result<usize, StageError> {
    let mut stage = MetricsStage::new(cfg)?;
    stage.merged_seconds = Some(seconds);
    stage.finish()?;
    Ok(stage.frames_written)
}

/// After a run was stopped (a signal, a failed stage, a full disk): `report.json` /
/// `report.md` of the frames that are complete on disk (their saved metric contributions,
/// merged exactly), marked `"complete": false` with the reason. `metrics.state` is not
/// written: it stays the state of complete runs only (for `proood eval --merge`).
/// Returns the number of complete frames.
pub fn write_partial_report(cfg: &ResolvedPipeline, reason: &str) -> Result<usize, StageError> {
    let mut all_on_disk = cfg.clone();
    for plan in &mut all_on_disk.sequences {
        plan.todo.clear();
    }
    let mut stage = MetricsStage::new(&all_on_disk)?;
    stage.stopped = Some(reason.to_owned());
    stage.finish()?;
    Ok(stage.frames_written)
}
