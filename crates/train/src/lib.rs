//! `proood-train`: training ProOOD on KITTI-layout datasets, and the paper's ablation study,
//! which trains its rows.
//!
//! - [`frames`]: a frame's files (image, depth, calibration, GT) decoded and turned into the
//!   model's input tensors;
//! - [`augment`]: the training images' augmentation (random erasing, photometric);
//! - [`train`]: the training loop of `proood train` (AdamW, cosine schedule with linear
//!   warm-up, gradient clipping, periodic validation and checkpoints);
//! - [`ablate`]: the paper's ablation tables (components, scores) on any dataset.

#![deny(missing_docs)]

pub mod ablate;
pub mod augment;
pub mod error;
pub mod frames;
pub mod schedule;
pub mod train;

pub use error::{Result, TrainError};
