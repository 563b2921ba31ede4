//! Small helpers every stage uses at set-up: its device, the checkpoint, error conversion.
//! They keep `stages/<name>` down to set-up and processing.

use proood_model::Checkpoint;
use proood_runtime::StageError;
use tch::Device;

use crate::resolved::{ResolvedPipeline, StageName};

/// A set-up error (the stage cannot run at all).
pub fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

/// A per-frame error (the frame is failed or skipped by `on_frame_error`).
pub fn frame(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

/// The libtorch device of a stage.
pub fn device(cfg: &ResolvedPipeline, stage: StageName) -> Result<Device, StageError> {
    proood_engine::parse_device(&cfg.stage(stage).device).map_err(fatal)
}

/// The run's checkpoint, read once (each model stage then loads only its own part).
pub fn checkpoint(cfg: &ResolvedPipeline) -> Result<Checkpoint, StageError> {
    Checkpoint::read(&cfg.checkpoint).map_err(fatal)
}

/// The sequence name of a message's sequence index.
pub fn sequence_name(cfg: &ResolvedPipeline, index: u64) -> Result<&str, StageError> {
    cfg.sequences
        .get(index as usize)
        .map(|s| s.name.as_str())
        .ok_or_else(|| frame(format!("sequence index {index} is not in the run ({} sequences)", cfg.sequences.len())))
}
