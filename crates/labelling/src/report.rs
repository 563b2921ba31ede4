//! The candidates' section of a run report (`report.json` key `candidates`, and a Markdown
//! section of `report.md`): the parameters, the object-level counts against GT anomalies
//! ([`crate::evaluate`]) and links to the previews' contact sheets when they were made.

use crate::candidates::CandidateParams;
use crate::evaluate::ObjectCounts;
use serde::{Deserialize, Serialize};

/// The `candidates` section of a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateReport {
    /// Voxels with score > threshold are candidate voxels.
    pub threshold: f32,
    /// Smallest candidate, voxels.
    pub min_voxels: usize,
    /// Object-level counts over the frames with ground truth (`None`: no such frame).
    pub objects: Option<ObjectCounts>,
    /// GT anomaly objects overlapped by a candidate / GT objects.
    pub object_recall: Option<f64>,
    /// Candidates overlapping no GT object, per frame with ground truth.
    pub false_positives_per_frame: Option<f64>,
    /// Contact sheets of the previews, relative to the output root (empty: none made).
    pub previews: Vec<String>,
}

impl CandidateReport {
    /// The section of a run.
    pub fn new(
        params: &CandidateParams,
        objects: Option<ObjectCounts>,
        previews: Vec<String>,
    ) -> Self {
        CandidateReport {
            threshold: params.threshold,
            min_voxels: params.min_voxels,
            object_recall: objects.and_then(|o| o.recall()),
            false_positives_per_frame: objects.and_then(|o| o.fp_per_frame()),
            objects,
            previews,
        }
    }

    /// The Markdown section.
    pub fn render_markdown(&self) -> String {
        let mut md = format!(
            "\n## OOD candidates\n\nConnected components (26-neighbourhood) of voxels with score > {} and at least {} voxels: `sequences/<seq>/candidates/<frame>.json`.\n",
            self.threshold, self.min_voxels
        );
        match &self.objects {
            Some(o) => {
                let f = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |x| format!("{x:.3}"));
                md.push_str(&format!(
                    "\n| frames | GT objects | recalled | object recall | candidates | false positives | FP / frame |\n|---|---|---|---|---|---|---|\n| {} | {} | {} | {} | {} | {} | {} |\n\nA GT object (26-connected GT OOD voxels) is recalled when a candidate shares at least one voxel with it; a candidate sharing none is a false positive.\n",
                    o.frames,
                    o.gt_objects,
                    o.gt_recalled,
                    f(self.object_recall),
                    o.candidates,
                    o.false_positives,
                    f(self.false_positives_per_frame)
                ));
            }
            None => md.push_str("\nNo frame had ground truth: no object-level evaluation.\n"),
        }
        if !self.previews.is_empty() {
            md.push_str("\n## Previews\n\n");
            for p in &self.previews {
                let seq = p.split('/').nth(1).unwrap_or(p);
                md.push_str(&format!("- sequence {seq}: [contact sheet]({p}) (frames in `previews/{seq}/<frame>.png`)\n\n![{seq}]({p})\n"));
            }
        }
        md
    }
}
