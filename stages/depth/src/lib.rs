//! Stage `depth`: adds the frame's depth map (metres, image-sized) to what decode sent.
//!
//! By default the precomputed map `depth/sequences/<seq>/<frame>.npy` is read (checked
//! against the image size; NaN, infinite or negative depths fail the frame, naming the
//! pixel). With `stages.depth.model` a TorchScript module computes it instead:
//! `forward(image float [1, 3, H, W] in [0, 1])` must return H x W depths in metres (any
//! shape with that many elements, e.g. [1, 1, H, W]).
//!
//! Copies: the depth map is read (or computed) into memory and copied once into the loan;
//! `image`, `image_from_velo` and `gt` are passed through (one copy each: every edge has
//! its own shared memory).
//!
//! In: `image`, `image_from_velo`, `gt`?  Out: the same plus `depth` f32 [H, W].

use std::path::PathBuf;

use proood_formats::sequence::SequenceReader;
use proood_pipeline::schema::{DEPTH, GT, IMAGE, IMAGE_FROM_VELO};
use proood_pipeline::support::{device, fatal, frame};
use proood_pipeline::tensors::{Outgoing, wrap};
use proood_pipeline::{ResolvedPipeline, StageName};
use proood_runtime::message::{DType, MessageView, MessageWriter};
use proood_runtime::{OutputPlan, Plan, Stage, StageError};
use tch::{Device, Kind, Tensor};

/// The depth stage.
pub struct Depth {
    readers: Vec<SequenceReader>,
    model: Option<(tch::CModule, Device, PathBuf)>,
    pending: Option<(Outgoing, Vec<f32>)>,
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
                let dev = device(cfg, StageName::Depth)?;
                let m = tch::CModule::load_on_device(path, dev).map_err(|e| fatal(format!("{}: {e}", path.display())))?;
                Some((m, dev, path.clone()))
            }
            None => None,
        };
        Ok(Depth { readers, model, pending: None })
    }

    /// The depth map of the frame in `input`, row-major [h, w].
    fn depth_of(&self, input: &MessageView<'_>, w: u32, h: u32) -> Result<Vec<f32>, StageError> {
        let Some((model, dev, path)) = &self.model else {
            let reader = self.readers.get(input.sequence() as usize).ok_or_else(|| frame("unknown sequence index"))?;
            let frame_no = u32::try_from(input.frame()).map_err(frame)?;
            return Ok(reader.depth(frame_no, (w, h)).map_err(frame)?.data);
        };
        let image = wrap(input, IMAGE)?;
        let x = image.to_device(*dev).to_kind(Kind::Float).unsqueeze(0) / 255.0;
        let y: Tensor = tch::no_grad(|| model.forward_ts(&[x])).map_err(|e| frame(format!("depth model {}: {e}", path.display())))?;
        if y.numel() != (w as usize) * (h as usize) {
            return Err(frame(format!("depth model {} returned shape {:?}, expected {h}x{w} values", path.display(), y.size())));
        }
        let flat = y.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]);
        let data = Vec::<f32>::try_from(&flat).map_err(frame)?;
        proood_formats::depth::validate(&data, w as usize, path).map_err(frame)?;
        Ok(data)
    }
}

impl Stage for Depth {
    fn name(&self) -> &str {
        "depth"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| fatal("depth needs an input edge"))?;
        let shape = input.require(IMAGE)?.shape().to_vec();
        let [_, h, w] = shape[..] else { return Err(frame(format!("image of shape {shape:?}, expected [3, H, W]"))) };
        let depth = self.depth_of(input, w as u32, h as u32)?;
        let out = Outgoing::new().pass(input, IMAGE).pass(input, IMAGE_FROM_VELO).own(DEPTH, DType::F32, &[h, w]).pass(input, GT);
        let layout = out.layout()?;
        self.pending = Some((out, depth));
        Ok(Plan::Send(OutputPlan { meta: proood_runtime::message::FrameMeta::frame(input.sequence(), input.frame()), layout }))
    }

    fn write(&mut self, input: Option<&MessageView<'_>>, out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        let (tensors, depth) = self.pending.take().ok_or_else(|| fatal("write without a planned frame"))?;
        tensors.write(input, out)?;
        let index = out.layout().index_of(DEPTH).ok_or_else(|| fatal("no depth slot"))?;
        out.tensor_as_mut::<f32>(index)?.copy_from_slice(&depth);
        Ok(())
    }
}
