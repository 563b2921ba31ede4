//! The dense layers of the released head's refine and backbone parts, each holding its
//! variables under the released key names (`<prefix>.weight`, `<prefix>.bias`): a 3-D
//! convolution with any kernel shape and dilation ("same" padding, stride 1), a linear layer
//! and a layer norm. Initial values only matter before a checkpoint is loaded.

use tch::nn::{self, Init};
use tch::{Kind, Tensor};

/// LayerNorm and GroupNorm epsilon of the released modules (PyTorch's default).
pub(crate) const NORM_EPS: f64 = 1e-5;

/// Bias initialisation of PyTorch's Linear / Conv layers: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
fn bias_init(fan_in: i64) -> Init {
    let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
    Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// Conv3d, stride 1, padding `(k / 2) * dilation` on each axis (the output keeps the grid).
#[derive(Debug)]
pub(crate) struct Conv3d {
    weight: Tensor,
    bias: Option<Tensor>,
    padding: [i64; 3],
    dilation: [i64; 3],
}

impl Conv3d {
    /// Weight `[cout, cin, k0, k1, k2]` on `p.weight`, bias `[cout]` on `p.bias` if `bias`.
    pub(crate) fn new(
        p: &nn::Path,
        cin: i64,
        cout: i64,
        kernel: [i64; 3],
        dilation: i64,
        bias: bool,
    ) -> Conv3d {
        let weight = p.var(
            "weight",
            &[cout, cin, kernel[0], kernel[1], kernel[2]],
            nn::init::DEFAULT_KAIMING_UNIFORM,
        );
        let fan_in = cin * kernel.iter().product::<i64>();
        let bias = bias.then(|| p.var("bias", &[cout], bias_init(fan_in)));
        Conv3d {
            weight,
            bias,
            padding: kernel.map(|k| (k / 2) * dilation),
            dilation: [dilation; 3],
        }
    }

    /// A cubic kernel of edge `k`.
    pub(crate) fn cube(
        p: &nn::Path,
        cin: i64,
        cout: i64,
        k: i64,
        dilation: i64,
        bias: bool,
    ) -> Conv3d {
        Conv3d::new(p, cin, cout, [k, k, k], dilation, bias)
    }

    /// x [1, cin, X, Y, Z] -> [1, cout, X, Y, Z].
    pub(crate) fn forward(&self, x: &Tensor) -> Tensor {
        x.conv3d(
            &self.weight,
            self.bias.as_ref(),
            [1, 1, 1],
            self.padding,
            self.dilation,
            1,
        )
    }
}

/// Linear layer: weight `[cout, cin]`, bias `[cout]`.
#[derive(Debug)]
pub(crate) struct Linear {
    pub(crate) weight: Tensor,
    pub(crate) bias: Tensor,
}

impl Linear {
    pub(crate) fn new(p: &nn::Path, cin: i64, cout: i64) -> Linear {
        Linear {
            weight: p.var("weight", &[cout, cin], nn::init::DEFAULT_KAIMING_UNIFORM),
            bias: p.var("bias", &[cout], bias_init(cin)),
        }
    }

    /// Rows x [N, cin] -> [N, cout].
    pub(crate) fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, Some(&self.bias))
    }
}

/// LayerNorm over the last dimension: weight and bias `[c]`, eps 1e-5.
#[derive(Debug)]
pub(crate) struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    c: i64,
}

impl LayerNorm {
    pub(crate) fn new(p: &nn::Path, c: i64) -> LayerNorm {
        LayerNorm {
            weight: p.var("weight", &[c], Init::Const(1.0)),
            bias: p.var("bias", &[c], Init::Const(0.0)),
            c,
        }
    }

    /// Rows x [N, c] -> [N, c].
    pub(crate) fn forward(&self, x: &Tensor) -> Tensor {
        x.layer_norm(
            [self.c],
            Some(&self.weight),
            Some(&self.bias),
            NORM_EPS,
            false,
        )
    }
}

/// GroupNorm's affine parameters (`weight`, `bias` `[c]`), applied with `groups` groups.
#[derive(Debug)]
pub(crate) struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: i64,
}

impl GroupNorm {
    pub(crate) fn new(p: &nn::Path, groups: i64, c: i64) -> GroupNorm {
        GroupNorm {
            weight: p.var("weight", &[c], Init::Const(1.0)),
            bias: p.var("bias", &[c], Init::Const(0.0)),
            groups,
        }
    }

    /// x [1, c, ...] -> the same shape.
    pub(crate) fn forward(&self, x: &Tensor) -> Tensor {
        x.group_norm(
            self.groups,
            Some(&self.weight),
            Some(&self.bias),
            NORM_EPS,
            false,
        )
    }
}

/// A non-trainable buffer of the given kind and shape, zero until a checkpoint is loaded.
pub(crate) fn buffer(p: &nn::Path, name: &str, shape: &[i64], kind: Kind) -> Tensor {
    p.add(name, Tensor::zeros(shape, (kind, p.device())), false)
}

/// Rows of x [N, C] divided by their L2 norms, clamped at 1e-12 (`F.normalize(x, dim=1)`):
/// a zero row stays zero.
pub(crate) fn normalize_rows(x: &Tensor) -> Tensor {
    x / x
        .norm_scalaropt_dim(2.0, [1i64].as_slice(), true)
        .clamp_min(1e-12)
}

/// Per-voxel rows [N, C] of a grid [C, X, Y, Z]: a view for channels-last storage, else one
/// 2-D transposition of the [C, N] matrix (several times faster in libtorch than the
/// equivalent 4-D permute copy).
pub(crate) fn grid_rows(x: &Tensor) -> Tensor {
    let c = x.size()[0];
    let rows = x.permute([1, 2, 3, 0]);
    if rows.is_contiguous() {
        rows.reshape([-1, c])
    } else {
        x.reshape([c, -1]).tr().contiguous()
    }
}

/// Rows [N, C] back to a C-order grid [C, X, Y, Z] (one 2-D transposition).
pub(crate) fn rows_to_grid(rows: &Tensor, grid: [i64; 3]) -> Tensor {
    let c = rows.size()[1];
    rows.tr().contiguous().view([c, grid[0], grid[1], grid[2]])
}

/// A grid [C, X, Y, Z] as a batch of one [1, C, X, Y, Z] in channels-last storage.
pub(crate) fn channels_last_batch(x: &Tensor) -> Tensor {
    let s = x.size();
    grid_rows(x)
        .view([1, s[1], s[2], s[3], s[0]])
        .permute([0, 4, 1, 2, 3])
}
