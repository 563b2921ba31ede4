//! A run's recording: one MCAP file per sequence (or shard) that Foxglove opens with no
//! plugin, written with zstd level-1 chunks (level 3 would make it the slowest stage; see
//! RUNTIME-NOTES.md), the run's `pipeline.toml` as an attachment and the model hash and tool
//! version as the metadata record `proood.run`.
//!
//! Channels ([`channels::ALL`]; every message's log time is the frame's timestamp:
//! `times.txt` when the sequence has one, else frame x 0.1 s):
//!
//! | topic | schema | encoding | per frame |
//! |---|---|---|---|
//! | `/camera/image` | `foxglove.CompressedImage` | protobuf | the PNG's bytes, unchanged |
//! | `/camera/calibration` | `foxglove.CameraCalibration` | protobuf | K, P = P2, size |
//! | `/tf` | `foxglove.FrameTransform` | protobuf | `camera` in `velodyne` (inverse of Tr) |
//! | `/occupancy` | `foxglove.PointCloud` | protobuf | occupied voxel centres, class colour + id |
//! | `/ood` | `foxglove.PointCloud` | protobuf | the same voxels (with the score's depth-conflict rule, also the voxels it occupies) with their float32 `score` |
//! | `/ood/candidates` | `foxglove.SceneUpdate` | protobuf | a cube + text label per candidate |
//! | `/metrics` | `proood.FrameMetrics` | json | the frame's metrics |
//!
//! The file is written under a temporary sibling name and renamed into place by
//! [`Recorder::finish`], so a crashed run never leaves a truncated file under the final name.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransform, PointCloud, SceneUpdate,
};
use proood_formats::calib::Calib;
use proood_formats::grid::GridSpec;

pub use crate::scene::CandidateBox;
use crate::scene::{
    camera_calibration, candidates_update, compressed_image, occupancy_cloud, ood_cloud,
    velodyne_to_camera,
};
use crate::{McapError, Result};

/// Topic names, schema names and message encodings of a recording.
pub mod channels {
    /// Camera image.
    pub const IMAGE: &str = "/camera/image";
    /// Camera calibration.
    pub const CALIBRATION: &str = "/camera/calibration";
    /// Velodyne -> camera transform.
    pub const TF: &str = "/tf";
    /// Occupied voxels with class colours.
    pub const OCCUPANCY: &str = "/occupancy";
    /// Occupied voxels with their OOD score.
    pub const OOD: &str = "/ood";
    /// OOD candidate boxes.
    pub const CANDIDATES: &str = "/ood/candidates";
    /// Per-frame metrics.
    pub const METRICS: &str = "/metrics";
    /// Schema name of the metrics channel.
    pub const METRICS_SCHEMA: &str = "proood.FrameMetrics";
    /// Every channel: (topic, schema name, message encoding), in channel-id order.
    pub const ALL: [(&str, &str, &str); 7] = [
        (IMAGE, "foxglove.CompressedImage", "protobuf"),
        (CALIBRATION, "foxglove.CameraCalibration", "protobuf"),
        (TF, "foxglove.FrameTransform", "protobuf"),
        (OCCUPANCY, "foxglove.PointCloud", "protobuf"),
        (OOD, "foxglove.PointCloud", "protobuf"),
        (CANDIDATES, "foxglove.SceneUpdate", "protobuf"),
        (METRICS, METRICS_SCHEMA, "json"),
    ];
}

/// The JSON schema of `/metrics` messages.
const METRICS_JSON_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"proood.FrameMetrics","type":"object","properties":{"sequence":{"type":"string"},"frame":{"type":"integer"},"occupied_voxels":{"type":"integer"},"class_voxels":{"type":"object","additionalProperties":{"type":"integer"}},"score_max":{"type":"number"},"score_mean_occupied":{"type":"number"},"candidates":{"type":"integer"},"gt":{"type":["object","null"]}}}"#;

/// Everything a recording needs to know about its sequence and run.
#[derive(Debug, Clone)]
pub struct RecordingInfo {
    /// The sequence's name.
    pub sequence: String,
    /// Its calibration (P2 and Tr are used).
    pub calib: Calib,
    /// Image width, height.
    pub image_size: (u32, u32),
    /// The voxel grid of the predictions.
    pub grid: GridSpec,
    /// RGB colour per training id (the dataset's colours).
    pub colors: Vec<[u8; 3]>,
    /// Frame timestamps in seconds (`times.txt`, indexed by frame number), if any.
    pub times_s: Option<Vec<f64>>,
    /// Files attached to the recording: (name, media type, bytes), e.g. the run's `pipeline.toml`.
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Written as the metadata record `proood.run` (model hash, tool version, ...).
    pub metadata: BTreeMap<String, String>,
}

impl RecordingInfo {
    /// The log time of a frame: its `times.txt` timestamp, else frame x 0.1 s (nanoseconds).
    pub fn log_time_ns(&self, frame: u32) -> u64 {
        match self.times_s.as_ref().and_then(|t| t.get(frame as usize)) {
            Some(&s) if s.is_finite() && s >= 0.0 => (s * 1e9).round() as u64,
            _ => u64::from(frame) * 100_000_000,
        }
    }
}

/// One frame to record.
#[derive(Debug, Clone, Default)]
pub struct FrameRecord {
    /// The frame number.
    pub frame: u32,
    /// The camera image's PNG bytes.
    pub png: Vec<u8>,
    /// Predicted training id per voxel (grid order).
    pub pred: Vec<u8>,
    /// The classes the OOD scores saw, when they differ from `pred` (the score's
    /// depth-conflict rule occupies voxels the network predicts empty): the OOD points are
    /// the voxels this holds occupied. `None`: those of `pred`.
    pub scored_pred: Option<Vec<u8>>,
    /// OOD score per voxel.
    pub scores: Vec<f32>,
    /// The frame's OOD candidates.
    pub candidates: Vec<CandidateBox>,
    /// The frame's metrics (any JSON object).
    pub metrics: serde_json::Value,
    /// Ground truth in training ids, for a preparing hook's metrics (not recorded).
    pub gt: Option<Vec<u8>>,
}

/// An open recording.
pub struct Recorder {
    path: PathBuf,
    tmp: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    ids: [u16; 7],
    info: RecordingInfo,
    frames: u64,
}

fn schema_of<T: Encode>() -> Result<foxglove::Schema> {
    T::get_schema()
        .ok_or_else(|| McapError::Invalid("a Foxglove message type has no schema".into()))
}

fn encode<T: Encode>(m: &T) -> Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(256));
    m.encode(&mut buf)
        .map_err(|e| McapError::Invalid(format!("protobuf encoding failed: {e}")))?;
    Ok(buf)
}

impl Recorder {
    /// Creates `path` (under a temporary name until [`Recorder::finish`]): header, schemas,
    /// channels, attachments and metadata.
    pub fn create(path: &Path, info: RecordingInfo) -> Result<Recorder> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| McapError::io(dir, e))?;
        }
        let tmp = proood_formats::atomic::temp_path(path);
        let file = File::create(&tmp).map_err(|e| McapError::io(&tmp, e))?;
        let m = |what: &str| McapError::mcap(path, what.to_owned());
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(0)
            .profile("")
            .library(format!("proood {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(m("creating the writer"))?;
        let schemas = [
            schema_of::<CompressedImage>()?,
            schema_of::<CameraCalibration>()?,
            schema_of::<FrameTransform>()?,
            schema_of::<PointCloud>()?,
            schema_of::<PointCloud>()?,
            schema_of::<SceneUpdate>()?,
        ];
        let mut ids = [0u16; 7];
        let mut meta = BTreeMap::new();
        meta.insert("sequence".to_owned(), info.sequence.clone());
        for (i, (topic, _, encoding)) in channels::ALL.iter().enumerate() {
            let schema_id = match schemas.get(i) {
                Some(s) => w
                    .add_schema(&s.name, &s.encoding, &s.data)
                    .map_err(m("adding a schema"))?,
                None => w
                    .add_schema(
                        channels::METRICS_SCHEMA,
                        "jsonschema",
                        METRICS_JSON_SCHEMA.as_bytes(),
                    )
                    .map_err(m("adding a schema"))?,
            };
            ids[i] = w
                .add_channel(schema_id, topic, encoding, &meta)
                .map_err(m("adding a channel"))?;
        }
        for (name, media_type, data) in &info.attachments {
            w.attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: name.clone(),
                media_type: media_type.clone(),
                data: data.as_slice().into(),
            })
            .map_err(m("writing an attachment"))?;
        }
        if !info.metadata.is_empty() {
            w.write_metadata(&mcap::records::Metadata {
                name: "proood.run".into(),
                metadata: info.metadata.clone(),
            })
            .map_err(m("writing metadata"))?;
        }
        Ok(Recorder {
            path: path.to_owned(),
            tmp,
            writer: Some(w),
            ids,
            info,
            frames: 0,
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the recording knows about its sequence.
    pub fn info(&self) -> &RecordingInfo {
        &self.info
    }

    fn put(&mut self, channel: usize, frame: u32, ns: u64, data: &[u8]) -> Result<()> {
        let w = self
            .writer
            .as_mut()
            .ok_or_else(|| McapError::Invalid("recording already finished".into()))?;
        let header = mcap::records::MessageHeader {
            channel_id: self.ids[channel],
            sequence: frame,
            log_time: ns,
            publish_time: ns,
        };
        w.write_to_known_channel(&header, data)
            .map_err(McapError::mcap(
                &self.path,
                format!("writing frame {frame:06} on {}", channels::ALL[channel].0),
            ))
    }

    /// Writes one frame on every channel.
    pub fn write_frame(&mut self, f: &FrameRecord) -> Result<()> {
        let n = self.info.grid.len();
        if f.pred.len() != n
            || f.scores.len() != n
            || f.scored_pred.as_ref().is_some_and(|s| s.len() != n)
        {
            return Err(McapError::Invalid(format!(
                "{}: frame {:06} has {} predictions ({} scored) and {} scores, the grid {} has {n} voxels",
                self.path.display(),
                f.frame,
                f.pred.len(),
                f.scored_pred.as_ref().map_or(f.pred.len(), Vec::len),
                f.scores.len(),
                self.info.grid.dims_string()
            )));
        }
        let ns = self.info.log_time_ns(f.frame);
        let image = encode(&compressed_image(f.png.clone(), ns))?;
        let calib = encode(&camera_calibration(
            &self.info.calib,
            self.info.image_size,
            ns,
        ))?;
        let tf = encode(&velodyne_to_camera(&self.info.calib, ns))?;
        let occupancy = encode(&occupancy_cloud(
            &self.info.grid,
            &f.pred,
            &self.info.colors,
            ns,
        ))?;
        let ood = encode(&ood_cloud(
            &self.info.grid,
            f.scored_pred.as_deref().unwrap_or(&f.pred),
            &f.scores,
            ns,
        ))?;
        let boxes = encode(&candidates_update(&f.candidates, ns))?;
        let metrics = serde_json::to_vec(&f.metrics)
            .map_err(|e| McapError::Invalid(format!("metrics of frame {:06}: {e}", f.frame)))?;
        for (i, data) in [image, calib, tf, occupancy, ood, boxes, metrics]
            .iter()
            .enumerate()
        {
            self.put(i, f.frame, ns, data)?;
        }
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Writes the summary and index, and renames the file into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        if let Some(mut w) = self.writer.take() {
            w.finish()
                .map_err(McapError::mcap(&self.path, "writing the summary"))?;
            let buf = w.into_inner();
            let file = buf
                .into_inner()
                .map_err(|e| McapError::io(&self.tmp, e.into_error()))?;
            file.sync_all().map_err(|e| McapError::io(&self.tmp, e))?;
        }
        std::fs::rename(&self.tmp, &self.path).map_err(|e| McapError::io(&self.path, e))?;
        Ok(self.path.clone())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            // Not finished (an error or a stopped run): leave no half-written file behind.
            drop(self.writer.take());
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// The per-frame metrics of a recording: occupied voxels and their classes, score statistics
/// over them, the candidate count and, with ground truth, the frame's completion IoU (voxels
/// with GT 255 or a GT OOD id left out, as in the run's SSC figures) and its GT OOD voxels.
pub fn frame_metrics(
    sequence: &str,
    frame: u32,
    class_names: &[String],
    pred: &[u8],
    scores: &[f32],
    candidates: usize,
    gt: Option<(&[u8], &dyn Fn(u8) -> bool)>,
) -> serde_json::Value {
    let mut counts = vec![0u64; 256];
    let (mut occ, mut sum, mut max) = (0u64, 0f64, f32::NEG_INFINITY);
    for (i, &c) in pred.iter().enumerate() {
        counts[usize::from(c)] += 1;
        let s = scores.get(i).copied().unwrap_or(0.0);
        max = max.max(s);
        if c != 0 {
            occ += 1;
            sum += f64::from(s);
        }
    }
    let class_voxels: serde_json::Map<String, serde_json::Value> = counts
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, n)| **n > 0)
        .map(|(c, n)| {
            (
                class_names
                    .get(c)
                    .cloned()
                    .unwrap_or_else(|| format!("class {c}")),
                serde_json::json!(n),
            )
        })
        .collect();
    let gt_json = gt.map(|(gt, is_ood)| {
        let (mut tp, mut fp, mut fnn, mut ood) = (0u64, 0u64, 0u64, 0u64);
        for (&g, &p) in gt.iter().zip(pred) {
            if is_ood(g) {
                ood += 1;
                continue;
            }
            if g == 255 {
                continue;
            }
            match (g != 0, p != 0) {
                (true, true) => tp += 1,
                (false, true) => fp += 1,
                (true, false) => fnn += 1,
                (false, false) => {}
            }
        }
        let iou = tp as f64 / ((tp + fp + fnn) as f64).max(1.0);
        serde_json::json!({"completion_iou": iou, "ood_voxels": ood})
    });
    serde_json::json!({
        "sequence": sequence,
        "frame": frame,
        "occupied_voxels": occ,
        "class_voxels": class_voxels,
        "score_max": if max.is_finite() { f64::from(max) } else { 0.0 },
        "score_mean_occupied": if occ > 0 { sum / occ as f64 } else { 0.0 },
        "candidates": candidates,
        "gt": gt_json,
    })
}
