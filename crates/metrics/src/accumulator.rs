//! [`RunAccumulator`]: SSC + OOD + optional ECE of one run (or one shard of it), the frame
//! ids seen, and one state file for all of it, so `proood eval --merge` can combine shards.
//!
//! A frame is added to all parts or to none (every part is checked before any is changed);
//! the same frame id twice, directly or across a merge, is an error.

use std::collections::BTreeSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::ece::{EceAccumulator, EceConfig};
use crate::error::{MetricsError, Result};
use crate::labels::LabelConfig;
use crate::ood::{OodAccumulator, OodConfig, SpillConfig};
use crate::report::RunMetrics;
use crate::ssc::{SscAccumulator, SscConfig};
use crate::state_file::{RunState, StateHeader, open_state, write_state};
use proood_formats::dataset::Dataset;

/// Everything that defines the metrics of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Classes, tail classes, OOD ids.
    pub ssc: SscConfig,
    /// OOD protocol; its `labels` must equal `ssc.labels`.
    pub ood: OodConfig,
    /// Whether frames carry probabilities for ECE.
    pub ece: bool,
}

impl RunConfig {
    /// The metrics of a dataset descriptor: its classes, tail set and OOD ids, AuPRC_r
    /// tolerance radii given in metres and scaled to voxels by the grid's voxel size (0.8,
    /// 1.0, 1.2 m are 4, 5, 6 voxels of 0.2 m; at coarse grids radii that round to the same
    /// count are made distinct, one voxel apart).
    pub fn for_dataset(dataset: &Dataset, radii_m: &[f64], ece: bool) -> Result<Self> {
        let labels = match &dataset.ood {
            Some(o) => LabelConfig {
                ood_id: o.id,
                ood_range: o.positive_range,
            },
            None => LabelConfig::default(),
        };
        let vs = f64::from(dataset.grid.voxel_size);
        let mut radii = Vec::with_capacity(radii_m.len());
        for &m in radii_m {
            let r = (m / vs).round();
            if !(r >= 1.0 && r <= f64::from(crate::ood::MAX_RADIUS)) {
                return Err(MetricsError::config(
                    "radii",
                    format!(
                        "{m} m is not 1..={} voxels of {vs} m",
                        crate::ood::MAX_RADIUS
                    ),
                ));
            }
            // At coarse grids several radii can round to the same voxel count: keep them
            // distinct (each one voxel more than the previous); the metric names then say
            // the radius actually used (r x voxel size).
            let r = (r as u32).max(radii.last().map_or(1, |&p: &u32| p + 1));
            radii.push(r);
        }
        let config = RunConfig {
            ssc: SscConfig {
                class_names: dataset.class_names(),
                tail_classes: dataset.tail_ids(),
                labels: labels.clone(),
            },
            ood: OodConfig {
                labels,
                radii,
                voxel_size: vs,
            },
            ece,
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks both parts and that they agree on the OOD ids.
    pub fn validate(&self) -> Result<()> {
        self.ssc.validate()?;
        self.ood.validate()?;
        if self.ssc.labels != self.ood.labels {
            return Err(MetricsError::config(
                "ood.labels",
                format!(
                    "{:?} differs from ssc.labels {:?}",
                    self.ood.labels, self.ssc.labels
                ),
            ));
        }
        Ok(())
    }
}

/// The inputs of one frame, C order over (x, y, z) of a grid `dims`.
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// Grid [X, Y, Z].
    pub dims: [usize; 3],
    /// Ground-truth training ids (0 empty, classes, 255 ignore, OOD range).
    pub gt: &'a [u8],
    /// Predicted training ids 0..K-1.
    pub pred: &'a [u8],
    /// OOD score per voxel, higher = more anomalous; NaN is an error.
    pub scores: &'a [f32],
    /// ECE's input when ECE is enabled: the class probabilities, or the frame's bins made
    /// from them where they were computed.
    pub ece: Option<EceInput<'a>>,
}

/// What ECE takes of a frame.
#[derive(Clone, Copy, Debug)]
pub enum EceInput<'a> {
    /// Class probabilities [K, X, Y, Z] (class-major).
    Probs(&'a [f32]),
    /// The frame's bins ([`crate::EceAccumulator::frame_bins`] of an accumulator of the same
    /// configuration): added exactly as the probabilities they were made from.
    Bins(&'a crate::ece::EceFrame),
}

/// SSC + OOD + optional ECE accumulators of one run or shard.
#[derive(Debug)]
pub struct RunAccumulator {
    config: RunConfig,
    ssc: SscAccumulator,
    ood: OodAccumulator,
    ece: Option<EceAccumulator>,
    frames: BTreeSet<String>,
}

impl RunAccumulator {
    /// An empty accumulator.
    pub fn new(config: RunConfig, spill: SpillConfig) -> Result<Self> {
        config.validate()?;
        let ssc = SscAccumulator::new(config.ssc.clone())?;
        let ood = OodAccumulator::new(config.ood.clone(), spill)?;
        let ece = if config.ece {
            Some(EceAccumulator::new(EceConfig::from_ssc(&config.ssc))?)
        } else {
            None
        };
        Ok(RunAccumulator {
            config,
            ssc,
            ood,
            ece,
            frames: BTreeSet::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    /// The SSC part.
    pub fn ssc(&self) -> &SscAccumulator {
        &self.ssc
    }

    /// The OOD part.
    pub fn ood(&self) -> &OodAccumulator {
        &self.ood
    }

    /// The ECE part, when enabled.
    pub fn ece(&self) -> Option<&EceAccumulator> {
        self.ece.as_ref()
    }

    /// Frame ids seen, sorted.
    pub fn frames(&self) -> impl Iterator<Item = &str> {
        self.frames.iter().map(|s| s.as_str())
    }

    /// Adds one frame to every part, or to none on error. `frame_id` must be unique in the
    /// run (e.g. "08/000005").
    pub fn add_frame(&mut self, frame_id: &str, input: FrameInput<'_>) -> Result<()> {
        if self.frames.contains(frame_id) {
            return Err(MetricsError::DuplicateFrame {
                frame: frame_id.to_string(),
                context: String::new(),
            });
        }
        let FrameInput {
            dims,
            gt,
            pred,
            scores,
            ece,
        } = input;
        let ssc = self
            .ssc
            .stage(&self.ssc.count_frame(frame_id, dims, gt, pred)?, 1)?;
        let ece = match (&self.ece, ece) {
            (Some(e), Some(EceInput::Probs(p))) => {
                Some(e.stage(&e.frame_bins(frame_id, dims, p, gt)?, 1)?)
            }
            (Some(e), Some(EceInput::Bins(bins))) => Some(e.stage(bins, 1)?),
            (Some(_), None) => {
                return Err(MetricsError::Input {
                    frame: frame_id.to_string(),
                    detail:
                        "class probabilities are required because ECE is enabled in the run config"
                            .into(),
                });
            }
            (None, Some(_)) => {
                return Err(MetricsError::Input {
                    frame: frame_id.to_string(),
                    detail: "class probabilities were given but ECE is disabled in the run config \
                             (enable `ece` or pass none)"
                        .into(),
                });
            }
            (None, None) => None,
        };
        let ood = self.ood.stage_frame(frame_id, dims, gt, scores)?;
        self.ssc.apply(ssc);
        if let (Some(e), Some(state)) = (&mut self.ece, ece) {
            e.apply(state);
        }
        self.ood.apply(ood);
        self.frames.insert(frame_id.to_string());
        self.ood.maintain()
    }

    /// Adds everything of `other` (a shard of the same run). Exact. A frame present in both
    /// is an error and nothing is merged.
    pub fn merge(&mut self, other: RunAccumulator) -> Result<()> {
        if self.config != other.config {
            return Err(MetricsError::Mismatch {
                field: "run config",
                this: format!("{:?}", self.config),
                other: format!("{:?}", other.config),
            });
        }
        let common: Vec<&String> = self.frames.intersection(&other.frames).collect();
        if let Some(first) = common.first() {
            return Err(MetricsError::DuplicateFrame {
                frame: first.to_string(),
                context: format!(
                    " (in both accumulators of a merge; {} frame(s) in common)",
                    common.len()
                ),
            });
        }
        let ssc = self.ssc.stage_merge(&other.ssc)?;
        let ece = match (&self.ece, &other.ece) {
            (Some(a), Some(b)) => Some(a.stage_merge(b)?),
            _ => None,
        };
        let RunAccumulator {
            ood: other_ood,
            frames: other_frames,
            ..
        } = other;
        let ood = self.ood.stage_merge(other_ood)?;
        self.ssc.apply(ssc);
        if let (Some(e), Some(state)) = (&mut self.ece, ece) {
            e.apply(state);
        }
        self.ood.apply(ood);
        self.frames.extend(other_frames);
        self.ood.maintain()
    }

    /// Every metric of what was added so far.
    pub fn finish(&self) -> Result<RunMetrics> {
        Ok(RunMetrics {
            ssc: self.ssc.metrics(),
            ood: self.ood.finish()?,
            ece: self.ece.as_ref().map(|e| e.metrics()),
            ece_released: self.ece.as_ref().and_then(|e| e.metrics_released()),
            frames: self.frames.len() as u64,
        })
    }

    /// Saves the whole state into one file, atomically (see [`crate::state_file`]).
    pub fn save(&self, path: &Path) -> Result<()> {
        let run = RunState {
            ssc: self.ssc.state().clone(),
            ece: self.ece.as_ref().map(|e| e.state().clone()),
            frames: self.frames.iter().cloned().collect(),
        };
        let header = StateHeader::new("run", self.ood.state(), Some(run));
        write_state(path, &header, |w| self.ood.write_body(w, path))
    }

    /// Loads a file written by [`RunAccumulator::save`], checking that its parts agree. A
    /// file of format version 1 (before the released ECE protocol) loads with that
    /// protocol's figures unknown.
    pub fn load(path: &Path, spill: SpillConfig) -> Result<Self> {
        let bad = |detail: String| MetricsError::Format {
            path: path.to_path_buf(),
            detail,
        };
        let opened = open_state(path)?;
        let version = opened.version;
        let header = opened.header;
        let Some(run) = header.run.filter(|_| header.kind == "run") else {
            return Err(bad(format!(
                "kind {:?} holds no run accumulator (load it as an OOD accumulator)",
                header.kind
            )));
        };
        let ssc = SscAccumulator::from_state(run.ssc)?;
        let ece = match run.ece {
            Some(mut state) if version < 2 => {
                // Version 1 held no released-protocol bins; whatever it says is not read.
                state.released = None;
                Some(EceAccumulator::from_state(state)?)
            }
            Some(state) if state.released.is_none() => {
                return Err(bad(format!(
                    "format version {version} ECE state has no `released` bins; the file is damaged"
                )));
            }
            Some(state) => Some(EceAccumulator::from_state(state)?),
            None => None,
        };
        if let Some(e) = &ece
            && e.state().config != EceConfig::from_ssc(ssc.config())
        {
            return Err(bad(
                "the ECE configuration does not match the SSC configuration".into(),
            ));
        }
        let ood =
            OodAccumulator::from_parts(header.ood, opened.file, opened.body_offset, path, spill)?;
        let config = RunConfig {
            ssc: ssc.config().clone(),
            ood: ood.config().clone(),
            ece: ece.is_some(),
        };
        config.validate()?;
        let n = run.frames.len() as u64;
        let frames: BTreeSet<String> = run.frames.into_iter().collect();
        if frames.len() as u64 != n {
            return Err(bad("the frame list repeats a frame id".into()));
        }
        let ece_frames = ece.as_ref().map_or(n, |e| e.state().frames);
        if ssc.state().frames != n || ood.totals().frames != n || ece_frames != n {
            return Err(bad(format!(
                "frame counts disagree: {n} ids, SSC {}, OOD {}, ECE {ece_frames}",
                ssc.state().frames,
                ood.totals().frames
            )));
        }
        Ok(RunAccumulator {
            config,
            ssc,
            ood,
            ece,
            frames,
        })
    }
}
