//! The error type of the generator: bad configurations name the field, the value and the
//! fix; file-writing failures carry the formats crate's error, which names the file.

use proood_formats::FormatError;

/// Why [`crate::generate`] failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A field of [`crate::SynthConfig`] is out of range.
    #[error("synth configuration: {field} = {value}: {reason}")]
    Config {
        /// The field, e.g. "frames".
        field: &'static str,
        /// The value given, as text.
        value: String,
        /// What is wrong and how to fix it.
        reason: String,
    },
    /// The calibration cannot be used to cast camera rays.
    #[error("calibration: {0}")]
    Calibration(String),
    /// The built-in dataset descriptor could not be loaded.
    #[error("loading the dataset descriptor 'synthetic': {0}")]
    Dataset(#[source] FormatError),
    /// A file could not be written (the message names it).
    #[error("writing {what}: {source}")]
    Write {
        /// Which output, e.g. "sequence 07 frame 3 image".
        what: String,
        /// The underlying error, naming the file.
        #[source]
        source: FormatError,
    },
}

impl SynthError {
    /// A configuration error.
    pub(crate) fn config(
        field: &'static str,
        value: impl ToString,
        reason: impl Into<String>,
    ) -> Self {
        SynthError::Config {
            field,
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    /// A write error for `what`.
    pub(crate) fn write(what: impl Into<String>, source: FormatError) -> Self {
        SynthError::Write {
            what: what.into(),
            source,
        }
    }
}
