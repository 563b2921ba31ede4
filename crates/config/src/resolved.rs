//! [`ResolvedPipeline`]: a pipeline with every default applied, every path made absolute and
//! checked, the frames of the run listed and the size of every edge's messages computed. The
//! orchestrator writes it as JSON and passes the file to each stage process
//! (`proood stage <name> --config FILE`), so every process of a run sees the same plan.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use proood_model::ScoreOptions;

use crate::edges::EdgePlan;
use crate::error::ConfigError;
pub use crate::file::{DepthSource, OnFrameError, Transport};

/// The seven stages, in stream order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageName {
    /// Images, calibration and ground truth of each frame.
    Decode,
    /// Depth maps.
    Depth,
    /// 2D encoder, FLoSP, depth-guided proposal.
    Lift,
    /// Prototype refinement (PGSI, PGTM).
    Refine,
    /// 3D network, SSC head, tail head.
    Backbone,
    /// OOD score(s); writes the per-frame outputs.
    Score,
    /// Metrics and the report.
    Metrics,
}

impl StageName {
    /// Every stage in stream order.
    pub const ALL: [StageName; 7] = [
        StageName::Decode,
        StageName::Depth,
        StageName::Lift,
        StageName::Refine,
        StageName::Backbone,
        StageName::Score,
        StageName::Metrics,
    ];

    /// Lower-case name (`"decode"`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            StageName::Decode => "decode",
            StageName::Depth => "depth",
            StageName::Lift => "lift",
            StageName::Refine => "refine",
            StageName::Backbone => "backbone",
            StageName::Score => "score",
            StageName::Metrics => "metrics",
        }
    }

    /// Position in the stream (0 = decode).
    pub fn index(self) -> usize {
        StageName::ALL.iter().position(|s| *s == self).unwrap_or(0)
    }

    /// The stage before this one.
    pub fn upstream(self) -> Option<StageName> {
        self.index().checked_sub(1).map(|i| StageName::ALL[i])
    }

    /// The stage after this one.
    pub fn downstream(self) -> Option<StageName> {
        StageName::ALL.get(self.index() + 1).copied()
    }

    /// Name of the edge into this stage (`"<upstream>-<this>"`).
    pub fn input_edge(self) -> Option<String> {
        self.upstream().map(|u| edge_name(u, self))
    }

    /// Name of the edge out of this stage.
    pub fn output_edge(self) -> Option<String> {
        self.downstream().map(|d| edge_name(self, d))
    }
}

impl std::fmt::Display for StageName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for StageName {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<StageName, ConfigError> {
        StageName::ALL
            .into_iter()
            .find(|n| n.as_str() == s)
            .ok_or_else(|| ConfigError::UnknownStage {
                name: s.to_owned(),
                valid: StageName::ALL
                    .iter()
                    .map(|n| n.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}

fn one() -> usize {
    1
}

/// One process (or thread) of a stage: the stage and which of its replicas.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct StageInstance {
    /// The stage.
    pub name: StageName,
    /// 0-based replica.
    pub replica: usize,
    /// Replicas of the stage.
    pub replicas: usize,
}

impl StageInstance {
    /// The replica as the transports' lane rule sees it.
    pub fn replica(self) -> proood_runtime::transport::Replica {
        proood_runtime::transport::Replica {
            index: self.replica,
            count: self.replicas,
        }
    }
}

/// `score` for a stage of one replica, `score.1` for replica 1 of several.
impl std::fmt::Display for StageInstance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.replicas <= 1 {
            write!(f, "{}", self.name)
        } else {
            write!(f, "{}.{}", self.name, self.replica)
        }
    }
}

/// The edge name between two stages.
pub fn edge_name(from: StageName, to: StageName) -> String {
    format!("{from}-{to}")
}

/// One shard of a run: frames `[index * N / count, (index + 1) * N / count)` of the run's
/// N frames in stream order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based shard index.
    pub index: u32,
    /// Number of shards.
    pub count: u32,
}

/// The frames of a whole run, every shard together: their number and a digest of the list.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WholeRun {
    /// Frames over all sequences.
    pub frames: u64,
    /// SHA-256 (hex) of `<sequence> <frame>` lines of every frame in stream order.
    pub digest: String,
}

impl WholeRun {
    /// Of `frames` ((sequence name, frame) in stream order).
    pub fn of<'a>(frames: impl Iterator<Item = (&'a str, u32)>) -> WholeRun {
        use sha2::Digest;
        let mut hash = sha2::Sha256::new();
        let mut n = 0;
        for (seq, f) in frames {
            hash.update(format!("{seq} {f}\n").as_bytes());
            n += 1;
        }
        WholeRun {
            frames: n,
            digest: hash.finalize().iter().map(|b| format!("{b:02x}")).collect(),
        }
    }
}

/// Settings of one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageSettings {
    /// Which stage.
    pub name: StageName,
    /// Threads (libtorch intra-op threads; decode: PNG decoding threads).
    pub threads: usize,
    /// libtorch device name.
    pub device: String,
    /// What a model stage computes in (float32 for the others).
    #[serde(default)]
    pub precision: proood_model::Precision,
    /// Capacity of the input queue (0 for decode, which has none), per replica.
    pub queue_depth: usize,
    /// Processes (threads) of this stage; 1 for decode and metrics, and in `sequential`.
    #[serde(default = "one")]
    pub replicas: usize,
    /// decode: frames decoded ahead.
    pub prefetch: usize,
    /// depth: a TorchScript depth model instead of the precomputed maps.
    pub model: Option<PathBuf>,
    /// depth: the configured source and the stereo matcher's settings (other stages:
    /// `None`); each sequence's resolved source is its plan's [`SequencePlan::depth`].
    pub depth: Option<DepthSettings>,
}

/// The depth stage's settings beyond threads and device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthSettings {
    /// `stages.depth.source` as configured (`Model` when `stages.depth.model` is set);
    /// `None`: chosen per sequence from what it has.
    pub source: Option<DepthSource>,
    /// Stereo: the nearest depth searched, metres.
    pub min_depth: f64,
}

/// `stages.depth.min_depth` when not given, metres; also `proood depth --min-depth`'s, so
/// both write the same maps by default.
pub const DEFAULT_MIN_DEPTH: f64 = 2.5;

/// One sequence of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequencePlan {
    /// Name (`"07"`).
    pub name: String,
    /// Camera image size (width, height) of its first frame; every frame must match.
    pub image_size: (u32, u32),
    /// Frames of this run (after the frame range and the shard), in order.
    pub selected: Vec<u32>,
    /// Frames to stream now: `selected` minus those complete from an earlier run (`--resume`).
    pub todo: Vec<u32>,
    /// Where its depth maps come from.
    pub depth: DepthSource,
}

/// The model facts the stages and the edge sizes depend on (read from the checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFacts {
    /// Which network the checkpoint holds.
    pub network: proood_model::NetworkKind,
    /// Preset name stored in the checkpoint.
    pub name: String,
    /// Label grid [X, Y, Z].
    pub label_grid: [i64; 3],
    /// Feature grid [x, y, z].
    pub feature_grid: [i64; 3],
    /// Feature channels C.
    pub channels: i64,
    /// Classes K.
    pub classes: i64,
    /// Whether the SSC head takes the label-grid depth hits (`backbone.head_depth_hits`):
    /// then lift sends `label_hits` and refine carries it on to the backbone.
    pub label_hits: bool,
    /// Edge of a label voxel, metres.
    pub voxel_size: f64,
}

/// A fully resolved pipeline (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResolvedPipeline {
    /// The pipeline.toml it came from, if any.
    pub source: Option<PathBuf>,
    /// Output root of the per-frame files.
    pub out: PathBuf,
    /// Where the run's own files go (`report.*`, `metrics.state`, `profile.json`): `out`, or
    /// `out/shard-<i>-of-<n>` for a shard.
    pub run_dir: PathBuf,
    /// Transport.
    pub transport: Transport,
    /// Failing frames.
    pub on_frame_error: OnFrameError,
    /// Watchdog of every blocking wait, seconds.
    pub watchdog_s: u64,
    /// Write timeline.svg and trace.json.
    pub profile: bool,
    /// Whether frames complete from an earlier run are kept (not recomputed).
    pub resume: bool,
    /// The shard, if any.
    pub shard: Option<Shard>,
    /// The frames of the whole run before the shard took its share (the same for every
    /// shard of a run).
    #[serde(default)]
    pub whole_run: WholeRun,
    /// Dataset root.
    pub dataset_root: PathBuf,
    /// Descriptor: built-in name or absolute path of a `.toml`.
    pub descriptor: String,
    /// Descriptor name (for reports).
    pub dataset_name: String,
    /// Label grid of the dataset.
    pub grid: [usize; 3],
    /// Sequences.
    pub sequences: Vec<SequencePlan>,
    /// Checkpoint (absolute).
    pub checkpoint: PathBuf,
    /// The checkpoint as the user wrote it (for reports).
    pub checkpoint_display: String,
    /// Model facts.
    pub model: ModelFacts,
    /// The score options: methods (the first written to `ood/` and evaluated), EchoOOD's
    /// form, the unseen-space floor and the depth-conflict rule.
    pub score: ScoreOptions,
    /// AuPRC_r radii in metres.
    pub radii_m: Vec<f64>,
    /// Stage settings in stream order.
    pub stages: Vec<StageSettings>,
    /// Edges in stream order.
    pub edges: Vec<EdgePlan>,
    /// `[outputs]`: candidates and previews.
    pub outputs: OutputSettings,
    /// The run's MCAP recording (`[outputs] mcap = true` or `--mcap FILE`), if any.
    pub mcap: Option<McapOutput>,
    /// What the run says once on stderr before it starts (a sequence's depth source chosen
    /// because it has no precomputed maps).
    #[serde(default)]
    pub notices: Vec<String>,
}

/// Where the metrics stage records the run as MCAP (see `proood-mcap`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum McapOutput {
    /// `<dir>/<seq>.mcap` per sequence (`<seq>.shard-<i>-of-<n>.mcap` for a shard).
    PerSequence(PathBuf),
    /// One file (a run of one sequence).
    File(PathBuf),
}

impl McapOutput {
    /// The recording of sequence `seq` in a run of shard `shard`.
    pub fn path(&self, seq: &str, shard: Option<Shard>) -> PathBuf {
        match (self, shard) {
            (McapOutput::File(p), _) => p.clone(),
            (McapOutput::PerSequence(d), None) => d.join(format!("{seq}.mcap")),
            (McapOutput::PerSequence(d), Some(Shard { index, count })) => {
                d.join(format!("{seq}.shard-{index}-of-{count}.mcap"))
            }
        }
    }
}

/// The resolved `[outputs]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSettings {
    /// Candidate voxels have score > this.
    pub candidates_threshold: f32,
    /// Smallest candidate, voxels.
    pub candidates_min_voxels: usize,
    /// Write preview pictures and contact sheets.
    pub previews: bool,
}

impl Default for OutputSettings {
    fn default() -> Self {
        OutputSettings {
            candidates_threshold: proood_labelling::DEFAULT_THRESHOLD,
            candidates_min_voxels: proood_labelling::DEFAULT_MIN_VOXELS,
            previews: false,
        }
    }
}

impl OutputSettings {
    /// The candidates' parameters.
    pub fn candidate_params(&self) -> proood_labelling::CandidateParams {
        proood_labelling::CandidateParams {
            threshold: self.candidates_threshold,
            min_voxels: self.candidates_min_voxels,
        }
    }
}

impl ResolvedPipeline {
    /// Reads a file written by [`ResolvedPipeline::save`].
    pub fn load(path: &Path) -> Result<ResolvedPipeline, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.to_owned(),
            source: e,
        })?;
        serde_json::from_str(&text).map_err(|e| ConfigError::ResolvedFile {
            path: path.to_owned(),
            detail: e.to_string(),
        })
    }

    /// Writes it as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| ConfigError::ResolvedFile {
            path: path.to_owned(),
            detail: e.to_string(),
        })?;
        proood_formats::atomic::write_bytes(path, text.as_bytes())?;
        Ok(())
    }

    /// The dataset descriptor.
    pub fn dataset(&self) -> Result<proood_formats::dataset::Dataset, ConfigError> {
        Ok(proood_formats::dataset::Dataset::by_name_or_path(
            &self.descriptor,
        )?)
    }

    /// Settings of one stage.
    pub fn stage(&self, name: StageName) -> &StageSettings {
        // `stages` holds all seven in order (built by resolve).
        &self.stages[name.index()]
    }

    /// Every process (thread) of the run, in stream order: each stage's replicas in turn.
    pub fn instances(&self) -> Vec<StageInstance> {
        StageName::ALL
            .into_iter()
            .flat_map(|name| {
                let replicas = self.replicas(name);
                (0..replicas).map(move |replica| StageInstance {
                    name,
                    replica,
                    replicas,
                })
            })
            .collect()
    }

    /// Replicas of a stage.
    pub fn replicas(&self, name: StageName) -> usize {
        self.stage(name).replicas.max(1)
    }

    /// The lanes of an edge: `(upstream replica, downstream replica, lane name)`.
    pub fn lanes(&self, edge: &EdgePlan) -> Vec<(usize, usize, String)> {
        let (a, b) = (self.replicas(edge.from), self.replicas(edge.to));
        proood_runtime::transport::lanes::lanes(a, b)
            .into_iter()
            .map(|(k, r)| {
                (
                    k,
                    r,
                    proood_runtime::transport::lanes::lane_name(&edge.name, a, b, (k, r)),
                )
            })
            .collect()
    }

    /// The shared memory every queue of the run preallocates with `transport = "shm"`: each
    /// edge's, once per lane.
    pub fn shm_bytes(&self) -> u64 {
        self.edges
            .iter()
            .map(|e| {
                proood_runtime::transport::shm::edge_shm_bytes(e.depth, e.max_message_len)
                    * self.lanes(e).len() as u64
            })
            .sum()
    }

    /// The edge into a stage.
    pub fn input_edge(&self, name: StageName) -> Option<&EdgePlan> {
        self.edges.iter().find(|e| e.to == name)
    }

    /// The edge out of a stage.
    pub fn output_edge(&self, name: StageName) -> Option<&EdgePlan> {
        self.edges.iter().find(|e| e.from == name)
    }

    /// The edge out of a stage, which must exist (every stage but metrics has one).
    pub fn edge_out(&self, name: StageName) -> Result<&EdgePlan, ConfigError> {
        self.output_edge(name)
            .ok_or_else(|| ConfigError::Internal(format!("stage {name} has no output edge")))
    }

    /// The primary score method (written to `ood/`, evaluated).
    pub fn primary_method(&self) -> proood_model::ScoreMethod {
        self.score.primary()
    }

    /// Frames streamed now, over all sequences.
    pub fn frames_todo(&self) -> usize {
        self.sequences.iter().map(|s| s.todo.len()).sum()
    }

    /// Frames of the run, over all sequences.
    pub fn frames_selected(&self) -> usize {
        self.sequences.iter().map(|s| s.selected.len()).sum()
    }

    /// The per-frame output files.
    pub fn output_layout(&self) -> proood_outputs::OutputLayout {
        proood_outputs::OutputLayout::new(&self.out)
    }

    /// Where the run's own files go (`report.*`, `metrics.state`, `profile.json`).
    pub fn run_layout(&self) -> proood_outputs::OutputLayout {
        proood_outputs::OutputLayout::new(&self.run_dir)
    }

    /// The extra score methods' names (their maps go to `ood-<method>/`).
    pub fn extra_methods(&self) -> Vec<&'static str> {
        self.score
            .methods
            .iter()
            .skip(1)
            .map(|m| m.name())
            .collect()
    }

    /// Whether every file of a frame exists (see [`proood_outputs::OutputLayout::is_complete`]).
    pub fn frame_complete(&self, seq: &str, frame: u32, has_gt: bool) -> bool {
        self.output_layout()
            .is_complete(seq, frame, &self.extra_methods(), has_gt)
    }

    /// The libtorch device of a stage (validated when resolved).
    pub fn device(&self, stage: StageName) -> Result<tch::Device, ConfigError> {
        crate::device::parse_device(&self.stage(stage).device)
    }

    /// The sequence name of a message's sequence index.
    pub fn sequence_name(&self, index: u64) -> Option<&str> {
        self.sequences.get(index as usize).map(|s| s.name.as_str())
    }

    /// `run_dir/.proood/`: the resolved pipeline, the run record.
    pub fn control_dir(&self) -> PathBuf {
        self.run_dir.join(".proood")
    }
}
