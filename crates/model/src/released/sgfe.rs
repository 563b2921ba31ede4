//! SGN's SGFE, the multi-scale projection block (`proj_block` of the point stage and SGB,
//! `proj_block_down` of SGB), `docs/released-sgn.md` sec. 1 "SGFE". With C channels in and
//! C/2 inside:
//!
//! ```text
//! r        = ReLU(feature_reduce(x))                                  C -> C
//! f_j      = ReLU(fc_list.j.0(mean of r over the cell floor(coord / s_j)))   C -> C/2,
//!            broadcast back to the cell's sites, scales s = 2, 4, 6, 8 on all three axes
//! z        = ReLU(fc.0(sum_j f_j))                                    C/2 -> C/2, no bias
//! g_j      = sigmoid(fcs.j.0(z))                                      C/2 -> C/2
//! fused    = out_fc(sum_j g_j * f_j)                                  C/2 -> C, no bias
//! out      = linear_output.2(ReLU(linear_output.0([r, fused])))       2C -> C (no bias) -> C_out
//! ```
//!
//! The cells are taken on the sites' own coordinates (the caller's axis order; a cubic cell
//! does not care). The checkpoint also stores `scale_selection.0.*`, which no forward reads:
//! it is not built here (see [`super::unused_keys`]).

use tch::{Tensor, nn};

use super::site_coords::site_features;
use crate::error::{Result, config_error};
use crate::sparse::{Cells, Sites};

/// The cell sizes of the four scales, in the order of `fc_list` and `fcs`.
pub const SGFE_SCALES: [i64; 4] = [2, 4, 6, 8];

/// A linear layer (PyTorch's initialisation) with a fallible forward.
#[derive(Debug)]
pub(crate) struct Linear(nn::Linear);

impl Linear {
    pub(crate) fn new(p: nn::Path, c_in: i64, c_out: i64, bias: bool) -> Linear {
        Linear(nn::linear(
            p,
            c_in,
            c_out,
            nn::LinearConfig {
                bias,
                ..Default::default()
            },
        ))
    }

    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.f_linear(&self.0.ws, self.0.bs.as_ref())?)
    }
}

/// One SGFE block (see the module docs).
#[derive(Debug)]
pub struct Sgfe {
    feature_reduce: Linear,
    fc_list: Vec<Linear>,
    fc: Linear,
    fcs: Vec<Linear>,
    out_fc: Linear,
    linear_output_0: Linear,
    linear_output_2: Linear,
    c_in: i64,
    c_out: i64,
}

impl Sgfe {
    /// The block's variables on `p` (`.../proj_block`), C = `c_in` (even): `feature_reduce`
    /// `[C, C]` with bias, `fc_list.{0..3}.0` `[C/2, C]` with bias, `fc.0` `[C/2, C/2]`,
    /// `fcs.{0..3}.0` `[C/2, C/2]` with bias, `out_fc` `[C, C/2]`, `linear_output.0`
    /// `[C, 2C]`, `linear_output.2` `[C_out, C]` with bias.
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64) -> Result<Sgfe> {
        if c_in < 2 || c_in % 2 != 0 || c_out < 1 {
            return Err(config_error(
                "sgfe.channels",
                format!(
                    "C_in must be even and >= 2 and C_out >= 1, found C_in {c_in}, C_out {c_out}"
                ),
            ));
        }
        let half = c_in / 2;
        let per_scale = |name: &str, c: i64| -> Vec<Linear> {
            (0..SGFE_SCALES.len())
                .map(|j| Linear::new(p / name / j / 0, c, half, true))
                .collect()
        };
        Ok(Sgfe {
            feature_reduce: Linear::new(p / "feature_reduce", c_in, c_in, true),
            fc_list: per_scale("fc_list", c_in),
            fc: Linear::new(p / "fc" / 0, half, half, false),
            fcs: per_scale("fcs", half),
            out_fc: Linear::new(p / "out_fc", half, c_in, false),
            linear_output_0: Linear::new(p / "linear_output" / 0, 2 * c_in, c_in, false),
            linear_output_2: Linear::new(p / "linear_output" / 2, c_in, c_out, true),
            c_in,
            c_out,
        })
    }

    /// Channels in.
    pub fn c_in(&self) -> i64 {
        self.c_in
    }

    /// Channels out.
    pub fn c_out(&self) -> i64 {
        self.c_out
    }

    /// Features `[N, C_in]` on `sites` -> `[N, C_out]`.
    pub fn forward(&self, features: &Tensor, sites: &Sites) -> Result<Tensor> {
        site_features(
            "sgfe features",
            "site",
            features,
            sites.len(),
            self.c_in,
            sites.device(),
        )?;
        let reduced = self.feature_reduce.forward(features)?.f_relu()?;
        let mut per_scale = Vec::with_capacity(SGFE_SCALES.len());
        for (fc, &s) in self.fc_list.iter().zip(SGFE_SCALES.iter()) {
            let cells = Cells::cubic(sites, s)?;
            let pooled = cells.scatter_mean(&reduced)?;
            per_scale.push(cells.gather(&fc.forward(&pooled)?.f_relu()?)?);
        }
        // Scale 0 starts both sums (SGFE_SCALES has four entries).
        let mut total = per_scale[0].shallow_clone();
        for f in &per_scale[1..] {
            total = total.f_add(f)?;
        }
        let z = self.fc.forward(&total)?.f_relu()?;
        let gated = |j: usize| -> Result<Tensor> {
            Ok(self.fcs[j].forward(&z)?.f_sigmoid()?.f_mul(&per_scale[j])?)
        };
        let mut weighted = gated(0)?;
        for j in 1..per_scale.len() {
            weighted = weighted.f_add(&gated(j)?)?;
        }
        let fused = self.out_fc.forward(&weighted)?;
        let h = self
            .linear_output_0
            .forward(&Tensor::f_cat(&[&reduced, &fused], 1)?)?
            .f_relu()?;
        self.linear_output_2.forward(&h)
    }
}
