//! Stage `metrics`, the sink: the run's SSC, OOD and ECE metrics (as `proood infer`:
//! `proood_metrics::RunAccumulator` with probabilities), and at the end `report.json` /
//! `report.md` (the same schema, `run.mode = "pipeline"`) and `metrics.state` (for
//! `proood eval --merge` of shards).
//!
//! Every frame with ground truth is first accumulated on its own and saved as
//! `metrics/frames/<seq>/<frame>.state`, then merged into the run's accumulator; merges are
//! exact, so the run's metrics do not depend on how frames were grouped. A resumed run merges
//! the saved contributions of the frames completed before, and its report equals an
//! uninterrupted run's. Frames that failed upstream are listed as skipped.
//!
//! In: `pred` u8, `scores` f32, `probs` f32 (frames with ground truth), `gt` u8?  Out: none.

use std::collections::BTreeSet;
use std::time::Instant;

use proood_engine::infer::{RunInfo, write_report};
use proood_engine::outputs::OutputLayout;
use proood_formats::sequence::SequenceReader;
use proood_metrics::{FrameInput, RunAccumulator, RunConfig, SpillConfig};
use proood_pipeline::ResolvedPipeline;
use proood_pipeline::observe::{now_ns, run_started_ns};
use proood_pipeline::resume::frame_complete;
use proood_pipeline::schema::{GT, PRED, PROBS, SCORES};
use proood_pipeline::support::{fatal, frame, sequence_name};
use proood_runtime::message::{MessageView, MessageWriter};
use proood_runtime::{Plan, Stage, StageError};

/// The metrics stage.
pub struct MetricsStage {
    cfg: ResolvedPipeline,
    readers: Vec<SequenceReader>,
    config: RunConfig,
    run: RunAccumulator,
    skipped: Vec<(String, String)>,
    frames_this_run: u64,
    first_input: Option<Instant>,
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
        Ok(MetricsStage { cfg: cfg.clone(), readers, config, run, skipped: Vec::new(), frames_this_run: 0, first_input: None })
    }

    /// Accumulates one frame: on its own, saved, then merged into the run.
    fn add(&mut self, input: &MessageView<'_>) -> Result<(), StageError> {
        let seq = sequence_name(&self.cfg, input.sequence())?.to_owned();
        let frame_no = u32::try_from(input.frame()).map_err(frame)?;
        let id = proood_engine::frames::frame_id(&seq, frame_no);
        let Some(gt) = input.tensor(GT) else { return Ok(()) };
        let gt = gt.as_slice::<u8>().ok_or_else(|| frame("gt is not u8"))?;
        let frame_input = FrameInput {
            dims: self.cfg.grid,
            gt,
            pred: input.require_as::<u8>(PRED)?,
            scores: input.require_as::<f32>(SCORES)?,
            probs: Some(input.require_as::<f32>(PROBS)?),
        };
        let mut one = RunAccumulator::new(self.config.clone(), SpillConfig::default()).map_err(fatal)?;
        one.add_frame(&id, frame_input).map_err(frame)?;
        let path = self.cfg.frame_state_path(&seq, frame_no);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| frame(format!("{}: {e}", dir.display())))?;
        }
        one.save(&path).map_err(frame)?;
        self.run.merge(one).map_err(fatal)
    }
}

impl Stage for MetricsStage {
    fn name(&self) -> &str {
        "metrics"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| fatal("metrics needs an input edge"))?;
        self.first_input.get_or_insert_with(Instant::now);
        if let Err(e) = self.add(input) {
            let id = sequence_name(&self.cfg, input.sequence()).map(|s| format!("{s}/{:06}", input.frame())).unwrap_or_default();
            self.skipped.push((id, format!("stage 'metrics': {e}")));
            return Err(e);
        }
        self.frames_this_run += 1;
        Ok(Plan::Done)
    }

    fn write(&mut self, _input: Option<&MessageView<'_>>, _out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        Err(fatal("metrics sends nothing"))
    }

    fn upstream_failed(&mut self, sequence: u64, frame_no: u64, reason: &str) {
        let seq = sequence_name(&self.cfg, sequence).unwrap_or("?");
        self.skipped.push((format!("{seq}/{frame_no:06}"), reason.to_owned()));
    }

    /// Merges the frames completed by an earlier run, then writes the report and the state.
    fn finish(&mut self) -> Result<(), StageError> {
        let mut frames_written = 0;
        let mut without_gt = Vec::new();
        for (plan, reader) in self.cfg.sequences.iter().zip(&self.readers) {
            let todo: BTreeSet<u32> = plan.todo.iter().copied().collect();
            for &f in &plan.selected {
                let has_gt = reader.gt_source(f).is_some();
                if !frame_complete(&self.cfg, &plan.name, f, has_gt) {
                    continue;
                }
                frames_written += 1;
                if !has_gt {
                    without_gt.push(proood_engine::frames::frame_id(&plan.name, f));
                } else if !todo.contains(&f) {
                    let path = self.cfg.frame_state_path(&plan.name, f);
                    let earlier = RunAccumulator::load(&path, SpillConfig::default()).map_err(fatal)?;
                    self.run.merge(earlier).map_err(fatal)?;
                }
            }
        }
        let metrics = if self.run.frames().next().is_some() { Some(self.run.finish().map_err(fatal)?) } else { None };
        std::fs::create_dir_all(&self.cfg.run_dir).map_err(|e| fatal(format!("{}: {e}", self.cfg.run_dir.display())))?;
        self.run.save(&self.cfg.run_dir.join("metrics.state")).map_err(fatal)?;
        let seconds = match run_started_ns() {
            Some(t0) => now_ns().saturating_sub(t0) as f64 / 1e9,
            None => self.first_input.map_or(0.0, |t| t.elapsed().as_secs_f64()),
        };
        let info = RunInfo {
            mode: "pipeline".into(),
            dataset: self.cfg.dataset_name.clone(),
            sequences: self.cfg.sequences.iter().map(|s| s.name.clone()).collect(),
            model: self.cfg.checkpoint_display.clone(),
            method: self.cfg.primary_method().to_owned(),
            frames_written,
            frames_without_gt: without_gt,
            frames_skipped: std::mem::take(&mut self.skipped),
            seconds,
            fps: self.frames_this_run as f64 / seconds.max(1e-9),
        };
        write_report(&OutputLayout::new(&self.cfg.run_dir), metrics.as_ref(), &info).map_err(fatal)
    }
}
