//! Stage `depth`: adds the frame's depth map (metres, image-sized) to what decode sent, from
//! each sequence's source (its plan's `depth`, settled at resolve time):
//! - `file`: the precomputed map `depth/sequences/<seq>/<frame>.npy` is read (checked
//!   against the image size; NaN, infinite or negative depths fail the frame, naming the
//!   pixel);
//! - `stereo`: semi-global matching of the left image (from the message) and the right
//!   image `image_3` (read here), [`stereo`];
//! - `points`: no depth map; the released point file `<points_dir>/<seq>/<frame>.bin` is read
//!   and its points sent as `points` f32 [N, 3] (the released network's depth branch takes
//!   them as they are);
//! - `model`: a TorchScript module (`stages.depth.model`):
//!   `forward(image float [1, 3, H, W] in [0, 1])` must return H x W depths in metres (any
//!   shape with that many elements, e.g. [1, 1, H, W]).
//!
//! Copies: the depth map is read (or computed) into memory and copied once into the loan;
//! `image`, `image_from_velo` and `gt` are carried on by the runtime (one copy each: every
//! edge has its own shared memory).
//!
//! In: `image`, `image_from_velo`, `gt`?  Out: the same plus `depth` f32 [H, W] (or `points`).

pub mod stereo;

use std::path::PathBuf;

use proood_config::edges::{DEPTH, IMAGE, POINTS};
use proood_config::{DepthSource, ResolvedPipeline, StageName};
use proood_formats::sequence::SequenceReader;
use proood_runtime::message::{DType, MessageView};
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};
use tch::{Device, Kind, Tensor};

pub use stereo::{LeftImage, StereoDepth};

/// The depth stage.
pub struct Depth {
    readers: Vec<SequenceReader>,
    sources: Vec<DepthSource>,
    model: Option<(tch::CModule, Device, PathBuf)>,
    stereo: Option<StereoDepth>,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

/// The reader of the sequence of the frame in `input`, and the frame's number.
fn reader_and_frame<'a>(
    readers: &'a [SequenceReader],
    input: &MessageView<'_>,
) -> Result<(&'a SequenceReader, u32), StageError> {
    let reader = readers
        .get(input.sequence() as usize)
        .ok_or_else(|| failed("unknown sequence index"))?;
    Ok((reader, u32::try_from(input.frame()).map_err(failed)?))
}

impl Depth {
    /// Opens the sequences, loads the depth model or starts the stereo matcher's threads, as
    /// the sequences' sources need.
    pub fn new(cfg: &ResolvedPipeline) -> Result<Depth, StageError> {
        let dataset = cfg.dataset().map_err(fatal)?;
        let readers = cfg
            .sequences
            .iter()
            .map(|s| SequenceReader::open(&cfg.dataset_root, &dataset, &s.name).map_err(fatal))
            .collect::<Result<_, _>>()?;
        let settings = cfg.stage(StageName::Depth);
        let sources: Vec<DepthSource> = cfg.sequences.iter().map(|s| s.depth).collect();
        let model = match &settings.model {
            Some(path) if sources.contains(&DepthSource::Model) => {
                let dev = cfg.device(StageName::Depth).map_err(fatal)?;
                let m = tch::CModule::load_on_device(path, dev)
                    .map_err(|e| fatal(format!("{}: {e}", path.display())))?;
                Some((m, dev, path.clone()))
            }
            _ => None,
        };
        let stereo = match &settings.depth {
            Some(d) if sources.contains(&DepthSource::Stereo) => {
                Some(StereoDepth::new(settings.threads, d.min_depth).map_err(fatal)?)
            }
            _ => None,
        };
        Ok(Depth {
            readers,
            sources,
            model,
            stereo,
        })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<Depth>, StageError> {
        Ok(ProcessStage::new(
            Depth::new(cfg)?,
            cfg.edge_out(StageName::Depth).map_err(fatal)?.contract(),
        ))
    }

    /// The released point file of the frame in `input`, x, y, z flat; at most `max_points`
    /// points (one a pixel: what the edge is sized for).
    fn points_of(&self, input: &MessageView<'_>, max_points: u64) -> Result<Vec<f32>, StageError> {
        let (reader, frame_no) = reader_and_frame(&self.readers, input)?;
        let points = reader.points(frame_no).map_err(failed)?;
        let n = (points.len() / 3) as u64;
        if n > max_points {
            let path = reader.points_path(frame_no).unwrap_or_default();
            return Err(failed(format!(
                "{}: {n} points, more than the image's {max_points} pixels (a released point file holds at most one point a pixel); is it the frame's file?",
                path.display()
            )));
        }
        Ok(points)
    }

    /// The depth map of the frame in `input`, row-major [h, w].
    fn depth_of(
        &mut self,
        input: &MessageView<'_>,
        w: u32,
        h: u32,
    ) -> Result<Vec<f32>, StageError> {
        let seq = input.sequence() as usize;
        let (reader, frame_no) = reader_and_frame(&self.readers, input)?;
        match self.sources.get(seq).copied().unwrap_or(DepthSource::File) {
            DepthSource::File => return Ok(reader.depth(frame_no, (w, h)).map_err(failed)?.data),
            DepthSource::Stereo => {
                let stereo = self
                    .stereo
                    .as_mut()
                    .ok_or_else(|| fatal("the stereo matcher was not started"))?;
                let left = input.require_as::<u8>(IMAGE)?;
                return stereo
                    .depth(reader, frame_no, LeftImage::Planar(left, w, h))
                    .map_err(failed);
            }
            DepthSource::Model => {}
            DepthSource::Points => return Err(fatal("a points sequence has no depth map")),
        }
        let Some((model, dev, path)) = &self.model else {
            return Err(fatal("the depth model was not loaded"));
        };
        let image = wrap(input, IMAGE)?;
        let x = image.to_device(*dev).to_kind(Kind::Float).unsqueeze(0) / 255.0;
        let y: Tensor = tch::no_grad(|| model.forward_ts(&[x]))
            .map_err(|e| failed(format!("depth model {}: {e}", path.display())))?;
        if y.numel() != (w as usize) * (h as usize) {
            return Err(failed(format!(
                "depth model {} returned shape {:?}, expected {h}x{w} values",
                path.display(),
                y.size()
            )));
        }
        let flat = y
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous()
            .view([-1]);
        let data = Vec::<f32>::try_from(&flat).map_err(failed)?;
        proood_formats::depth::validate(&data, w as usize, path).map_err(failed)?;
        Ok(data)
    }
}

impl Process for Depth {
    fn name(&self) -> &str {
        "depth"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let shape = input.require(IMAGE)?.shape().to_vec();
        let [_, h, w] = shape[..] else {
            return Err(failed(format!(
                "image of shape {shape:?}, expected [3, H, W]"
            )));
        };
        let seq = input.sequence() as usize;
        if self.sources.get(seq) == Some(&DepthSource::Points) {
            let points = self.points_of(input, w * h)?;
            let n = (points.len() / 3) as u64;
            return Ok(Outgoing::new().values(POINTS, DType::F32, &[n, 3], points));
        }
        let depth = self.depth_of(input, w as u32, h as u32)?;
        Ok(Outgoing::new().values(DEPTH, DType::F32, &[h, w], depth))
    }
}
