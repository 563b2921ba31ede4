//! The arithmetic a model stage computes in: float32 (the default, the golden tests' and the
//! byte-identity checks' precision) or bfloat16 (weights and activations cast, for the GPU's
//! tensor cores). Tensors between stages stay float32 either way. (No libtorch here: the
//! fuzz targets include this file with `pipeline.toml`'s sections; the tensor kind is in
//! `precision_kind.rs`.)

use serde::{Deserialize, Serialize};

/// A model stage's compute precision (`precision` of `[stages.lift]`, `[stages.refine]`,
/// `[stages.backbone]`; `proood infer --precision`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    /// float32 everywhere.
    #[default]
    Fp32,
    /// bfloat16 weights and activations inside the stage (the released network); the
    /// stage's inputs are cast on entry and its outputs back to float32.
    Bf16,
}

impl Precision {
    /// The name in `pipeline.toml` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
