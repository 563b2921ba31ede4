//! Small building blocks shared by the parts: conv + batch norm (2D and 3D), the residual
//! blocks of the image encoder (torchvision ResNet layout and key names) and of the 3D
//! backbone, and a channel-first LayerNorm + Linear head.
//!
//! Batch norms are initialised as in PyTorch (weight 1, bias 0); tch's default would draw the
//! weight uniformly from [0, 1].

use tch::Tensor;
use tch::nn::{self, ModuleT};

use crate::config::BlockKind;

/// PyTorch's batch-norm initialisation.
pub(crate) fn bn_config() -> nn::BatchNormConfig {
    nn::BatchNormConfig {
        ws_init: nn::Init::Const(1.0),
        ..Default::default()
    }
}

fn conv_cfg(stride: i64, padding: i64, bias: bool) -> nn::ConvConfig {
    nn::ConvConfig {
        stride,
        padding,
        bias,
        ..Default::default()
    }
}

/// A 2D convolution without bias (the batch norm after it has one).
pub(crate) fn conv2d(p: nn::Path, cin: i64, cout: i64, k: i64, stride: i64) -> nn::Conv2D {
    nn::conv2d(p, cin, cout, k, conv_cfg(stride, k / 2, false))
}

/// A 3D convolution without bias.
pub(crate) fn conv3d(p: nn::Path, cin: i64, cout: i64, k: i64, stride: i64) -> nn::Conv3D {
    nn::conv3d(p, cin, cout, k, conv_cfg(stride, k / 2, false))
}

/// A 3D convolution with bias (for layers not followed by a norm).
pub(crate) fn conv3d_bias(p: nn::Path, cin: i64, cout: i64, k: i64) -> nn::Conv3D {
    nn::conv3d(p, cin, cout, k, conv_cfg(1, k / 2, true))
}

/// Conv (no bias) + BatchNorm (+ optional ReLU), 2D or 3D.
#[derive(Debug)]
pub(crate) struct ConvBn<C> {
    conv: C,
    bn: nn::BatchNorm,
}

impl ConvBn<nn::Conv2D> {
    /// 2D conv on `conv`, batch norm on `bn` (separate sub-paths, torchvision names).
    pub(crate) fn new2d(
        conv: nn::Path,
        bn: nn::Path,
        cin: i64,
        cout: i64,
        k: i64,
        stride: i64,
    ) -> Self {
        ConvBn {
            conv: conv2d(conv, cin, cout, k, stride),
            bn: nn::batch_norm2d(bn, cout, bn_config()),
        }
    }
}

impl ConvBn<nn::Conv3D> {
    /// 3D conv on `conv`, batch norm on `bn`.
    pub(crate) fn new3d(
        conv: nn::Path,
        bn: nn::Path,
        cin: i64,
        cout: i64,
        k: i64,
        stride: i64,
    ) -> Self {
        ConvBn {
            conv: conv3d(conv, cin, cout, k, stride),
            bn: nn::batch_norm3d(bn, cout, bn_config()),
        }
    }
}

impl<C: nn::Module> ConvBn<C> {
    pub(crate) fn forward(&self, x: &Tensor, train: bool, relu: bool) -> Tensor {
        let y = self.bn.forward_t(&self.conv.forward(x), train);
        if relu { y.relu() } else { y }
    }
}

/// A torchvision-style residual block: `Basic` (two 3x3) or `Bottleneck` (1x1, 3x3 with the
/// stride, 1x1 x4), with a `downsample` (1x1 conv + BN) shortcut when the shape changes.
#[derive(Debug)]
pub(crate) struct ResBlock2d {
    convs: Vec<ConvBn<nn::Conv2D>>,
    downsample: Option<ConvBn<nn::Conv2D>>,
}

impl ResBlock2d {
    /// Output channels of a block of this kind and width.
    pub(crate) fn out_channels(kind: BlockKind, width: i64) -> i64 {
        match kind {
            BlockKind::Basic => width,
            BlockKind::Bottleneck => 4 * width,
        }
    }

    pub(crate) fn new(p: &nn::Path, kind: BlockKind, cin: i64, width: i64, stride: i64) -> Self {
        let cout = Self::out_channels(kind, width);
        let convs = match kind {
            BlockKind::Basic => vec![
                ConvBn::new2d(p / "conv1", p / "bn1", cin, width, 3, stride),
                ConvBn::new2d(p / "conv2", p / "bn2", width, width, 3, 1),
            ],
            BlockKind::Bottleneck => vec![
                ConvBn::new2d(p / "conv1", p / "bn1", cin, width, 1, 1),
                ConvBn::new2d(p / "conv2", p / "bn2", width, width, 3, stride),
                ConvBn::new2d(p / "conv3", p / "bn3", width, cout, 1, 1),
            ],
        };
        let downsample = (stride != 1 || cin != cout).then(|| {
            let d = p / "downsample";
            ConvBn::new2d(&d / "0", &d / "1", cin, cout, 1, stride)
        });
        ResBlock2d { convs, downsample }
    }

    pub(crate) fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let n = self.convs.len();
        let mut y = x.shallow_clone();
        for (i, c) in self.convs.iter().enumerate() {
            y = c.forward(&y, train, i + 1 < n);
        }
        let shortcut = match &self.downsample {
            Some(d) => d.forward(x, train, false),
            None => x.shallow_clone(),
        };
        (y + shortcut).relu()
    }
}

/// A 3D residual block: conv3-BN-ReLU-conv3-BN, identity shortcut, ReLU.
#[derive(Debug)]
pub(crate) struct ResBlock3d {
    a: ConvBn<nn::Conv3D>,
    b: ConvBn<nn::Conv3D>,
}

impl ResBlock3d {
    pub(crate) fn new(p: &nn::Path, c: i64) -> Self {
        ResBlock3d {
            a: ConvBn::new3d(p / "conv1", p / "bn1", c, c, 3, 1),
            b: ConvBn::new3d(p / "conv2", p / "bn2", c, c, 3, 1),
        }
    }

    pub(crate) fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let y = self
            .b
            .forward(&self.a.forward(x, train, true), train, false);
        (y + x).relu()
    }
}

/// The eps of the heads' LayerNorm (torch's default).
pub(crate) const HEAD_NORM_EPS: f64 = 1e-5;

/// Optional LayerNorm over channels followed by a Linear layer, applied per voxel (SGN /
/// VoxFormer's `mlp_head`). Parameters `norm.weight`, `norm.bias` (when normed), `fc.weight`
/// [K, C], `fc.bias` [K].
#[derive(Debug)]
pub(crate) struct NormLinearHead {
    norm: Option<(Tensor, Tensor)>,
    fc_w: Tensor,
    fc_b: Tensor,
    cin: i64,
}

impl NormLinearHead {
    pub(crate) fn new(p: &nn::Path, cin: i64, cout: i64, layer_norm: bool) -> Self {
        let fc = p / "fc";
        let bound = 1.0 / (cin as f64).sqrt();
        let norm = layer_norm.then(|| {
            let n = p / "norm";
            (
                n.var("weight", &[cin], nn::Init::Const(1.0)),
                n.var("bias", &[cin], nn::Init::Const(0.0)),
            )
        });
        NormLinearHead {
            norm,
            fc_w: fc.var("weight", &[cout, cin], nn::init::DEFAULT_KAIMING_UNIFORM),
            fc_b: fc.var(
                "bias",
                &[cout],
                nn::Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
            ),
            cin,
        }
    }

    /// The Linear's weight [K, C] and bias [K], and the LayerNorm's weight and bias when
    /// normed.
    pub(crate) fn parts(&self) -> (&Tensor, &Tensor, Option<&(Tensor, Tensor)>) {
        (&self.fc_w, &self.fc_b, self.norm.as_ref())
    }

    fn normed(&self, x: &Tensor) -> Tensor {
        match &self.norm {
            Some((w, b)) => x.layer_norm([self.cin], Some(w), Some(b), HEAD_NORM_EPS, false),
            None => x.shallow_clone(),
        }
    }

    /// Row application: x [N, C] -> [N, K].
    pub(crate) fn forward_rows(&self, x: &Tensor) -> Tensor {
        self.normed(x).linear(&self.fc_w, Some(&self.fc_b))
    }

    /// Row application with a class-major result: x [N, C] -> [K, N] (contiguous), so that
    /// reductions over classes run over the outer dimension.
    pub(crate) fn forward_rows_class_major(&self, x: &Tensor) -> Tensor {
        self.fc_b
            .unsqueeze(1)
            .addmm(&self.fc_w, &self.normed(x).tr())
    }
}

/// The same 5-D tensor [1, C, X, Y, Z] in channels-last memory layout (strides of
/// [1, X, Y, Z, C] storage). libtorch's CPU convolutions, batch norms and trilinear upsampling
/// keep this layout and are up to 2x faster with it at small channel counts.
pub(crate) fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 4, 1])
        .contiguous()
        .permute([0, 4, 1, 2, 3])
}

/// Per-voxel rows [N, C] of a [C, X, Y, Z] tensor (a free view for channels-last storage,
/// a copy otherwise).
pub(crate) fn voxel_rows(x: &Tensor) -> Tensor {
    let c = x.size()[0];
    x.permute([1, 2, 3, 0]).reshape([-1, c])
}
