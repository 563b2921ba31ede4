//! The crate's error type: every message carries the values needed to fix the problem
//! (which input or tensor, expected vs found, which file, which config field).

use std::path::PathBuf;

/// Errors of model construction, forward passes, checkpoints and scores.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A configuration value is out of range or inconsistent with another one.
    #[error("invalid model config: `{field}`: {reason}")]
    Config {
        /// Dotted path of the offending field, e.g. `backbone.levels`.
        field: String,
        /// What is wrong and how to fix it.
        reason: String,
    },

    /// An input tensor has the wrong shape.
    #[error("input `{name}`: expected shape {expected}, found {found:?}")]
    Shape {
        /// Name of the input, e.g. `image` or `logits`.
        name: String,
        /// The expected shape in words, e.g. `[3, H, W]` or `[20, 32, 32, 4]`.
        expected: String,
        /// The shape that was passed.
        found: Vec<i64>,
    },

    /// An input tensor has a valid shape but unusable content or type.
    #[error("input `{name}`: {reason}")]
    Input {
        /// Name of the input.
        name: String,
        /// What is wrong.
        reason: String,
    },

    /// A checkpoint could not be read, written or parsed.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },

    /// Strict loading found tensors missing from the checkpoint or not expected by the model.
    #[error(
        "checkpoint {path}: tensor set does not match the model parts {parts:?}: \
         missing in the checkpoint: [{}]; unexpected in the checkpoint: [{}]",
        missing.join(", "),
        unexpected.join(", ")
    )]
    CheckpointTensors {
        /// The checkpoint file.
        path: PathBuf,
        /// The parts that were being loaded.
        parts: Vec<String>,
        /// Tensors the model has but the checkpoint lacks.
        missing: Vec<String>,
        /// Tensors the checkpoint has (under the loaded parts) that the model lacks.
        unexpected: Vec<String>,
    },

    /// A checkpoint tensor has another shape or dtype than the model's variable.
    #[error("checkpoint {path}: tensor `{name}`: model expects {expected}, checkpoint has {found}")]
    CheckpointTensor {
        /// The checkpoint file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// Shape/dtype the model expects.
        expected: String,
        /// Shape/dtype found in the file.
        found: String,
    },

    /// The checkpoint was written for another model configuration.
    #[error(
        "checkpoint {path} was written for a different model config ({} difference(s)): {}",
        differences.len(),
        differences.join("; ")
    )]
    ConfigMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// One entry per differing field: `field: checkpoint X, model Y`.
        differences: Vec<String>,
    },

    /// A released checkpoint that does not fit the network it is imported as.
    #[error("{path}: cannot import as {config}:\n{}", problems.join("\n"))]
    Import {
        /// The released file.
        path: PathBuf,
        /// The preset it was imported as.
        config: String,
        /// One line per problem (missing, unexpected or mis-shaped keys, by name).
        problems: Vec<String>,
    },

    /// An unknown preset name.
    #[error("unknown model preset `{name}`; {valid}")]
    UnknownPreset {
        /// The name that was given.
        name: String,
        /// The presets that exist where it was looked up, and the fix.
        valid: String,
    },

    /// An error reported by libtorch.
    #[error("libtorch error: {0}")]
    Torch(#[from] tch::TchError),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, ModelError>;

/// Shorthand for a [`ModelError::Shape`].
pub(crate) fn shape_error(name: &str, expected: impl Into<String>, found: Vec<i64>) -> ModelError {
    ModelError::Shape {
        name: name.to_string(),
        expected: expected.into(),
        found,
    }
}

/// Shorthand for a [`ModelError::Config`].
pub(crate) fn config_error(field: &str, reason: impl Into<String>) -> ModelError {
    ModelError::Config {
        field: field.to_string(),
        reason: reason.into(),
    }
}

/// Shorthand for a [`ModelError::Input`].
pub(crate) fn input_error(name: &str, reason: impl Into<String>) -> ModelError {
    ModelError::Input {
        name: name.to_string(),
        reason: reason.into(),
    }
}
