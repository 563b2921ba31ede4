//! The one error type of `proood-bench`: every message names what was being measured and
//! the value or file that was wrong, so a failed benchmark says what to fix.

use std::path::PathBuf;

/// Why a benchmark could not produce its figures.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A child process (stage, `proood run`, ...) could not be started or failed.
    #[error("{what} failed: {detail}")]
    Child {
        /// The command, e.g. "proood run --transport shm".
        what: String,
        /// Exit status and the end of its stderr.
        detail: String,
    },
    /// A JSON file written by a child lacks a field or has the wrong type.
    #[error("{path}: field `{field}`: {problem}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON path of the field, e.g. "run.fps".
        field: String,
        /// What was expected vs found.
        problem: String,
    },
    /// The transport layer failed.
    #[error("transport: {0}")]
    Transport(#[from] proood_runtime::TransportError),
    /// The metrics crate failed.
    #[error("metrics: {0}")]
    Metrics(#[from] proood_metrics::MetricsError),
    /// The model crate failed.
    #[error("model: {0}")]
    Model(#[from] proood_model::ModelError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// Two implementations disagree: a correctness failure, not a speed figure.
    #[error("{what}: {ours} (proood) vs {reference} (reference) differ by {diff:e} > {tol:e}")]
    Mismatch {
        /// The value compared.
        what: String,
        /// proood's value.
        ours: f64,
        /// The reference value.
        reference: f64,
        /// |difference|.
        diff: f64,
        /// Tolerance.
        tol: f64,
    },
    /// A measurement came out unusable (too few frames timed, a wrong byte received...).
    #[error("{what}: {problem}")]
    Measurement {
        /// The figure.
        what: String,
        /// What went wrong and how to fix it.
        problem: String,
    },
    /// A bad option value.
    #[error("option {option}: {problem}")]
    Option {
        /// The option, e.g. "--stages".
        option: String,
        /// Expected vs found.
        problem: String,
    },
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, BenchError>;

/// Wraps an io error with its path.
pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> BenchError {
    let path = path.into();
    move |source| BenchError::Io { path, source }
}

/// A measurement error.
pub fn measurement(what: impl Into<String>, problem: impl Into<String>) -> BenchError {
    BenchError::Measurement {
        what: what.into(),
        problem: problem.into(),
    }
}
