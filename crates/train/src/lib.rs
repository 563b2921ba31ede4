//! `proood-engine`: ProOOD over whole KITTI-layout datasets, in one process.
//!
//! - [`frames`]: a frame's files (image, depth, calibration, GT) decoded and turned into the
//!   model's input tensors;
//! - [`augment`]: the training images' augmentation (random erasing);
//! - [`train`]: the training loop of `proood train` (AdamW, cosine schedule with linear
//!   warm-up, gradient clipping, periodic validation and checkpoints);
//! - [`infer`]: the sequential reference inference of `proood infer`, one frame at a time
//!   through every part, writing predictions, OOD maps and the run report; the streaming
//!   pipeline is compared and checked against it;
//! - [`ablate`]: the paper's ablation tables (components, scores) on any dataset;
//! - [`outputs`]: where and how per-frame outputs are written (atomically).

#![deny(missing_docs)]

pub mod ablate;
pub mod augment;
pub mod error;
pub mod frames;
pub mod infer;
pub mod outputs;
pub mod schedule;
pub mod train;

pub use error::{EngineError, Result};
/// The labelling outputs (candidates, calibration, previews), for the `proood` binary.
pub use proood_labelling as labelling;

/// The tch device of a name: "cpu", "cuda" or "cuda:N"; an error when CUDA is asked for and
/// libtorch has none.
pub fn parse_device(name: &str) -> Result<tch::Device> {
    let n = name.trim().to_ascii_lowercase();
    let device = match n.as_str() {
        "cpu" => tch::Device::Cpu,
        "cuda" => tch::Device::Cuda(0),
        _ => match n.strip_prefix("cuda:").and_then(|i| i.parse::<usize>().ok()) {
            Some(i) => tch::Device::Cuda(i),
            None => return Err(EngineError::Config(format!("device {name:?}: expected cpu, cuda or cuda:N"))),
        },
    };
    if let tch::Device::Cuda(i) = device {
        if !tch::Cuda::is_available() || i >= tch::Cuda::device_count() as usize {
            return Err(EngineError::Config(format!(
                "device {name:?}: libtorch sees {} CUDA device(s); use --device cpu",
                if tch::Cuda::is_available() { tch::Cuda::device_count() } else { 0 }
            )));
        }
    }
    Ok(device)
}
