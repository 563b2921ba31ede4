//! OOD detection metrics of a whole run: AuROC and AuPRC_r (two protocols) in one pass over
//! all scores, in bounded memory, mergeable exactly across shards (REFERENCE.md section 5).
//!
//! Per frame, [`frame::build_frame`] turns the scores into a sorted run of tie groups (one
//! entry per distinct score, with (positives, negatives) for AuROC and for every dilation
//! radius). Runs of frames are kept in memory, encoded, until they pass
//! [`SpillConfig::memory_budget_bytes`]; then they are k-way merged (equal scores summed) into
//! one zstd-compressed run in an unnamed temporary file of [`SpillConfig::dir`]. When
//! [`SpillConfig::fan_in`] spilled runs share a level, they are merged into one run of the next
//! level (size-tiered, LSM-style), which bounds both the number of open files and the total
//! merge work to O(n log n). [`OodAccumulator::finish`] k-way merges every run once and
//! integrates the curves ([`curves`]) on the stream. Memory holds at most the budget plus one
//! block per run, never all the scores of a run.
//!
//! Because every count is an exact integer and the merged stream is the same whatever the
//! frame order, sharding and spilling, the results are bit-identical across all of them.

mod bucket;
mod config;
mod curves;
mod dilate;
mod frame;
mod key;
mod merge;
mod radix;
mod run;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

pub use config::{MAX_RADII, MAX_RADIUS, OodConfig, SpillConfig};

use crate::error::{MetricsError, Result};
use crate::named::NamedValues;
use crate::state_file::{StateHeader, open_state, write_state};
use config::Layout;
use curves::Curves;
use frame::{FrameScratch, OodFrame, build_frame};
use merge::merge_runs;
use run::{DiskRun, MemRun, RunReader, RunWriter};

/// zstd level of the run inside a saved state file.
const SAVE_ZSTD_LEVEL: i32 = 3;

/// Whole-run counts of an [`OodAccumulator`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodTotals {
    /// Frames added.
    pub frames: u64,
    /// Grid voxels seen.
    pub voxels: u64,
    /// Voxels with GT == OOD id (dilation seeds, "#original OOD voxels").
    pub seeds: u64,
    /// Per label set (positives, negatives): AuROC first, then each radius in order.
    pub counts: Vec<u64>,
}

impl OodTotals {
    fn zero(stride: usize) -> Self {
        OodTotals {
            frames: 0,
            voxels: 0,
            seeds: 0,
            counts: vec![0; stride],
        }
    }

    fn checked_add(&self, other: &OodTotals) -> Result<OodTotals> {
        let of = || MetricsError::Overflow { what: "OOD totals" };
        Ok(OodTotals {
            frames: self.frames.checked_add(other.frames).ok_or_else(of)?,
            voxels: self.voxels.checked_add(other.voxels).ok_or_else(of)?,
            seeds: self.seeds.checked_add(other.seeds).ok_or_else(of)?,
            counts: self
                .counts
                .iter()
                .zip(&other.counts)
                .map(|(a, b)| a.checked_add(*b).ok_or_else(of))
                .collect::<Result<_>>()?,
        })
    }
}

/// The JSON part of a saved [`OodAccumulator`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodState {
    /// Protocol.
    pub config: OodConfig,
    /// Whole-run counts (checked against the run when it is read).
    pub totals: OodTotals,
    /// LSM level of the saved run.
    pub run_level: u32,
}

/// OOD figures of a run, fractions in [0, 1]; `None` (JSON null) where undefined (no
/// positives, or no negatives for AuROC).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodMetrics {
    /// AuROC on the undilated labels.
    pub auroc: Option<f64>,
    /// AuPRC_r, released protocol, by radius name in metres ("0.8", "1.0", "1.2").
    pub auprc_r_released: NamedValues<Option<f64>>,
    /// AuPRC_r, standard average precision, by radius name.
    pub auprc_r_standard: NamedValues<Option<f64>>,
    /// Voxels evaluated for AuROC (GT != 255), all frames.
    pub voxels: u64,
    /// AuROC positives (GT in the OOD range).
    pub positives: u64,
    /// Voxels with GT == OOD id (half the released AuPRC_r recall denominator).
    pub seeds: u64,
    /// AuPRC_r positives after dilation, by radius name (the standard recall denominator).
    pub dilated_positives: NamedValues<u64>,
}

/// Diagnostics of the run storage.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OodStats {
    /// Frame runs held in memory.
    pub pending_runs: usize,
    /// Their encoded bytes.
    pub pending_bytes: usize,
    /// Levels of the runs on disk (spilled or loaded).
    pub disk_levels: Vec<u32>,
    /// Spills so far.
    pub spills: u64,
    /// Merges of spilled runs into a higher level so far.
    pub compactions: u64,
}

/// Accumulates OOD scores frame by frame (see the module documentation).
#[derive(Debug)]
pub struct OodAccumulator {
    config: OodConfig,
    spill: SpillConfig,
    layout: Layout,
    totals: OodTotals,
    pending: Vec<MemRun>,
    pending_bytes: usize,
    disk: Vec<DiskRun>,
    scratch: FrameScratch,
    spills: u64,
    compactions: u64,
}

/// A frame or a merge, checked and ready to be applied without any possible failure.
pub(crate) struct OodStaged {
    totals: OodTotals,
    pending: Vec<MemRun>,
    disk: Vec<DiskRun>,
}

impl OodAccumulator {
    /// An empty accumulator.
    pub fn new(config: OodConfig, spill: SpillConfig) -> Result<Self> {
        config.validate()?;
        spill.validate()?;
        let layout = Layout::new(&config);
        let totals = OodTotals::zero(layout.stride);
        Ok(OodAccumulator {
            config,
            spill,
            layout,
            totals,
            pending: Vec::new(),
            pending_bytes: 0,
            disk: Vec::new(),
            scratch: FrameScratch::default(),
            spills: 0,
            compactions: 0,
        })
    }

    /// The protocol.
    pub fn config(&self) -> &OodConfig {
        &self.config
    }

    /// Whole-run counts so far.
    pub fn totals(&self) -> &OodTotals {
        &self.totals
    }

    /// Where the runs are.
    pub fn stats(&self) -> OodStats {
        OodStats {
            pending_runs: self.pending.len(),
            pending_bytes: self.pending_bytes,
            disk_levels: self.disk.iter().map(|d| d.level).collect(),
            spills: self.spills,
            compactions: self.compactions,
        }
    }

    /// Adds one frame: `gt` training ids and `scores` (higher = more anomalous), C order over
    /// (x, y, z) of a grid `dims`. A NaN score or an invalid label is an error naming the frame
    /// and voxel, and adds nothing. An I/O error while spilling leaves the frame counted and
    /// the accumulator consistent.
    pub fn add_frame(
        &mut self,
        frame: &str,
        dims: [usize; 3],
        gt: &[u8],
        scores: &[f32],
    ) -> Result<()> {
        let staged = self.stage_frame(frame, dims, gt, scores)?;
        self.apply(staged);
        self.maintain()
    }

    pub(crate) fn stage_frame(
        &mut self,
        frame: &str,
        dims: [usize; 3],
        gt: &[u8],
        scores: &[f32],
    ) -> Result<OodStaged> {
        let OodFrame {
            run,
            counts,
            seeds,
            voxels,
        } = build_frame(
            frame,
            &self.layout,
            &self.config.labels,
            &self.config.radii,
            dims,
            gt,
            scores,
            &mut self.scratch,
        )?;
        let totals = self.totals.checked_add(&OodTotals {
            frames: 1,
            voxels,
            seeds,
            counts,
        })?;
        Ok(OodStaged {
            totals,
            pending: vec![run],
            disk: Vec::new(),
        })
    }

    pub(crate) fn stage_merge(&self, other: OodAccumulator) -> Result<OodStaged> {
        if self.config != other.config {
            return Err(MetricsError::Mismatch {
                field: "ood config",
                this: format!("{:?}", self.config),
                other: format!("{:?}", other.config),
            });
        }
        let totals = self.totals.checked_add(&other.totals)?;
        Ok(OodStaged {
            totals,
            pending: other.pending,
            disk: other.disk,
        })
    }

    pub(crate) fn apply(&mut self, staged: OodStaged) {
        self.totals = staged.totals;
        for run in staged.pending {
            self.pending_bytes += run.bytes.len();
            self.pending.push(run);
        }
        self.disk.extend(staged.disk);
    }

    /// Spills when over budget, then merges full levels.
    pub(crate) fn maintain(&mut self) -> Result<()> {
        if self.pending_bytes > self.spill.memory_budget_bytes {
            self.spill_pending()?;
        }
        self.compact()
    }

    /// Adds everything of `other` (same protocol). Exact: the merged accumulator gives the
    /// same metrics, bit for bit, as one that saw all frames.
    pub fn merge(&mut self, other: OodAccumulator) -> Result<()> {
        let staged = self.stage_merge(other)?;
        self.apply(staged);
        self.maintain()
    }

    fn spill_pending(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let mems: Vec<&MemRun> = self.pending.iter().collect();
        let run = spill_file(&self.spill, self.layout.stride, &mems, &[], 0)?;
        self.disk.push(run);
        self.pending.clear();
        self.pending_bytes = 0;
        self.spills += 1;
        Ok(())
    }

    fn compact(&mut self) -> Result<()> {
        loop {
            let mut levels: Vec<u32> = self.disk.iter().map(|d| d.level).collect();
            levels.sort_unstable();
            let full = levels
                .chunk_by(|a, b| a == b)
                .find(|g| g.len() >= self.spill.fan_in)
                .map(|g| g[0]);
            let Some(level) = full else { return Ok(()) };
            let (inputs, rest): (Vec<DiskRun>, Vec<DiskRun>) = std::mem::take(&mut self.disk)
                .into_iter()
                .partition(|d| d.level == level);
            let refs: Vec<&DiskRun> = inputs.iter().collect();
            match spill_file(&self.spill, self.layout.stride, &[], &refs, level + 1) {
                Ok(run) => {
                    self.disk = rest;
                    self.disk.push(run);
                    self.compactions += 1;
                }
                Err(e) => {
                    self.disk = rest;
                    self.disk.extend(inputs);
                    return Err(e);
                }
            }
        }
    }

    fn readers(&self) -> Result<Vec<RunReader<'_>>> {
        let stride = self.layout.stride;
        let mut readers: Vec<RunReader> = self
            .pending
            .iter()
            .map(|m| RunReader::mem(m, stride))
            .collect();
        for d in &self.disk {
            readers.push(RunReader::disk(d, stride)?);
        }
        Ok(readers)
    }

    /// The metrics of everything added so far (one k-way merge over all runs; the
    /// accumulator is unchanged and can take more frames afterwards).
    pub fn finish(&self) -> Result<OodMetrics> {
        let mut readers = self.readers()?;
        let mut curves = Curves::new(&self.totals.counts, self.totals.seeds);
        merge_runs(&mut readers, self.layout.stride, |_, c| {
            curves.push(c);
            Ok(())
        })?;
        let areas = curves.finish();
        if areas.stream_totals != self.totals.counts {
            return Err(MetricsError::Corrupt {
                source_name: "the accumulator's runs".to_string(),
                detail: format!(
                    "counts in the runs {:?} differ from the recorded totals {:?}",
                    areas.stream_totals, self.totals.counts
                ),
            });
        }
        let names = self.config.radius_names();
        let c = &self.totals.counts;
        Ok(OodMetrics {
            auroc: areas.auroc,
            auprc_r_released: NamedValues(names.iter().cloned().zip(areas.released).collect()),
            auprc_r_standard: NamedValues(names.iter().cloned().zip(areas.standard).collect()),
            voxels: c[0] + c[1],
            positives: c[0],
            seeds: self.totals.seeds,
            dilated_positives: NamedValues(
                names
                    .iter()
                    .cloned()
                    .enumerate()
                    .map(|(i, n)| (n, c[2 + 2 * i]))
                    .collect(),
            ),
        })
    }

    pub(crate) fn state(&self) -> OodState {
        let max_level = self.disk.iter().map(|d| d.level).max().unwrap_or(0);
        let runs = self.disk.len() + self.pending.len();
        OodState {
            config: self.config.clone(),
            totals: self.totals.clone(),
            run_level: if runs > 1 { max_level + 1 } else { max_level },
        }
    }

    /// Writes the merged run of everything (the body of a state file).
    pub(crate) fn write_body(&self, w: &mut BufWriter<&File>, path: &Path) -> Result<()> {
        let mut readers = self.readers()?;
        write_merged(&mut readers, self.layout.stride, w, SAVE_ZSTD_LEVEL)
            .map_err(|e| e.into_error(path, "writing the score run of the state file"))?;
        Ok(())
    }

    /// Saves the whole state into one file (atomically). See [`crate::state_file`].
    pub fn save(&self, path: &Path) -> Result<()> {
        let header = StateHeader::new("ood", self.state(), None);
        write_state(path, &header, |w| self.write_body(w, path))
    }

    /// Loads a state saved by [`OodAccumulator::save`] (or the OOD part of a
    /// [`crate::RunAccumulator`] file). The run stays in the file (its handle is kept open)
    /// and is read when merged or finished.
    pub fn load(path: &Path, spill: SpillConfig) -> Result<Self> {
        let opened = open_state(path)?;
        Self::from_parts(
            opened.header.ood,
            opened.file,
            opened.body_offset,
            path,
            spill,
        )
    }

    pub(crate) fn from_parts(
        state: OodState,
        file: File,
        offset: u64,
        path: &Path,
        spill: SpillConfig,
    ) -> Result<Self> {
        let mut acc = OodAccumulator::new(state.config, spill)?;
        if state.totals.counts.len() != acc.layout.stride {
            return Err(MetricsError::Format {
                path: path.to_path_buf(),
                detail: format!(
                    "totals hold {} counts, the protocol needs {}",
                    state.totals.counts.len(),
                    acc.layout.stride
                ),
            });
        }
        acc.totals = state.totals;
        acc.disk.push(DiskRun {
            file,
            offset,
            level: state.run_level,
            origin: format!("state file {}", path.display()),
        });
        Ok(acc)
    }
}

/// Failure of [`write_merged`]: a run could not be read, or the output not written.
enum WriteError {
    Read(MetricsError),
    Write(std::io::Error),
}

impl WriteError {
    fn into_error(self, path: &Path, action: &'static str) -> MetricsError {
        match self {
            WriteError::Read(e) => e,
            WriteError::Write(e) => MetricsError::io(path, action, e),
        }
    }
}

fn write_merged<W: Write>(
    readers: &mut [RunReader<'_>],
    stride: usize,
    w: W,
    level: i32,
) -> std::result::Result<W, WriteError> {
    let mut writer = RunWriter::new(w, level, stride).map_err(WriteError::Write)?;
    // The sink must return a MetricsError; the I/O error itself is kept aside and reported
    // as such (the placeholder error only stops the merge).
    let mut write_err = None;
    let merged = merge_runs(readers, stride, |k, c| {
        writer.push(k, c).map_err(|e| {
            let msg = e.to_string();
            write_err = Some(e);
            MetricsError::Corrupt {
                source_name: "the output run".into(),
                detail: msg,
            }
        })
    });
    if let Some(e) = write_err {
        return Err(WriteError::Write(e));
    }
    merged.map_err(WriteError::Read)?;
    writer.finish().map_err(WriteError::Write)
}

/// Merges the given runs into a new unnamed temporary file.
fn spill_file(
    spill: &SpillConfig,
    stride: usize,
    mems: &[&MemRun],
    disks: &[&DiskRun],
    level: u32,
) -> Result<DiskRun> {
    let dir = spill.dir();
    let file = tempfile::tempfile_in(&dir)
        .map_err(|e| MetricsError::io(&dir, "creating a spill file", e))?;
    let mut readers: Vec<RunReader> = mems.iter().map(|m| RunReader::mem(m, stride)).collect();
    for d in disks {
        readers.push(RunReader::disk(d, stride)?);
    }
    let w = BufWriter::with_capacity(1 << 20, file);
    let w = write_merged(&mut readers, stride, w, spill.zstd_level)
        .map_err(|e| e.into_error(&dir, "writing a spill file"))?;
    let file = w
        .into_inner()
        .map_err(|e| MetricsError::io(&dir, "flushing a spill file", e.into_error()))?;
    Ok(DiskRun {
        file,
        offset: 0,
        level,
        origin: format!("a spill file in {}", dir.display()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::LabelConfig;

    fn acc(radii: Vec<u32>) -> OodAccumulator {
        OodAccumulator::new(
            OodConfig {
                radii,
                voxel_size: 0.2,
                labels: LabelConfig::default(),
            },
            SpillConfig::default(),
        )
        .unwrap()
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    /// Grid 1 x 1 x 5, radius 1 (named "0.2"):
    ///   z:      0    1    2    3    4
    ///   gt:     0    20   0    0    255
    ///   score:  0.5  0.9  0.1  0.5  0.7
    /// Dilation of the seed z1 by 1 covers z0..z2: z0, z2 (GT 0) become positives; z3 stays a
    /// negative; z4 (255, not covered) is dropped. Positives after dilation 3, seeds 1.
    /// Ranking: 0.9 {z1 +} -> tp 1 fp 0, P 1; 0.5 {z0 +, z3 -} -> tp 2 fp 1, P 2/3;
    ///          0.1 {z2 +} -> tp 3 fp 1, P 3/4.
    /// standard: R = 1/3, 2/3, 1 -> AP = (1 + 2/3 + 3/4) / 3 = 29/36.
    /// released: R = tp / 2 = 0.5, 1, 1.5 -> 0.5 (1 + 2/3) / 2 + 0.5 (2/3 + 3/4) / 2 = 37/48.
    /// AuROC (undilated; z1 positive, z0 z2 z3 negative, z4 dropped): the positive outranks
    /// every negative -> 1.
    #[test]
    fn hand_worked_dilation_and_protocols() {
        let mut a = acc(vec![1]);
        a.add_frame(
            "f",
            [1, 1, 5],
            &[0, 20, 0, 0, 255],
            &[0.5, 0.9, 0.1, 0.5, 0.7],
        )
        .unwrap();
        let m = a.finish().unwrap();
        assert!(close(m.auroc, 1.0), "{m:?}");
        assert!(
            close(*m.auprc_r_standard.get("0.2").unwrap(), 29.0 / 36.0),
            "{m:?}"
        );
        assert!(
            close(*m.auprc_r_released.get("0.2").unwrap(), 37.0 / 48.0),
            "{m:?}"
        );
        assert_eq!((m.voxels, m.positives, m.seeds), (4, 1, 1));
        assert_eq!(m.dilated_positives.get("0.2"), Some(&3));
    }

    /// Grid 1 x 1 x 6, radius 1:
    ///   z:      0     1    2    3    4     5
    ///   gt:     255   20   21   0    0     255
    ///   score:  0.3   0.8  0.9  0.3  0.85  0.95
    /// Dilation covers z0..z2: z0 (255) becomes an evaluated positive; z2 (21) stays a
    /// negative for AuPRC; z5 (255, not covered) is dropped. Positives 2 (z0, z1), seeds 1.
    /// Ranking: 0.9 {z2 -} P 0; 0.85 {z4 -} P 0; 0.8 {z1 +} tp 1 fp 2, P 1/3;
    ///          0.3 {z0 +, z3 -} tp 2 fp 3, P 2/5.
    /// standard: R 0, 0, 1/2, 1 -> AP = (1/2)(1/3) + (1/2)(2/5) = 11/30.
    /// released: R = tp / 2: 0, 0, 1/2, 1 -> (1/2)(0 + 1/3)/2 + (1/2)(1/3 + 2/5)/2 = 4/15.
    /// AuROC: positives z1 (0.8), z2 (GT 21, 0.9); negatives z3 (0.3), z4 (0.85); 255 dropped.
    /// Pairs won: 0.9 > both, 0.8 > 0.3 only -> 3/4.
    #[test]
    fn hand_worked_ignore_inside_dilation_and_other_ood_ids() {
        let mut a = acc(vec![1]);
        a.add_frame(
            "f",
            [1, 1, 6],
            &[255, 20, 21, 0, 0, 255],
            &[0.3, 0.8, 0.9, 0.3, 0.85, 0.95],
        )
        .unwrap();
        let m = a.finish().unwrap();
        assert!(close(m.auroc, 0.75), "{m:?}");
        assert!(
            close(*m.auprc_r_standard.get("0.2").unwrap(), 11.0 / 30.0),
            "{m:?}"
        );
        assert!(
            close(*m.auprc_r_released.get("0.2").unwrap(), 4.0 / 15.0),
            "{m:?}"
        );
        assert_eq!(m.dilated_positives.get("0.2"), Some(&2));
    }

    /// One positive at -0.0, one negative at 0.0: the same score, one tie group -> AuROC 1/2
    /// (were they ordered, it would be 0 or 1). Equal scores of different frames also tie.
    #[test]
    fn negative_zero_and_cross_frame_ties() {
        let mut a = acc(vec![]);
        a.add_frame("f", [1, 1, 2], &[20, 0], &[-0.0, 0.0]).unwrap();
        assert!(close(a.finish().unwrap().auroc, 0.5));
        let mut b = acc(vec![]);
        b.add_frame("1", [1, 1, 1], &[20], &[0.5]).unwrap();
        b.add_frame("2", [1, 1, 1], &[0], &[0.5]).unwrap();
        assert!(close(b.finish().unwrap().auroc, 0.5));
    }

    #[test]
    fn nan_and_invalid_labels_are_errors_that_add_nothing() {
        let mut a = acc(vec![1]);
        let e = a
            .add_frame(
                "09_VAA/000042",
                [1, 1, 3],
                &[0, 20, 0],
                &[0.1, f32::NAN, 0.2],
            )
            .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("09_VAA/000042") && msg.contains("voxel 1") && msg.contains("NaN"),
            "{msg}"
        );
        assert_eq!(a.totals().frames, 0);
        let mut narrow = OodAccumulator::new(
            OodConfig {
                labels: LabelConfig {
                    ood_id: 20,
                    ood_range: [20, 30],
                },
                ..OodConfig::default()
            },
            SpillConfig::default(),
        )
        .unwrap();
        let e = narrow
            .add_frame("f", [1, 1, 2], &[0, 40], &[0.1, 0.2])
            .unwrap_err();
        assert!(
            matches!(
                e,
                MetricsError::InvalidLabel {
                    value: 40,
                    index: 1,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(narrow.finish().unwrap().voxels, 0);
    }

    #[test]
    fn tiny_budget_spills_and_compacts_with_identical_results() {
        let dir = tempfile::tempdir().unwrap();
        let spill = SpillConfig {
            memory_budget_bytes: 1,
            dir: Some(dir.path().into()),
            fan_in: 3,
            zstd_level: 1,
        };
        let mut small = OodAccumulator::new(
            OodConfig {
                radii: vec![1, 2],
                ..OodConfig::default()
            },
            spill,
        )
        .unwrap();
        let mut big = OodAccumulator::new(
            OodConfig {
                radii: vec![1, 2],
                ..OodConfig::default()
            },
            SpillConfig::default(),
        )
        .unwrap();
        let mut s = 5u64;
        for f in 0..10 {
            let gt: Vec<u8> = (0..60)
                .map(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    [0u8, 0, 3, 20, 255, 0][(s >> 61) as usize % 6]
                })
                .collect();
            let scores: Vec<f32> = (0..60)
                .map(|i| ((i * 7 + f * 3) % 11) as f32 / 11.0)
                .collect();
            small
                .add_frame(&f.to_string(), [5, 4, 3], &gt, &scores)
                .unwrap();
            big.add_frame(&f.to_string(), [5, 4, 3], &gt, &scores)
                .unwrap();
        }
        let st = small.stats();
        assert_eq!(st.spills, 10);
        assert!(st.compactions >= 3, "{st:?}");
        assert!(st.disk_levels.len() < 6, "{st:?}");
        assert_eq!(big.stats().spills, 0);
        assert_eq!(small.finish().unwrap(), big.finish().unwrap());
    }
}
