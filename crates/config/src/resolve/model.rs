//! `[model]`: the checkpoint (the shipped one built into the binary by default), read once
//! to check its grid, classes and image crop against the dataset and to learn what its parts exchange.

use std::path::PathBuf;

use proood_formats::dataset::Dataset;
use proood_model::AnyCheckpoint;

use super::{Ctx, absolute};
use crate::error::ConfigError;
use crate::resolved::{ModelFacts, SequencePlan};

/// The resolved `[model]` section.
pub(crate) struct ModelPart {
    pub checkpoint: PathBuf,
    pub display: String,
    pub facts: ModelFacts,
}

pub(crate) fn resolve(
    ctx: &Ctx<'_>,
    dataset: &Dataset,
    plans: &[SequencePlan],
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<ModelPart, ConfigError> {
    let (checkpoint, src, display) = match (&ctx.cli.model, &ctx.file.model.checkpoint) {
        (Some(p), _) => (
            absolute(&ctx.cwd, p),
            ctx.from_cli("--model"),
            absolute(&ctx.cwd, p).display().to_string(),
        ),
        (None, Some(p)) => (
            absolute(&ctx.base, p),
            ctx.from_file("model.checkpoint"),
            absolute(&ctx.base, p).display().to_string(),
        ),
        (None, None) => (
            crate::shipped::tiny_checkpoint(env)?,
            ctx.from_file("model.checkpoint"),
            crate::shipped::TINY_DISPLAY.to_owned(),
        ),
    };
    if !checkpoint.is_file() {
        return Err(src.err(checkpoint.display(), "no such checkpoint", "train one with `proood train --out FILE`, or leave the key out for the shipped tiny model"));
    }
    let ckpt = AnyCheckpoint::read(&checkpoint).map_err(|e| {
        src.err(
            checkpoint.display(),
            e.to_string(),
            "give a checkpoint written by `proood train` or `proood model import`",
        )
    })?;
    let m = ckpt.facts();
    let grid: Vec<i64> = dataset.grid.dims.iter().map(|&d| d as i64).collect();
    if m.label_grid.as_slice() != grid.as_slice() {
        return Err(src.err(
            checkpoint.display(),
            format!(
                "the model predicts a {:?} grid but dataset {} has {}",
                m.label_grid,
                dataset.name,
                dataset.grid.dims_string()
            ),
            "use a model trained at this grid, or the dataset it was trained for",
        ));
    }
    if m.classes as usize != dataset.num_classes() {
        return Err(src.err(
            checkpoint.display(),
            format!(
                "the model has {} classes but dataset {} has {}",
                m.classes,
                dataset.name,
                dataset.num_classes()
            ),
            "use a model trained on this dataset's classes",
        ));
    }
    let origin = dataset.grid.origin.map(f64::from);
    let voxel = f64::from(dataset.grid.voxel_size);
    if (m.voxel_size - voxel).abs() > 1e-4
        || m.grid_origin
            .iter()
            .zip(origin)
            .any(|(a, b)| (a - b).abs() > 1e-4)
    {
        return Err(src.err(
            checkpoint.display(),
            format!("the model's grid is {} m voxels from {:?}, dataset {}'s {voxel} m voxels from {origin:?}", m.voxel_size, m.grid_origin, dataset.name),
            "use a model made for this dataset's grid",
        ));
    }
    if let Some([crop_h, crop_w]) = m.image_crop {
        for p in plans {
            let (w, h) = (i64::from(p.image_size.0), i64::from(p.image_size.1));
            if w < crop_w || h < crop_h {
                return Err(src.err(
                    checkpoint.display(),
                    format!(
                        "{} reads the top-left {crop_w} x {crop_h} of every image, but sequence {}'s images are {w} x {h}",
                        m.name, p.name
                    ),
                    "run it on the camera images of the dataset it was trained for (full-size KITTI frames)",
                ));
            }
        }
    }
    let facts = ModelFacts {
        network: m.kind,
        name: m.name.clone(),
        label_grid: m.label_grid,
        feature_grid: m.feature_grid,
        channels: m.channels,
        classes: m.classes,
        label_hits: m.head_hits,
        voxel_size: m.voxel_size,
    };
    Ok(ModelPart {
        checkpoint,
        display,
        facts,
    })
}
