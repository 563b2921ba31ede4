//! Errors of training and the ablation: each wraps the failing layer's error and, where it
//! helps, names the frame.

/// An error of training or the ablation.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A data file.
    #[error(transparent)]
    Format(#[from] proood_formats::FormatError),
    /// The network or a checkpoint.
    #[error(transparent)]
    Model(#[from] proood_model::ModelError),
    /// The metrics.
    #[error(transparent)]
    Metrics(#[from] proood_metrics::MetricsError),
    /// libtorch itself.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A frame failed; the inner error says why.
    #[error("frame {frame}: {source}")]
    Frame {
        /// "seq/NNNNNN".
        frame: String,
        /// Why.
        source: Box<TrainError>,
    },
    /// Bad options.
    #[error("{0}")]
    Config(String),
    /// Writing outputs.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

impl TrainError {
    /// Wraps `self` with the frame it happened in.
    pub fn in_frame(self, frame: &str) -> TrainError {
        match self {
            e @ TrainError::Frame { .. } => e,
            e => TrainError::Frame {
                frame: frame.to_owned(),
                source: Box::new(e),
            },
        }
    }
}

/// Result of this crate.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;
