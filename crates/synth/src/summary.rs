//! What was generated: per sequence, the frames, the voxel counts per training class over
//! all ground-truth frames (valid voxels only), OOD voxels and anomalies planted; printed
//! as a table of class shares in percent next to the real SemanticKITTI shares.

use proood_formats::dataset::ClassInfo;
use serde::Serialize;
use std::fmt;

/// One generated sequence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceSummary {
    /// Sequence name.
    pub name: String,
    /// Whether anomalies were planted.
    pub ood: bool,
    /// Frames written (images and depth).
    pub frames: usize,
    /// Frames with ground truth.
    pub gt_frames: usize,
    /// Voxels per training id (index = id, 0 = empty) over all ground-truth frames,
    /// invalid voxels excluded.
    pub class_voxels: Vec<u64>,
    /// Voxels labelled with the OOD id.
    pub ood_voxels: u64,
    /// Voxels marked invalid (training id 255).
    pub invalid_voxels: u64,
    /// Anomalies planted inside the frames' grids.
    pub anomalies: usize,
}

impl SequenceSummary {
    /// Occupied valid voxels of the in-distribution classes (ids 1..).
    pub fn occupied(&self) -> u64 {
        self.class_voxels.iter().skip(1).sum()
    }

    /// Percent of the in-distribution occupied voxels that have training id `id`.
    pub fn share(&self, id: usize) -> f64 {
        let occ = self.occupied();
        if occ == 0 {
            0.0
        } else {
            100.0 * self.class_voxels.get(id).copied().unwrap_or(0) as f64 / occ as f64
        }
    }
}

/// What [`crate::generate`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthSummary {
    /// The dataset's training classes (names and real shares).
    pub classes: Vec<ClassInfo>,
    /// One entry per sequence, in the configured order.
    pub sequences: Vec<SequenceSummary>,
}

impl fmt::Display for SynthSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "synthetic benchmark: {} sequence(s); class shares in % of occupied valid voxels",
            self.sequences.len()
        )?;
        write!(f, "{:<16} {:>8}", "class", "real %")?;
        for s in &self.sequences {
            write!(
                f,
                " {:>9}",
                format!("{}{}", s.name, if s.ood { "*" } else { "" })
            )?;
        }
        writeln!(f)?;
        for c in self.classes.iter().skip(1) {
            let name = if c.tail {
                format!("{} (tail)", c.name)
            } else {
                c.name.clone()
            };
            write!(
                f,
                "{:<16} {:>8}",
                name,
                c.share.map_or("-".to_string(), |s| format!("{s:.2}"))
            )?;
            for s in &self.sequences {
                write!(f, " {:>9.3}", s.share(usize::from(c.id)))?;
            }
            writeln!(f)?;
        }
        let row = |f: &mut fmt::Formatter<'_>,
                   label: &str,
                   val: &dyn Fn(&SequenceSummary) -> String|
         -> fmt::Result {
            write!(f, "{:<16} {:>8}", label, "")?;
            for s in &self.sequences {
                write!(f, " {:>9}", val(s))?;
            }
            writeln!(f)
        };
        row(f, "OOD voxels", &|s| s.ood_voxels.to_string())?;
        row(f, "anomalies", &|s| s.anomalies.to_string())?;
        row(f, "frames", &|s| s.frames.to_string())?;
        row(f, "GT frames", &|s| s.gt_frames.to_string())?;
        row(f, "occupied/frame", &|s| {
            if s.gt_frames == 0 {
                "-".into()
            } else {
                (s.occupied() / s.gt_frames as u64).to_string()
            }
        })?;
        row(f, "invalid %", &|s| {
            let all: u64 = s.class_voxels.iter().sum::<u64>() + s.ood_voxels + s.invalid_voxels;
            if all == 0 {
                "-".into()
            } else {
                format!("{:.1}", 100.0 * s.invalid_voxels as f64 / all as f64)
            }
        })?;
        write!(f, "(* = OOD sequence with planted anomalies, OOD id 20)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_and_table() {
        let classes = vec![
            ClassInfo {
                id: 0,
                name: "empty".into(),
                share: None,
                tail: false,
                instance: false,
                ground: false,
            },
            ClassInfo {
                id: 1,
                name: "car".into(),
                share: Some(3.92),
                tail: false,
                instance: false,
                ground: false,
            },
            ClassInfo {
                id: 2,
                name: "bicycle".into(),
                share: Some(0.03),
                tail: true,
                instance: false,
                ground: false,
            },
        ];
        let s = SequenceSummary {
            name: "07".into(),
            ood: true,
            frames: 2,
            gt_frames: 2,
            class_voxels: vec![100, 30, 10],
            ood_voxels: 5,
            invalid_voxels: 55,
            anomalies: 1,
        };
        assert_eq!(s.occupied(), 40);
        assert!((s.share(1) - 75.0).abs() < 1e-12 && (s.share(2) - 25.0).abs() < 1e-12);
        let text = SynthSummary {
            classes,
            sequences: vec![s],
        }
        .to_string();
        assert!(
            text.contains("07*")
                && text.contains("75.000")
                && text.contains("bicycle (tail)")
                && text.contains("3.92"),
            "{text}"
        );
        assert!(
            text.contains("invalid %") && text.contains("27.5"),
            "{text}"
        );
    }
}
