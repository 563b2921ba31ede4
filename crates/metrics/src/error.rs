//! The one error type of the metrics crate.
//!
//! Every message carries the values that went wrong (frame, voxel, field, expected vs found)
//! and, where there is one, the fix. Nothing in this crate panics on input data.

use std::path::PathBuf;

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, MetricsError>;

/// Everything that can go wrong while accumulating, merging, saving or loading metrics.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid metrics configuration: `{field}`: {reason}")]
    Config {
        /// Name of the configuration field.
        field: &'static str,
        /// What is wrong and what is allowed.
        reason: String,
    },

    /// A per-frame input slice does not have the length the grid implies.
    #[error("frame {frame}: `{what}` has {found} values, expected {expected} ({detail})")]
    Length {
        /// Frame id given by the caller.
        frame: String,
        /// Which input (`gt`, `pred`, `scores`, `probs`).
        what: &'static str,
        /// Expected number of values.
        expected: usize,
        /// Number of values given.
        found: usize,
        /// How the expected number was derived.
        detail: String,
    },

    /// A label value is outside what the configuration allows.
    #[error(
        "frame {frame}: `{what}` value {value} at voxel {index} is not allowed (allowed: {allowed})"
    )]
    InvalidLabel {
        /// Frame id given by the caller.
        frame: String,
        /// Which input (`gt` or `pred`).
        what: &'static str,
        /// Flat voxel index (C order over x, y, z).
        index: usize,
        /// The offending value.
        value: u8,
        /// The allowed values, in words.
        allowed: String,
    },

    /// An OOD score is NaN.
    #[error(
        "frame {frame}: OOD score at voxel {index} is NaN; scores must be numbers \
         (fix the scorer, or map NaN to a finite value before evaluation)"
    )]
    NanScore {
        /// Frame id given by the caller.
        frame: String,
        /// Flat voxel index (C order over x, y, z).
        index: usize,
    },

    /// A class probability is NaN or outside [0, 1].
    #[error(
        "frame {frame}: probability of class {class} at voxel {index} is {value}, not a probability in [0, 1]"
    )]
    BadProbability {
        /// Frame id given by the caller.
        frame: String,
        /// Class index (row of the [K, N] probability array).
        class: usize,
        /// Flat voxel index.
        index: usize,
        /// The value found.
        value: f32,
    },

    /// Per-frame input is missing or given where the configuration does not expect it.
    #[error("frame {frame}: {detail}")]
    Input {
        /// Frame id given by the caller.
        frame: String,
        /// What is missing or unexpected, and the fix.
        detail: String,
    },

    /// The same frame id was added twice (directly, or through a merge of shards).
    #[error(
        "frame {frame} is counted twice{context}; every frame may be counted once \
         (check the shard lists given to the merge)"
    )]
    DuplicateFrame {
        /// The duplicated frame id.
        frame: String,
        /// Where it was found (e.g. " (in both accumulators of a merge, 3 frames in total)").
        context: String,
    },

    /// Two accumulators with different settings were merged.
    #[error("cannot merge metrics accumulators: `{field}` differs (this {this}, other {other})")]
    Mismatch {
        /// The configuration field that differs.
        field: &'static str,
        /// Value in the accumulator merged into.
        this: String,
        /// Value in the accumulator being merged.
        other: String,
    },

    /// An input/output operation failed.
    #[error("{}: {action}: {source}", path.display())]
    Io {
        /// File or directory involved.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The operating system's error.
        source: std::io::Error,
    },

    /// A state file is not a valid accumulator file.
    #[error("{}: not a valid proood-metrics state file: {detail}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        detail: String,
    },

    /// Score-run data (spilled or loaded) failed its consistency checks.
    #[error("score run data of {source_name} is corrupt: {detail}")]
    Corrupt {
        /// Where the run came from (a state file, or "a spill file").
        source_name: String,
        /// What check failed.
        detail: String,
    },

    /// A count overflowed its integer type.
    #[error("count overflow in {what}: the run is too large for this accumulator")]
    Overflow {
        /// Which count.
        what: &'static str,
    },
}

impl MetricsError {
    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
        source: std::io::Error,
    ) -> Self {
        MetricsError::Io {
            path: path.into(),
            action,
            source,
        }
    }

    pub(crate) fn config(field: &'static str, reason: impl Into<String>) -> Self {
        MetricsError::Config {
            field,
            reason: reason.into(),
        }
    }
}
