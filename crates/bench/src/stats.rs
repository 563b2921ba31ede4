//! Repetitions of one measurement and their summary (min / median / max), and a figure: a
//! measured value with the baseline it is compared against in the same run.

use serde::{Deserialize, Serialize};

/// Min / median / max of repeated measurements.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Smallest value.
    pub min: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Largest value.
    pub max: f64,
    /// Number of values.
    pub n: usize,
}

impl Summary {
    /// The summary of `values`; `None` when empty or when a value is not finite.
    pub fn of(values: &[f64]) -> Option<Summary> {
        if values.is_empty() || values.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Some(Summary {
            min: v[0],
            median,
            max: v[n - 1],
            n,
        })
    }
}

/// Which direction is good for a figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Better {
    /// Throughput-like (fps, GB/s).
    Higher,
    /// Time-like (ms, bytes of memory).
    Lower,
}

/// A goal on the median ratio value / baseline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// The goal as a sentence, e.g. ">= 0.95 x the slowest stage".
    pub text: String,
    /// The median ratio must be at least this.
    pub min_ratio: Option<f64>,
    /// The median ratio must be at most this.
    pub max_ratio: Option<f64>,
    /// Whether the median ratio meets it.
    pub met: bool,
}

/// The baseline of a figure, measured in the same run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Baseline {
    /// What the baseline is, e.g. "in-process memcpy".
    pub name: String,
    /// Its repetitions (paired with the figure's by index where both have the same count).
    pub samples: Vec<f64>,
    /// Their summary.
    pub value: Summary,
    /// value / baseline: per repetition pair when the counts match, else of the medians.
    pub ratio: Summary,
}

/// One figure of a section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// What was measured, e.g. "shm 2 processes, 16 MiB: throughput".
    pub name: String,
    /// Unit of `value` and of the baseline, e.g. "GB/s".
    pub unit: String,
    /// Which direction is good.
    pub better: Better,
    /// The repetitions.
    pub samples: Vec<f64>,
    /// Their summary.
    pub value: Summary,
    /// The baseline (absent for a figure that is itself a baseline-free fact).
    pub baseline: Option<Baseline>,
    /// The goal on the ratio, if the benchmark sets one.
    pub goal: Option<Goal>,
}

impl Figure {
    /// A figure of `samples` against `baseline` samples (same unit). `None` when either set
    /// is empty or not finite.
    pub fn new(
        name: &str,
        unit: &str,
        better: Better,
        samples: Vec<f64>,
        baseline: Option<(&str, Vec<f64>)>,
    ) -> Option<Figure> {
        let value = Summary::of(&samples)?;
        let baseline = match baseline {
            None => None,
            Some((bname, b)) => {
                let bv = Summary::of(&b)?;
                let ratios: Vec<f64> = if b.len() == samples.len() {
                    samples.iter().zip(&b).map(|(x, y)| x / y).collect()
                } else {
                    vec![value.median / bv.median]
                };
                let ratio = Summary::of(&ratios)?;
                Some(Baseline {
                    name: bname.to_owned(),
                    samples: b,
                    value: bv,
                    ratio,
                })
            }
        };
        Some(Figure {
            name: name.to_owned(),
            unit: unit.to_owned(),
            better,
            samples,
            value,
            baseline,
            goal: None,
        })
    }

    /// Sets a goal on the median ratio.
    pub fn with_goal(
        mut self,
        text: &str,
        min_ratio: Option<f64>,
        max_ratio: Option<f64>,
    ) -> Figure {
        let r = self.baseline.as_ref().map(|b| b.ratio.median);
        let met =
            r.is_some_and(|r| min_ratio.is_none_or(|m| r >= m) && max_ratio.is_none_or(|m| r <= m));
        self.goal = Some(Goal {
            text: text.to_owned(),
            min_ratio,
            max_ratio,
            met,
        });
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_by_hand() {
        let s = Summary::of(&[3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.min, s.median, s.max, s.n), (1.0, 2.0, 3.0, 3));
        let s = Summary::of(&[4.0, 1.0, 2.0, 3.0]).unwrap();
        assert_eq!(s.median, 2.5);
        assert!(Summary::of(&[]).is_none());
        assert!(Summary::of(&[f64::NAN]).is_none());
    }

    #[test]
    fn paired_ratios_and_goal() {
        // Pairs (2, 1), (3, 2), (8, 4): ratios 2, 1.5, 2 -> min 1.5, median 2, max 2.
        let f = Figure::new(
            "x",
            "GB/s",
            Better::Higher,
            vec![2.0, 3.0, 8.0],
            Some(("b", vec![1.0, 2.0, 4.0])),
        )
        .unwrap();
        let r = f.baseline.as_ref().unwrap().ratio;
        assert_eq!((r.min, r.median, r.max), (1.5, 2.0, 2.0));
        assert!(
            f.clone()
                .with_goal(">= 1.9", Some(1.9), None)
                .goal
                .unwrap()
                .met
        );
        assert!(!f.with_goal("<= 1.9", None, Some(1.9)).goal.unwrap().met);
        // Unequal counts: ratio of the medians, 3 / 2.
        let f = Figure::new(
            "x",
            "s",
            Better::Lower,
            vec![2.0, 3.0, 8.0],
            Some(("b", vec![2.0])),
        )
        .unwrap();
        assert_eq!(f.baseline.unwrap().ratio.median, 1.5);
    }
}
