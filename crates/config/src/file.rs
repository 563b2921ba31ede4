//! `pipeline.toml` as written by a user: typed structs that reject unknown keys
//! (`deny_unknown_fields`), every field optional with its default documented here. Nothing is
//! checked against the disk here; [`crate::resolve`] does that and produces the
//! [`ResolvedPipeline`](crate::ResolvedPipeline) the rest of the code receives.
//!
//! Relative paths in the file are relative to the directory holding the file; paths given on
//! the command line are relative to the working directory.
//!
//! The module needs only serde, clap and the score names (`proood_model::score::names`,
//! plain Rust): the `pipeline.toml` fuzz target compiles it as it is.

use std::path::PathBuf;

use proood_model::{CueNorm, LogitCue, ScoreMethod, Unseen};
use serde::{Deserialize, Serialize};

/// How stages talk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// One OS process per stage, iceoryx2 shared memory.
    Shm,
    /// Threads of one process, crossbeam channels.
    Inproc,
    /// The stages called in line, one frame at a time, in one thread (`proood infer`).
    Sequential,
}

/// What a failing frame does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum OnFrameError {
    /// Stop the run.
    Fail,
    /// Record the frame as skipped and go on.
    Skip,
}

/// Where the depth stage's maps come from (`[stages.depth] source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum DepthSource {
    /// The precomputed maps `depth/sequences/<seq>/<frame>.npy` (float32 metres, 0 = none).
    File,
    /// Semi-global matching of the stereo pair `image_2` + `image_3` in the depth stage,
    /// with the focal length and baseline of P2 / P3 in `calib.txt` (`proood depth` writes
    /// the same maps as files).
    Stereo,
    /// A TorchScript depth model (`stages.depth.model`).
    Model,
    /// The released preprocessing's pseudo-LiDAR point files (`[layout] points_dir` of the
    /// descriptor, `<seq>/<frame>.bin`), fed to the released network's depth branch as they
    /// are; no depth map (the released network only).
    Points,
}

impl DepthSource {
    /// The name as written in `pipeline.toml`.
    pub fn name(self) -> &'static str {
        match self {
            DepthSource::File => "file",
            DepthSource::Stereo => "stereo",
            DepthSource::Model => "model",
            DepthSource::Points => "points",
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineFile {
    /// How the run is executed and where it writes.
    #[serde(default)]
    pub run: RunSection,
    /// Which frames are streamed.
    #[serde(default)]
    pub dataset: DatasetSection,
    /// The checkpoint.
    #[serde(default)]
    pub model: ModelSection,
    /// The OOD score(s).
    #[serde(default)]
    pub score: ScoreSection,
    /// The metrics of the run.
    #[serde(default)]
    pub metrics: MetricsSection,
    /// Extra outputs: OOD candidates, previews.
    #[serde(default)]
    pub outputs: OutputsSection,
    /// Per-stage settings.
    #[serde(default)]
    pub stages: StagesSection,
}

/// `[run]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Output root: `sequences/<seq>/{predictions,ood}/`, `report.json`, `report.md`,
    /// `metrics.state`, `profile.json`. Default `out/run`. Example: `out = "out/kitti-07"`.
    pub out: Option<PathBuf>,
    /// `"shm"` (one OS process per stage over iceoryx2 shared memory, the default),
    /// `"inproc"` (threads of one process over channels; same bytes, for tests and
    /// comparisons) or `"sequential"` (the stages called in line in one thread, as
    /// `proood infer` runs them).
    pub transport: Option<Transport>,
    /// What a frame that fails in a stage (corrupt image, missing depth) does: `"fail"` stops
    /// the run (default), `"skip"` records the frame in the report and goes on.
    pub on_frame_error: Option<OnFrameError>,
    /// Longest time in seconds a stage waits for its neighbour before calling it hung.
    /// Default 600 (a paper-size model stage can take seconds per frame on a CPU).
    pub watchdog_s: Option<u64>,
    /// Also write `timeline.svg` and `trace.json` (Chrome trace) of the stages over time.
    /// Default false.
    pub profile: Option<bool>,
}

/// `[dataset]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSection {
    /// Dataset root in the KITTI layout (`sequences/<seq>/image_2/`, `depth/`, `labels/`).
    /// Default `data/synthetic`.
    pub path: Option<PathBuf>,
    /// Dataset descriptor: a built-in name (`semantic-kitti`, `synthetic`, ...) or a `.toml`
    /// file. Default: `<path>/dataset.toml` when present (written by `proood synth`), else
    /// `semantic-kitti`.
    pub descriptor: Option<String>,
    /// Sequences, streamed in this order. Default `["07"]`.
    pub sequences: Option<Vec<String>>,
    /// Frame numbers to run in every sequence, `"START..END"` with END excluded and either
    /// side optional (`"..100"`, `"50.."`). Default `".."` (all).
    pub frames: Option<String>,
}

/// `[model]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// The safetensors checkpoint; each model stage loads only its own part of it.
    /// Default: the shipped `tiny` model, built into the binary.
    pub checkpoint: Option<PathBuf>,
}

/// `[score]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScoreSection {
    /// OOD scores: any of `echo`, `echo-global`, `echo-local-proto`, `echo-local-logit` (one
    /// of EchoOOD's cues alone), `msp`, `maxlogit`, `entropy`, `energy`, `ass`. The first is
    /// written to `ood/` and evaluated; further ones are written to `ood-<method>/`.
    /// Default `["echo"]`.
    pub methods: Option<Vec<ScoreMethod>>,
    /// EchoOOD's local logit cue: `"voxel"` (as released, default) or `"class-mean"` (the
    /// paper's equation).
    pub logit_cue: Option<LogitCue>,
    /// EchoOOD's cue normalisation: `"released"` (default) or `"scene"` (the paper's text:
    /// each cue min-max over the frame's predicted-occupied voxels).
    pub cue_norm: Option<CueNorm>,
    /// Voxels the camera did not see in the frame: `"keep"` their scores (as published,
    /// default) or `"floor"` them to the grid's minimum.
    pub unseen: Option<Unseen>,
    /// Metres behind the depth surface still counted as seen. Default 1.2.
    pub unseen_margin: Option<f64>,
    /// The depth-conflict rule: a voxel the network predicts empty that holds at least this
    /// many depth points and stands just above the predicted ground is scored as occupied.
    /// 0 (default) = off, as published; at most 255.
    pub depth_conflict: Option<u8>,
    /// The rule's highest voxel above the column's ground, metres. Default 0.8.
    pub depth_conflict_height: Option<f64>,
}

/// `[metrics]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsSection {
    /// AuPRC_r tolerance radii in metres, scaled to voxels by the grid's voxel size.
    /// Default `[0.8, 1.0, 1.2]` (as `proood infer`).
    pub radii_m: Option<Vec<f64>>,
}

/// `[outputs]`: outputs beyond predictions, OOD maps and the report.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OutputsSection {
    /// OOD candidate objects (`sequences/<seq>/candidates/<frame>.json`, always written):
    /// voxels with score strictly above this are candidate voxels. Default 0.7. Choose it
    /// for a target precision or recall with `proood calibrate`.
    pub candidates_threshold: Option<f32>,
    /// Smallest candidate object, voxels (26-connected). Default 8.
    pub candidates_min_voxels: Option<usize>,
    /// Also write `previews/<seq>/<frame>.png` and `previews/<seq>/contact-sheet.png`.
    /// Default false.
    pub previews: Option<bool>,
    /// Also record the run as Foxglove-viewable MCAP, `mcap/<seq>.mcap` per sequence
    /// (`mcap/<seq>.shard-<i>-of-<n>.mcap` for a shard). `proood run --mcap FILE` records one
    /// sequence into FILE instead. Default false.
    pub mcap: Option<bool>,
}

/// `[stages.*]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StagesSection {
    /// `[stages.decode]`.
    #[serde(default)]
    pub decode: DecodeSection,
    /// `[stages.depth]`.
    #[serde(default)]
    pub depth: DepthSection,
    /// `[stages.lift]`.
    #[serde(default)]
    pub lift: ModelStageSection,
    /// `[stages.refine]`.
    #[serde(default)]
    pub refine: ModelStageSection,
    /// `[stages.backbone]`.
    #[serde(default)]
    pub backbone: ModelStageSection,
    /// `[stages.score]`.
    #[serde(default)]
    pub score: ModelStageSection,
    /// `[stages.metrics]`.
    #[serde(default)]
    pub metrics: MetricsStageSection,
}

/// `[stages.decode]`: the source; it has no input queue.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DecodeSection {
    /// Threads decoding PNGs (and reading ground truth) in parallel. Default 2.
    pub threads: Option<usize>,
    /// Frames decoded ahead of the one being sent. Default 4.
    pub prefetch: Option<usize>,
}

/// `[stages.depth]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DepthSection {
    /// Frames that may wait in this stage's input queue. Default 2.
    pub queue_depth: Option<usize>,
    /// Where the depth maps come from: `"file"` (the precomputed
    /// `depth/sequences/<seq>/<frame>.npy`), `"stereo"` (semi-global matching of `image_2` +
    /// `image_3` with P2 / P3 of `calib.txt`, computed in this stage) or `"model"` (the
    /// TorchScript `model`). Default: `"model"` when `model` is set; else, per sequence,
    /// `"file"` when its precomputed maps exist, else `"stereo"` when it has `image_3/` (said
    /// once on stderr), else an error.
    pub source: Option<DepthSource>,
    /// A TorchScript depth model (`forward(image float [1, 3, H, W] in [0, 1]) -> depth
    /// in metres with H x W elements`); setting it means `source = "model"`. Default: none.
    pub model: Option<PathBuf>,
    /// Stereo: the nearest depth the matcher searches, metres (disparities up to
    /// f B / min_depth: 160 levels at KITTI's 1226 x 370). Default 2.5.
    pub min_depth: Option<f64>,
    /// Threads of the depth model (libtorch intra-op) or of the stereo matcher (rayon; its
    /// maps are the same for any count). Default 1.
    pub threads: Option<usize>,
    /// `cpu`, `cuda` or `cuda:N` for the depth model. Default `cpu`.
    pub device: Option<String>,
    /// Processes of this stage (threads with `transport = "inproc"`): frames are dealt
    /// round-robin and merged back in frame order, so the outputs are the same bytes for any
    /// count. Default 1; `proood infer` runs one.
    pub replicas: Option<usize>,
}

/// `[stages.lift]`, `[stages.refine]`, `[stages.backbone]`, `[stages.score]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ModelStageSection {
    /// libtorch intra-op threads. Default 1 (outputs are byte-identical to
    /// `proood infer --threads 1`).
    pub threads: Option<usize>,
    /// `cpu`, `cuda` or `cuda:N`. Default `cpu`.
    pub device: Option<String>,
    /// What the stage computes in: `"fp32"` (default) or `"bf16"` (the released network's
    /// lift, refine and backbone: weights and activations cast inside the stage, float32
    /// between stages; meant for GPUs). The score stage computes in float32.
    pub precision: Option<proood_model::Precision>,
    /// Frames that may wait in this stage's input queue (shared memory is preallocated for
    /// them, per replica). Default 2.
    pub queue_depth: Option<usize>,
    /// Processes of this stage (threads with `transport = "inproc"`), each with its own
    /// copy of the stage's part of the model and `threads` libtorch threads: frames are
    /// dealt round-robin and merged back in frame order, so the outputs are the same bytes
    /// for any count. Default 1; `proood infer` runs one.
    pub replicas: Option<usize>,
}

/// `[stages.metrics]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsStageSection {
    /// Frames that may wait in this stage's input queue. Default 2.
    pub queue_depth: Option<usize>,
}
