//! [`PipelineError`]: why a run could not be started or did not finish: its configuration
//! (a [`ConfigError`] naming the key and the fix), or the run itself (a stage, the transport,
//! a signal, the output folder).

use std::path::PathBuf;

use proood_config::ConfigError;

/// An error of the orchestrator.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A file of the output folder.
    #[error(transparent)]
    Format(#[from] proood_formats::FormatError),
    /// The run itself failed (a stage, the transport, a signal).
    #[error("{0}")]
    Run(String),
}
