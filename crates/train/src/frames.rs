//! A frame's files decoded into memory, and the model's input tensors made from them.

use crate::{Result, TrainError};
use proood_formats::calib::{Calib, Mat34};
use proood_formats::depth::DepthMap;
use proood_formats::image::RgbImage;
use proood_formats::layout::frame_name;
use proood_formats::sequence::SequenceReader;
use proood_model::{FrameInputs, ImageFromVelo};
use tch::{Device, Tensor};

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sequence name.
    pub seq: String,
    /// Frame index.
    pub frame: u32,
    /// Camera-2 image.
    pub image: RgbImage,
    /// Depth map (metres), image-sized.
    pub depth: DepthMap,
    /// The sequence's calibration.
    pub calib: Calib,
    /// Ground truth in training ids at the dataset grid, when the frame has it.
    pub gt: Option<Vec<u8>>,
}

impl Frame {
    /// "seq/NNNNNN", the frame's id in reports.
    pub fn id(&self) -> String {
        frame_id(&self.seq, self.frame)
    }
}

/// "seq/NNNNNN".
pub fn frame_id(seq: &str, frame: u32) -> String {
    format!("{seq}/{}", frame_name(frame))
}

/// Reads a frame's image, depth map and (when `with_gt`) ground truth.
pub fn load_frame(reader: &SequenceReader, frame: u32, with_gt: bool) -> Result<Frame> {
    let id = frame_id(reader.name(), frame);
    let inner = || -> Result<Frame> {
        let image = reader.image(frame)?;
        let depth = reader.depth(frame, (image.width, image.height))?;
        let gt = if with_gt { reader.gt(frame)? } else { None };
        Ok(Frame {
            seq: reader.name().to_owned(),
            frame,
            image,
            depth,
            calib: reader.calib().clone(),
            gt,
        })
    };
    inner().map_err(|e| e.in_frame(&id))
}

fn rows(m: &Mat34) -> [[f64; 4]; 3] {
    [
        [m[0], m[1], m[2], m[3]],
        [m[4], m[5], m[6], m[7]],
        [m[8], m[9], m[10], m[11]],
    ]
}

/// The camera-2 projection of velodyne points, P2 @ [Tr; 0 0 0 1].
pub fn image_from_velo(calib: &Calib) -> ImageFromVelo {
    ImageFromVelo::from_p_tr(rows(&calib.p[2]), rows(&calib.tr))
}

/// The model's inputs: the image as uint8 [3, H, W], depth [H, W], the projection.
pub fn frame_inputs(frame: &Frame, device: Device) -> Result<FrameInputs> {
    frame_inputs_with_image(frame, &frame.image, device)
}

/// [`frame_inputs`] with another camera image in place of the frame's (an augmented one).
pub fn frame_inputs_with_image(
    frame: &Frame,
    image: &RgbImage,
    device: Device,
) -> Result<FrameInputs> {
    let (w, h) = (i64::from(image.width), i64::from(image.height));
    if (frame.depth.width, frame.depth.height) != (image.width, image.height) {
        return Err(TrainError::Config(format!(
            "frame {}: depth map {}x{} but image {}x{}",
            frame.id(),
            frame.depth.width,
            frame.depth.height,
            w,
            h
        )));
    }
    let image = Tensor::from_slice(&image.data)
        .view([h, w, 3])
        .permute([2, 0, 1])
        .contiguous()
        .to_device(device);
    let depth = Tensor::from_slice(&frame.depth.data)
        .view([h, w])
        .to_device(device);
    Ok(FrameInputs {
        image,
        depth,
        image_from_velo: image_from_velo(&frame.calib),
    })
}

/// Ground truth as a uint8 tensor [X, Y, Z].
pub fn labels_tensor(gt: &[u8], dims: [usize; 3], device: Device) -> Tensor {
    Tensor::from_slice(gt)
        .view([dims[0] as i64, dims[1] as i64, dims[2] as i64])
        .to_device(device)
}

/// A float tensor as a flat `Vec<f32>` on the CPU.
pub fn to_f32_vec(t: &Tensor) -> Result<Vec<f32>> {
    let flat = t
        .to_device(Device::Cpu)
        .to_kind(tch::Kind::Float)
        .contiguous()
        .view([-1]);
    Ok(Vec::<f32>::try_from(&flat)?)
}
