//! The run's report: `report.json` (the metrics in the schema of `proood eval`, plus ECE, the
//! candidates' section and a `run` section; `docs/formats.md` has the schema) and `report.md`
//! (the same as Markdown tables laid out like the paper's), written once, complete or not.

use proood_labelling::CandidateReport;
use proood_metrics::{RunMetrics, render_markdown};
use serde::Serialize;

use crate::layout::OutputLayout;
use crate::{OutputError, Result};

/// The `run` section of a report.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    /// "pipeline" (stage processes or threads) or "infer" (the stages in line).
    pub mode: String,
    /// Dataset descriptor name.
    pub dataset: String,
    /// Sequences.
    pub sequences: Vec<String>,
    /// Checkpoint path.
    pub model: String,
    /// Score method.
    pub method: String,
    /// Frames written (complete on disk).
    pub frames_written: usize,
    /// Frames without ground truth (written, not evaluated).
    pub frames_without_gt: Vec<String>,
    /// Frames skipped after an error, with the reason.
    pub frames_skipped: Vec<(String, String)>,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Frames per second.
    pub fps: f64,
    /// Whether every selected frame was run (false for the partial report of a stopped run).
    pub complete: bool,
    /// Frames of the run.
    pub frames_selected: usize,
    /// Why a stopped run stopped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
}

fn json_err(e: serde_json::Error) -> OutputError {
    OutputError::Report(e.to_string())
}

/// Writes `report.json` and `report.md` under `out`'s root.
pub fn write_report(
    out: &OutputLayout,
    metrics: Option<&RunMetrics>,
    candidates: Option<&CandidateReport>,
    info: &RunInfo,
) -> Result<()> {
    let mut json = match metrics {
        Some(m) => serde_json::to_value(m).map_err(json_err)?,
        None => serde_json::json!({ "frames": 0 }),
    };
    if let Some(c) = candidates {
        json["candidates"] = serde_json::to_value(c).map_err(json_err)?;
    }
    json["run"] = serde_json::to_value(info).map_err(json_err)?;
    let text = serde_json::to_string_pretty(&json).map_err(json_err)?;
    proood_formats::atomic::write_bytes(&out.report_json(), text.as_bytes())?;
    proood_formats::atomic::write_bytes(
        &out.report_md(),
        render(metrics, candidates, info).as_bytes(),
    )?;
    Ok(())
}

/// `report.md`.
fn render(
    metrics: Option<&RunMetrics>,
    candidates: Option<&CandidateReport>,
    info: &RunInfo,
) -> String {
    let mut md = String::new();
    if let Some(reason) = &info.stopped {
        let first = reason.lines().next().unwrap_or(reason);
        md.push_str(&format!(
            "> **Partial report.** The run was stopped ({first}) after {} of {} frames; the metrics below are those of the {} complete frames. Continue with `proood run ... --resume`.\n\n",
            info.frames_written, info.frames_selected, info.frames_written
        ));
    }
    md.push_str(&format!(
        "# proood {} report\n\nDataset `{}`, sequences {}, model `{}`, score `{}`: {} frames in {:.1} s ({:.2} fps).\n\n",
        info.mode,
        info.dataset,
        info.sequences.join(", "),
        info.model,
        info.method,
        info.frames_written,
        info.seconds,
        info.fps
    ));
    match metrics {
        Some(m) => md.push_str(&render_markdown(m)),
        None => md.push_str("No frame had ground truth: no metrics.\n"),
    }
    if let Some(c) = candidates {
        md.push_str(&c.render_markdown());
    }
    if !info.frames_without_gt.is_empty() {
        md.push_str(&format!(
            "\n{} frames had no ground truth and are not in the metrics.\n",
            info.frames_without_gt.len()
        ));
    }
    if !info.frames_skipped.is_empty() {
        md.push_str("\n## Skipped frames\n\n");
        for (f, why) in &info.frames_skipped {
            md.push_str(&format!("- `{f}`: {why}\n"));
        }
    }
    md.push_str("\nSSC figures leave ground-truth OOD voxels out; AuPRC_r `released` uses the released code's recall denominator (2 x #OOD voxels, recall may exceed 1), `standard` the dilated positives.\n");
    md
}
