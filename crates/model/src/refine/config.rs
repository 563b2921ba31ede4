//! The refine part's configuration (`ModelConfig::refine`): the auxiliary occupancy head g,
//! PGSI and PGTM ([`RefineConfig`]), with the checks of its own fields. Re-exported by
//! [`crate::config`].

use serde::{Deserialize, Serialize};

use crate::error::{Result, config_error};

/// Auxiliary occupancy head g, PGSI (Eqs. 3-5) and PGTM (Eqs. 6-10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RefineConfig {
    /// theta of Eq. 3: a voxel is predicted occupied when sigmoid(g(x)) > theta.
    pub occ_threshold: f64,
    /// Hidden channels of the auxiliary occupancy head g (3x3x3 conv, BN, ReLU, 1x1x1 conv).
    pub aux_hidden: i64,
    /// tau_att of Eq. 4.
    pub tau_att: f64,
    /// Initial value of the learnable residual weight alpha_pgsi of Eq. 5.
    pub alpha_init: f64,
    /// eta of Eq. 8 (minimum best tail-class cosine similarity).
    pub eta: f64,
    /// delta of Eq. 8 (minimum top-1 minus top-2 similarity margin).
    pub delta: f64,
    /// K_top of Eq. 8 as a fraction of the proposal voxels (V united with the voxels predicted
    /// occupied by g). Example: `0.02` (SemanticKITTI), `0.0078` (KITTI-360).
    pub topk_ratio: f64,
    /// tau_tail of Eq. 9.
    pub tau_tail: f64,
    /// Hidden width of the MLP psi of Eq. 10 (Linear C->h, ReLU, Linear h->C).
    pub psi_hidden: i64,
}

impl RefineConfig {
    /// Checks the refine part's own fields (errors name them `refine.*`).
    pub(crate) fn validate(&self) -> Result<()> {
        if !(self.occ_threshold > 0.0 && self.occ_threshold < 1.0) {
            return Err(config_error("refine.occ_threshold", "must be in (0, 1)"));
        }
        if !(self.tau_att > 0.0 && self.tau_tail > 0.0) {
            return Err(config_error(
                "refine.tau_att/tau_tail",
                "temperatures must be > 0",
            ));
        }
        if !(self.topk_ratio > 0.0 && self.topk_ratio <= 1.0) {
            return Err(config_error("refine.topk_ratio", "must be in (0, 1]"));
        }
        if self.aux_hidden < 1 || self.psi_hidden < 1 {
            return Err(config_error("refine.aux_hidden/psi_hidden", "must be >= 1"));
        }
        Ok(())
    }
}
