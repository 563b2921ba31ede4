//! Stage `depth`: adds the frame's depth map (metres, image-sized) to what decode sent.
//!
//! By default the precomputed map `depth/sequences/<seq>/<frame>.npy` is read (checked
//! against the image size; NaN, infinite or negative depths fail the frame, naming the
//! pixel). With `stages.depth.model` a TorchScript module computes it instead:
//! `forward(image float [1, 3, H, W] in [0, 1])` must return H x W depths in metres (any
//! shape with that many elements, e.g. [1, 1, H, W]).
//!
//! Copies: the depth map is read (or computed) into memory and copied once into the loan;
//! `image`, `image_from_velo` and `gt` are carried on by the runtime (one copy each: every
//! edge has its own shared memory).
//!
//! In: `image`, `image_from_velo`, `gt`?  Out: the same plus `depth` f32 [H, W].

use std::path::PathBuf;

use proood_config::edges::{DEPTH, IMAGE};
use proood_config::{ResolvedPipeline, StageName};
use proood_formats::sequence::SequenceReader;
use proood_runtime::message::{DType, MessageView};
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};
use tch::{Device, Kind, Tensor};

/// The depth stage.
pub struct Depth {
    readers: Vec<SequenceReader>,
    model: Option<(tch::CModule, Device, PathBuf)>,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

impl Depth {
    /// Opens the sequences (for the depth paths) or loads the depth model.
    pub fn new(cfg: &ResolvedPipeline) -> Result<Depth, StageError> {
        let dataset = cfg.dataset().map_err(fatal)?;
        let readers = cfg
            .sequences
            .iter()
            .map(|s| SequenceReader::open(&cfg.dataset_root, &dataset, &s.name).map_err(fatal))
            .collect::<Result<_, _>>()?;
        let model = match &cfg.stage(StageName::Depth).model {
            Some(path) => {
                let dev = cfg.device(StageName::Depth).map_err(fatal)?;
                let m = tch::CModule::load_on_device(path, dev)
                    .map_err(|e| fatal(format!("{}: {e}", path.display())))?;
                Some((m, dev, path.clone()))
            }
            None => None,
        };
        Ok(Depth { readers, model })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<Depth>, StageError> {
        Ok(ProcessStage::new(
            Depth::new(cfg)?,
            cfg.edge_out(StageName::Depth).map_err(fatal)?.contract(),
        ))
    }

    /// The depth map of the frame in `input`, row-major [h, w].
    fn depth_of(&self, input: &MessageView<'_>, w: u32, h: u32) -> Result<Vec<f32>, StageError> {
        let Some((model, dev, path)) = &self.model else {
            let reader = self
                .readers
                .get(input.sequence() as usize)
                .ok_or_else(|| failed("unknown sequence index"))?;
            let frame_no = u32::try_from(input.frame()).map_err(failed)?;
            return Ok(reader.depth(frame_no, (w, h)).map_err(failed)?.data);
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
        let depth = self.depth_of(input, w as u32, h as u32)?;
        Ok(Outgoing::new().values(DEPTH, DType::F32, &[h, w], depth))
    }
}
