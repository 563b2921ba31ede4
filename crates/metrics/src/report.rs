//! The metrics of a run as one serialisable value, and Markdown tables laid out like the
//! paper's (SSC: IoU, mIoU, tail mIoU, then per-class columns; OOD: AuPRC_r 0.8 / 1.0 / 1.2
//! and AuROC, one row per protocol), in percent with two decimals.
//!
//! JSON schema (values are fractions in [0, 1]; null where undefined):
//! ```json
//! {"ssc": {"iou": .., "miou": .., "tail_miou": .., "per_class": {"car": .., ...}},
//!  "ood": {"auroc": .., "auprc_r_released": {"0.8": .., "1.0": .., "1.2": ..},
//!          "auprc_r_standard": {"0.8": .., "1.0": .., "1.2": ..},
//!          "voxels": .., "positives": .., "seeds": .., "dilated_positives": {"0.8": .., ...}},
//!  "ece": {"sem": .., "tail": .., "geo": ..},
//!  "ece_released": {"sem": .., "tail": .., "geo": ..},
//!  "frames": ..}
//! ```
//! `ece` is our protocol (GT OOD voxels left out), `ece_released` the released helper's
//! (every voxel but 255, as the paper's ECE table); both are left out when the run has no
//! probabilities, and `ece_released` when a merged state file predates it.

use std::fmt::Write;

use serde::{Deserialize, Serialize};

use crate::ece::EceMetrics;
use crate::ood::OodMetrics;
use crate::ssc::SscMetrics;

/// Every metric of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMetrics {
    /// Semantic scene completion (GT OOD voxels left out).
    pub ssc: SscMetrics,
    /// OOD detection.
    pub ood: OodMetrics,
    /// Calibration, our protocol (GT OOD voxels left out), when probabilities were given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ece: Option<EceMetrics>,
    /// Calibration in the released helper's protocol (every voxel but 255), when
    /// probabilities were given and every merged part has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ece_released: Option<EceMetrics>,
    /// Frames evaluated.
    pub frames: u64,
}

fn pct(v: Option<f64>) -> String {
    match v {
        Some(v) => format!("{:.2}", v * 100.0),
        None => "n/a".to_string(),
    }
}

fn row(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

fn rule(n_left: usize, n_right: usize) -> String {
    let cells: Vec<&str> = std::iter::repeat_n("---", n_left)
        .chain(std::iter::repeat_n("---:", n_right))
        .collect();
    format!("|{}|\n", cells.join("|"))
}

/// Markdown tables of `m` (SSC, OOD with both protocols, and ECE when present).
pub fn render_markdown(m: &RunMetrics) -> String {
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(out, "Frames: {}\n", m.frames);

    let _ = writeln!(
        out,
        "Semantic scene completion (%; ground-truth OOD voxels excluded, unlike the released code)\n"
    );
    let mut head = vec![
        "IoU".to_string(),
        "mIoU".to_string(),
        "tail mIoU".to_string(),
    ];
    head.extend(m.ssc.per_class.iter().map(|(n, _)| n.to_string()));
    let mut vals = vec![
        pct(Some(m.ssc.iou)),
        pct(Some(m.ssc.miou)),
        pct(m.ssc.tail_miou),
    ];
    vals.extend(m.ssc.per_class.iter().map(|(_, v)| pct(Some(*v))));
    out.push_str(&row(&head));
    out.push_str(&rule(0, head.len()));
    out.push_str(&row(&vals));

    let _ = writeln!(
        out,
        "\nOOD detection (%; {} evaluated voxels, {} OOD, {} OOD-id seeds)\n",
        m.ood.voxels, m.ood.positives, m.ood.seeds
    );
    let mut head = vec!["Protocol".to_string()];
    head.extend(
        m.ood
            .auprc_r_released
            .iter()
            .map(|(n, _)| format!("AuPRC_r {n}")),
    );
    head.push("AuROC".to_string());
    out.push_str(&row(&head));
    out.push_str(&rule(1, head.len() - 1));
    for (name, values) in [
        ("released", &m.ood.auprc_r_released),
        ("standard", &m.ood.auprc_r_standard),
    ] {
        let mut cells = vec![name.to_string()];
        cells.extend(values.iter().map(|(_, v)| pct(*v)));
        cells.push(pct(m.ood.auroc));
        out.push_str(&row(&cells));
    }

    if let Some(e) = &m.ece {
        let _ = writeln!(out, "\nCalibration (%, 15 bins)\n");
        out.push_str(&row(&[
            "Protocol".to_string(),
            "ECE sem".to_string(),
            "ECE tail".to_string(),
            "ECE geo".to_string(),
        ]));
        out.push_str(&rule(1, 3));
        out.push_str(&row(&[
            "proood".to_string(),
            pct(e.sem),
            pct(e.tail),
            pct(e.geo),
        ]));
        let r = m.ece_released.as_ref();
        out.push_str(&row(&[
            "released".to_string(),
            pct(r.and_then(|r| r.sem)),
            pct(r.and_then(|r| r.tail)),
            pct(r.and_then(|r| r.geo)),
        ]));
        let _ = writeln!(out, "\n{ECE_PROTOCOLS}");
        if r.is_none() {
            let _ = writeln!(
                out,
                "The released protocol is n/a: a merged state file predates it (re-create it with this proood)."
            );
        }
    }
    out
}

/// What the two ECE rows are, printed under the table.
pub const ECE_PROTOCOLS: &str = "ECE `proood` (report.json `ece`) leaves ground-truth OOD voxels out; `released` \
(`ece_released`) is the released helper's, which the paper's ECE table reports: every voxel but 255, a GT OOD voxel \
wrong for sem and in tail, occupied for geo, and geo binning P(occupied) itself.";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::named::NamedValues;

    #[test]
    fn tables_are_percent_with_two_decimals() {
        let names = |v: Vec<Option<f64>>| {
            NamedValues(
                ["0.8", "1.0", "1.2"]
                    .iter()
                    .map(|s| s.to_string())
                    .zip(v)
                    .collect(),
            )
        };
        let m = RunMetrics {
            ssc: SscMetrics {
                iou: 0.436,
                miou: 0.14552,
                tail_miou: Some(0.0407),
                per_class: NamedValues(vec![("car".into(), 0.25), ("road".into(), 0.5)]),
            },
            ood: OodMetrics {
                auroc: Some(0.6431),
                auprc_r_released: names(vec![Some(0.2786), Some(0.4355), Some(0.6265)]),
                auprc_r_standard: names(vec![Some(0.1), None, Some(0.3)]),
                voxels: 10,
                positives: 2,
                seeds: 1,
                dilated_positives: NamedValues(vec![("0.8".into(), 3)]),
            },
            ece: None,
            ece_released: None,
            frames: 2,
        };
        let md = render_markdown(&m);
        assert!(
            md.contains("| IoU | mIoU | tail mIoU | car | road |"),
            "{md}"
        );
        assert!(
            md.contains("| 43.60 | 14.55 | 4.07 | 25.00 | 50.00 |"),
            "{md}"
        );
        assert!(
            md.contains("| Protocol | AuPRC_r 0.8 | AuPRC_r 1.0 | AuPRC_r 1.2 | AuROC |"),
            "{md}"
        );
        assert!(
            md.contains("| released | 27.86 | 43.55 | 62.65 | 64.31 |"),
            "{md}"
        );
        assert!(
            md.contains("| standard | 10.00 | n/a | 30.00 | 64.31 |"),
            "{md}"
        );
        assert!(!md.contains("ECE"));
        let json = serde_json::to_value(&m).unwrap();
        assert!(json.get("ece").is_none());
        assert_eq!(
            json["ood"]["auprc_r_standard"]["1.0"],
            serde_json::Value::Null
        );
        let back: RunMetrics = serde_json::from_value(json).unwrap();
        assert_eq!(back, m);

        // Both ECE protocols, one row each, and which is which.
        let e = |v: f64| EceMetrics {
            sem: Some(v),
            tail: Some(v + 0.1),
            geo: None,
        };
        let with_ece = RunMetrics {
            ece: Some(e(0.2)),
            ece_released: Some(e(0.4)),
            ..m.clone()
        };
        let md = render_markdown(&with_ece);
        assert!(
            md.contains("| Protocol | ECE sem | ECE tail | ECE geo |"),
            "{md}"
        );
        assert!(
            md.contains("| proood | 20.00 | 30.00 | n/a |")
                && md.contains("| released | 40.00 | 50.00 | n/a |"),
            "{md}"
        );
        assert!(
            md.contains(ECE_PROTOCOLS) && !md.contains("predates"),
            "{md}"
        );
        let json = serde_json::to_value(&with_ece).unwrap();
        assert_eq!(
            (
                json["ece"]["sem"].as_f64(),
                json["ece_released"]["sem"].as_f64()
            ),
            (Some(0.2), Some(0.4))
        );
        let old = RunMetrics {
            ece_released: None,
            ..with_ece
        };
        let md = render_markdown(&old);
        assert!(
            md.contains("| released | n/a | n/a | n/a |") && md.contains("predates"),
            "{md}"
        );
    }
}
