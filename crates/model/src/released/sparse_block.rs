//! SGN's residual sparse block (`...spconv_layers.N` of the released checkpoints; the point
//! stage has two, each SGB stage one), `docs/released-sgn.md` sec. 1 "Sparse blocks":
//!
//! ```text
//! skip = BN(subm1x1x1(x))                      layers_in.0, layers_in.1
//! y    = LReLU_0.1(BN(subm3x3x3(x)))           layers.0, layers.1
//! y    = BN(subm3x3x3(y))                      layers.3, layers.4
//! out  = LReLU_0.1(skip + y)
//! ```
//!
//! Submanifold convolutions without bias, dilation 1, channels unchanged; batch norms in eval
//! mode (running statistics, eps 1e-5). The 1x1x1 conv applies the stored matrix transposed
//! (quirk 5, [`OneByOne::AsReleased`]). Kernel axes are the sites' coordinate columns, so the
//! caller decides them ((x, y, z) in the point stage, (z, y, x) in SGB).

use tch::{Tensor, nn};

use super::site_coords::site_features;
use crate::error::Result;
use crate::sparse::{OneByOne, Sites, SubMConv3d, SubMConvConfig, site_batch_norm};

/// Slope of the block's LeakyReLUs.
const LEAKY_SLOPE: f64 = 0.1;

/// One residual sparse block (see the module docs).
#[derive(Debug)]
pub struct SparseBlock {
    conv_in: SubMConv3d,
    bn_in: nn::BatchNorm,
    conv1: SubMConv3d,
    bn1: nn::BatchNorm,
    conv2: SubMConv3d,
    bn2: nn::BatchNorm,
    channels: i64,
}

/// LeakyReLU with `slope`, computed as PyTorch does (`x > 0 ? x : slope * x`).
pub(crate) fn leaky_relu(x: &Tensor, slope: f64) -> Result<Tensor> {
    Ok(x.f_where_self(&x.f_gt(0.0)?, &x.f_mul_scalar(slope)?)?)
}

/// Eval-mode batch norm of site features `[N, C]` (running statistics).
pub(crate) fn batch_norm_eval(bn: &nn::BatchNorm, x: &Tensor) -> Result<Tensor> {
    Ok(x.f_batch_norm(
        bn.ws.as_ref(),
        bn.bs.as_ref(),
        Some(&bn.running_mean),
        Some(&bn.running_var),
        false,
        0.1,
        1e-5,
        false,
    )?)
}

impl SparseBlock {
    /// The block's variables on `p` (`.../spconv_layers.N`): `layers_in.0.weight`
    /// `[C, 1, 1, 1, C]`, `layers.{0,3}.weight` `[C, 3, 3, 3, C]` and the batch norms
    /// `layers_in.1`, `layers.1`, `layers.4` (`weight`, `bias`, `running_mean`, `running_var`,
    /// each `[C]`).
    pub fn new(p: &nn::Path, channels: i64) -> Result<SparseBlock> {
        let as_released = SubMConvConfig::new(OneByOne::AsReleased);
        let pin = p / "layers_in";
        let pl = p / "layers";
        // Quirk 5: the 1x1x1 sparse conv multiplies by W.reshape(C_in, C_out).
        let conv_in = SubMConv3d::new(&(&pin / 0), channels, channels, 1, as_released)?;
        let bn_in = site_batch_norm(&pin / 1, channels);
        let conv1 = SubMConv3d::new(&(&pl / 0), channels, channels, 3, as_released)?;
        let bn1 = site_batch_norm(&pl / 1, channels);
        let conv2 = SubMConv3d::new(&(&pl / 3), channels, channels, 3, as_released)?;
        let bn2 = site_batch_norm(&pl / 4, channels);
        Ok(SparseBlock {
            conv_in,
            bn_in,
            conv1,
            bn1,
            conv2,
            bn2,
            channels,
        })
    }

    /// Channels in and out.
    pub fn channels(&self) -> i64 {
        self.channels
    }

    /// Features `[N, C]` on `sites` -> `[N, C]`. The 3x3x3 rulebook comes from (or goes into)
    /// the sites' cache, so blocks on the same sites share it.
    pub fn forward(&self, features: &Tensor, sites: &Sites) -> Result<Tensor> {
        site_features(
            "sparse block features",
            "site",
            features,
            sites.len(),
            self.channels,
            sites.device(),
        )?;
        let skip = batch_norm_eval(&self.bn_in, &self.conv_in.forward_sites(features, sites)?)?;
        let y = batch_norm_eval(&self.bn1, &self.conv1.forward_sites(features, sites)?)?;
        let y = leaky_relu(&y, LEAKY_SLOPE)?;
        let y = batch_norm_eval(&self.bn2, &self.conv2.forward_sites(&y, sites)?)?;
        leaky_relu(&skip.f_add(&y)?, LEAKY_SLOPE)
    }
}
