//! [`ConfigError`]: why a run's configuration could not be resolved. Errors name the key
//! (`dataset.path`, or the command-line flag that set it), what is wrong with the value, and
//! the fix, so one message is enough to correct the file.

use std::path::PathBuf;

/// An error of the configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// `pipeline.toml` does not parse: a syntax error, an unknown key or a wrong type
    /// (toml's message names the key and the line).
    #[error("{path}: {detail}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// toml's message, with the fix appended.
        detail: String,
    },
    /// A key has a value that cannot work.
    #[error("{origin}`{key}` = {value}: {problem}. Fix: {fix}")]
    Key {
        /// "pipeline.toml: " / "command line: " (or empty).
        origin: String,
        /// The key, e.g. `dataset.path`, or the flag, e.g. `--data`.
        key: String,
        /// The value as given.
        value: String,
        /// What is wrong.
        problem: String,
        /// How to fix it.
        fix: String,
    },
    /// Not a stage name.
    #[error("unknown stage `{name}`; the stages are {valid}")]
    UnknownStage {
        /// The name.
        name: String,
        /// The valid names.
        valid: String,
    },
    /// The resolved-pipeline file given to a stage process is unreadable.
    #[error("{path}: not a resolved pipeline file: {detail}")]
    ResolvedFile {
        /// The file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A data file.
    #[error(transparent)]
    Format(#[from] proood_formats::FormatError),
    /// The checkpoint.
    #[error(transparent)]
    Model(#[from] proood_model::ModelError),
    /// A bug: a state the resolved configuration should never be in.
    #[error("internal: {0}")]
    Internal(String),
}

impl ConfigError {
    /// A [`ConfigError::Key`].
    pub fn key(
        origin: &str,
        key: &str,
        value: impl std::fmt::Display,
        problem: impl Into<String>,
        fix: impl Into<String>,
    ) -> Self {
        ConfigError::Key {
            origin: origin.to_owned(),
            key: key.to_owned(),
            value: value.to_string(),
            problem: problem.into(),
            fix: fix.into(),
        }
    }
}
