//! The tensor kind a [`Precision`] computes in.

use tch::Kind;

use crate::Precision;

impl Precision {
    /// The tensor kind computed in.
    pub fn kind(self) -> Kind {
        match self {
            Precision::Fp32 => Kind::Float,
            Precision::Bf16 => Kind::BFloat16,
        }
    }
}
