//! Submanifold 3-D convolution by gather-GEMM-scatter, in the spconv >= 2.2 weight layout
//! `[C_out, k, k, k, C_in]` (optional bias `[C_out]`), and a batch norm over site features.
//!
//! Output site `p` is `bias + sum_o W[:, o, :] @ f(p + (o - k/2) * d)`: the centre offset is
//! one matmul of all features (no gather), every other offset gathers its input rows
//! (`index_select`), multiplies them by that offset's `[C_in, C_out]` matrix
//! (`W[:, o, :]^T`) and adds the product into its
//! output rows (`index_add_`; each output row occurs at most once per offset, so this is
//! deterministic on CUDA as well). Offsets are accumulated in index order. Autograd flows to
//! the features, the weight and the bias.
//!
//! **The 1x1x1 quirk.** The released ProOOD-SGN (spconv's matrix path for 1x1x1 kernels)
//! computes a 1x1x1 sparse conv as `features @ W.reshape(C_in, C_out)`: the stored
//! `[C_out, 1, 1, 1, C_in]` buffer read as a `[C_in, C_out]` matrix, which is not the usual
//! `W[:, 0, 0, 0, :]^T` (the two agree only for a symmetric square matrix; every such layer
//! of the released network is square, so shapes do not reveal it). [`OneByOne`] says which
//! one a layer applies; for kernels > 1 it has no effect.

use tch::nn::{self, Init};
use tch::{Kind, Tensor};

use super::rulebook::{MAX_DILATION, MAX_KERNEL, Rulebook};
use super::sites::{Sites, check_site_features};
use crate::error::{Result, config_error, input_error, shape_error};
use crate::layers::bn_config;

/// Which matrix a 1x1x1 submanifold conv applies to the features (no effect for k > 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OneByOne {
    /// The released behaviour: `features @ W.reshape(C_in, C_out)`, i.e. the stored
    /// `[C_out, 1, 1, 1, C_in]` buffer read row-major as `[C_in, C_out]`. Use this to
    /// reproduce released checkpoints (`layers_in.0` of every sparse block).
    AsReleased,
    /// The usual convolution: `features @ W[:, 0, 0, 0, :]^T` (what a dense 1x1x1 `conv3d`
    /// with the permuted weight computes).
    Standard,
}

/// Options of a [`SubMConv3d`] besides its sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SubMConvConfig {
    /// Dilation d (>= 1); the rulebook passed to `forward` must have the same.
    pub dilation: i64,
    /// Whether the layer has a bias `[C_out]` (variable `bias`).
    pub bias: bool,
    /// The 1x1x1 convention (see [`OneByOne`]); stated by the caller, no default.
    pub one_by_one: OneByOne,
}

impl SubMConvConfig {
    /// Dilation 1, no bias (the released sparse blocks), with the given 1x1x1 convention.
    pub fn new(one_by_one: OneByOne) -> Self {
        SubMConvConfig {
            dilation: 1,
            bias: false,
            one_by_one,
        }
    }

    /// With (or without) a bias.
    pub fn with_bias(mut self, bias: bool) -> Self {
        self.bias = bias;
        self
    }

    /// With this dilation.
    pub fn with_dilation(mut self, dilation: i64) -> Self {
        self.dilation = dilation;
        self
    }
}

/// A submanifold sparse 3-D convolution layer: variables `weight` `[C_out, k, k, k, C_in]`
/// and (optionally) `bias` `[C_out]` on its `nn::Path`, so a checkpoint with the released
/// keys (e.g. `...conv_block.spconv_layers.0.layers_in.0.weight` `[C, 1, 1, 1, C]`) loads
/// unchanged. Initialisation as PyTorch's convolutions: weight and bias uniform in
/// `±1 / sqrt(C_in k^3)`.
#[derive(Debug)]
pub struct SubMConv3d {
    /// `[C_out, k, k, k, C_in]`.
    pub weight: Tensor,
    /// `[C_out]` when the layer has a bias.
    pub bias: Option<Tensor>,
    c_in: i64,
    c_out: i64,
    kernel: i64,
    cfg: SubMConvConfig,
}

impl SubMConv3d {
    /// Creates the variables on `p`. `kernel` must be odd (at most [`MAX_KERNEL`]), sizes >= 1,
    /// dilation in 1..=[`MAX_DILATION`].
    pub fn new(
        p: &nn::Path,
        c_in: i64,
        c_out: i64,
        kernel: i64,
        cfg: SubMConvConfig,
    ) -> Result<SubMConv3d> {
        if c_in < 1 || c_out < 1 {
            return Err(config_error(
                "subm_conv.channels",
                format!("C_in and C_out must be >= 1, found C_in {c_in}, C_out {c_out}"),
            ));
        }
        if !(1..=MAX_KERNEL).contains(&kernel) || kernel % 2 == 0 {
            return Err(config_error(
                "subm_conv.kernel",
                format!(
                    "a submanifold conv needs an odd kernel size in 1..={MAX_KERNEL}, found {kernel}"
                ),
            ));
        }
        if !(1..=MAX_DILATION).contains(&cfg.dilation) {
            return Err(config_error(
                "subm_conv.dilation",
                format!(
                    "dilation must be in 1..={MAX_DILATION}, found {}",
                    cfg.dilation
                ),
            ));
        }
        let fan_in = c_in * kernel * kernel * kernel;
        let bound = 1.0 / (fan_in as f64).sqrt();
        let uniform = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = p.var("weight", &[c_out, kernel, kernel, kernel, c_in], uniform);
        let bias = cfg.bias.then(|| p.var("bias", &[c_out], uniform));
        Ok(SubMConv3d {
            weight,
            bias,
            c_in,
            c_out,
            kernel,
            cfg,
        })
    }

    /// Input channels.
    pub fn c_in(&self) -> i64 {
        self.c_in
    }

    /// Output channels.
    pub fn c_out(&self) -> i64 {
        self.c_out
    }

    /// Kernel size k.
    pub fn kernel(&self) -> i64 {
        self.kernel
    }

    /// The layer's options.
    pub fn config(&self) -> SubMConvConfig {
        self.cfg
    }

    /// Features `[N, C_in]` -> `[N, C_out]` on the sites the `rulebook` was built on; the
    /// rulebook's kernel and dilation must be the layer's.
    pub fn forward(&self, features: &Tensor, rulebook: &Rulebook) -> Result<Tensor> {
        if rulebook.dilation() != self.cfg.dilation {
            return Err(input_error(
                "rulebook",
                format!(
                    "built with dilation {} but the layer has dilation {}",
                    rulebook.dilation(),
                    self.cfg.dilation
                ),
            ));
        }
        subm_conv3d(
            features,
            &self.weight,
            self.bias.as_ref(),
            rulebook,
            self.cfg.one_by_one,
        )
    }

    /// [`SubMConv3d::forward`] with the rulebook taken from (or built into) the cache of
    /// `sites`.
    pub fn forward_sites(&self, features: &Tensor, sites: &Sites) -> Result<Tensor> {
        let rulebook = sites.rulebook(self.kernel, self.cfg.dilation)?;
        self.forward(features, &rulebook)
    }
}

/// The functional submanifold conv: `features` `[N, C_in]`, `weight` `[C_out, k, k, k, C_in]`
/// with `k` the rulebook's kernel, optional `bias` `[C_out]`, all of one floating-point kind
/// and on the rulebook's device; returns `[N, C_out]`. `one_by_one` matters only for k = 1.
pub fn subm_conv3d(
    features: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    rulebook: &Rulebook,
    one_by_one: OneByOne,
) -> Result<Tensor> {
    let c_in = check_site_features("features", features, rulebook.n_sites(), rulebook.device())?;
    let k = rulebook.kernel();
    let ws = weight.size();
    if ws.len() != 5 || ws[1] != k || ws[2] != k || ws[3] != k || ws[4] != c_in {
        return Err(shape_error(
            "weight",
            format!(
                "[C_out, {k}, {k}, {k}, {c_in}] (kernel {k} of the rulebook, C_in {c_in} of the \
                 features)"
            ),
            ws,
        ));
    }
    let c_out = ws[0];
    if weight.kind() != features.kind() || weight.device() != features.device() {
        return Err(input_error(
            "weight",
            format!(
                "weight is {:?} on {:?} but the features are {:?} on {:?}",
                weight.kind(),
                weight.device(),
                features.kind(),
                features.device()
            ),
        ));
    }
    if let Some(b) = bias {
        if b.size() != [c_out] {
            return Err(shape_error(
                "bias",
                format!("[{c_out}] (C_out of the weight)"),
                b.size(),
            ));
        }
        if b.kind() != features.kind() || b.device() != features.device() {
            return Err(input_error(
                "bias",
                format!(
                    "bias is {:?} on {:?} but the features are {:?} on {:?}",
                    b.kind(),
                    b.device(),
                    features.kind(),
                    features.device()
                ),
            ));
        }
    }
    let k3 = rulebook.n_offsets();
    let centre = rulebook.centre();
    // [k^3, C_in, C_out]: offset o's matrix W[:, o, :]^T (a small copy, k^3 C_in C_out values).
    let per_offset = weight
        .f_reshape([c_out, k3, c_in])?
        .f_permute([1, 2, 0])?
        .f_contiguous()?;
    let centre_matrix = if k == 1 && one_by_one == OneByOne::AsReleased {
        // RELEASED QUIRK: the [C_out, 1, 1, 1, C_in] buffer read as [C_in, C_out].
        weight.f_reshape([c_in, c_out])?
    } else {
        per_offset.f_select(0, centre)?
    };
    // Reduced-precision features (bf16) sum their k^3 per-offset products in float32, as a
    // tensor core accumulates; float32 and float64 sum in their own kind.
    let acc = accumulator_kind(features.kind());
    let mut out = match bias {
        Some(b) => b.f_addmm(features, &centre_matrix)?,
        None => features.f_matmul(&centre_matrix)?,
    }
    .f_to_kind(acc)?;
    for o in 0..k3 {
        let Some((input, output)) = rulebook.pairs(o) else {
            continue;
        };
        if rulebook.pair_count(o) == 0 {
            continue;
        }
        let gathered = features.f_index_select(0, input)?;
        let product = gathered.f_matmul(&per_offset.f_select(0, o)?)?;
        let _ = out.f_index_add_(0, output, &product.f_to_kind(acc)?)?;
    }
    Ok(out.f_to_kind(features.kind())?)
}

/// The kind a convolution of `kind` features sums in.
fn accumulator_kind(kind: Kind) -> Kind {
    match kind {
        Kind::BFloat16 | Kind::Half => Kind::Float,
        other => other,
    }
}

/// BatchNorm1d over site features `[N, C]` with PyTorch's initialisation (weight 1, bias 0,
/// eps 1e-5, momentum 0.1); variables `weight`, `bias`, `running_mean`, `running_var` on `p`
/// as in the released checkpoints (`...layers_in.1.*`, `...layers.1.*`, `...layers.4.*`).
/// Use `forward_t(&x, false)` for the released eval-mode behaviour; eval mode also accepts
/// zero sites.
pub fn site_batch_norm(p: nn::Path, channels: i64) -> nn::BatchNorm {
    nn::batch_norm1d(p, channels, bn_config())
}
