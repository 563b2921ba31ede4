//! The released image branch: preprocessing (`/ 255`, top-left crop, ImageNet mean / std in
//! float32), mmdet's ResNet-50 in "pytorch" style up to `layer3` (stride 16) and the
//! one-level FPN (docs/released-sgn.md sec. 1, quirk 1).
//!
//! Keys: `img_backbone.{conv1,bn1}`, `img_backbone.layer{1,2,3}.{i}.{conv1,bn1,conv2,bn2,conv3,
//! bn3,downsample.0,downsample.1}`, `img_neck.{lateral_convs,fpn_convs}.0.conv`. `layer4` is
//! stored in the checkpoints but mmdet discards its output (`out_indices=(2,)`), so it is not
//! built. Every batch norm runs in eval mode (eps 1e-5, `norm_eval=True`); the convolutions
//! of the backbone have no bias.

use tch::nn::{self, ModuleT};
use tch::{Device, Kind, Tensor};

use crate::error::{Result, input_error, shape_error};

/// ImageNet mean of the released normalisation (RGB), cast to float32 before use.
pub const IMAGENET_MEAN: [f64; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation of the released normalisation (RGB), cast to float32.
pub const IMAGENET_STD: [f64; 3] = [0.229, 0.224, 0.225];

/// Channels out of the FPN.
pub const IMAGE_FEATURE_CHANNELS: i64 = 128;

/// ResNet-50's stages used by the release: (blocks, width, stride of the first block).
const STAGES: [(i64, i64, i64); 3] = [(3, 64, 1), (4, 128, 2), (6, 256, 2)];

/// uint8 RGB [3, H0, W0] -> float32 [3, H, W] on the CPU, H x W = `crop`: divided by 255,
/// cropped top-left (no resize), then `(x - mean) / std` with float32 mean / std, the
/// released order and arithmetic (bit-equal to the reference on any device, as it always
/// runs on the CPU).
pub fn normalise_image(image: &Tensor, crop: [i64; 2]) -> Result<Tensor> {
    check_image(image, crop)?;
    let [h, w] = crop;
    let scaled = image.to_device(Device::Cpu).to_kind(Kind::Float) / 255.0;
    let cropped = scaled.narrow(1, 0, h).narrow(2, 0, w);
    let mean = Tensor::from_slice(&IMAGENET_MEAN.map(|m| m as f32)).view([3, 1, 1]);
    let std = Tensor::from_slice(&IMAGENET_STD.map(|s| s as f32)).view([3, 1, 1]);
    Ok(((cropped - mean) / std).contiguous())
}

/// The image must be uint8 [3, H0, W0] with H0 x W0 at least the crop.
pub(crate) fn check_image(image: &Tensor, crop: [i64; 2]) -> Result<()> {
    let size = image.size();
    if size.len() != 3 || size[0] != 3 {
        return Err(shape_error("image", "[3, H, W] (uint8 RGB)", size));
    }
    if image.kind() != Kind::Uint8 {
        return Err(input_error(
            "image",
            format!("must be uint8 RGB, found {:?}", image.kind()),
        ));
    }
    let [h, w] = crop;
    if size[1] < h || size[2] < w {
        return Err(input_error(
            "image",
            format!(
                "{} x {} is smaller than the released crop {h} x {w}",
                size[1], size[2]
            ),
        ));
    }
    Ok(())
}

fn conv(
    p: nn::Path,
    cin: i64,
    cout: i64,
    k: i64,
    stride: i64,
    padding: i64,
    bias: bool,
) -> nn::Conv2D {
    nn::conv2d(
        p,
        cin,
        cout,
        k,
        nn::ConvConfig {
            stride,
            padding,
            bias,
            ..Default::default()
        },
    )
}

/// A conv without bias and its eval-mode batch norm.
#[derive(Debug)]
struct ConvBn {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
}

impl ConvBn {
    fn new(conv_p: nn::Path, bn_p: nn::Path, cin: i64, cout: i64, k: i64, stride: i64) -> ConvBn {
        ConvBn {
            conv: conv(conv_p, cin, cout, k, stride, k / 2, false),
            bn: nn::batch_norm2d(bn_p, cout, Default::default()),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.bn.forward_t(&x.apply(&self.conv), false)
    }
}

/// mmdet's "pytorch"-style bottleneck: the stride sits on the 3 x 3 conv (`conv2`).
#[derive(Debug)]
struct Bottleneck {
    reduce: ConvBn,
    spatial: ConvBn,
    expand: ConvBn,
    downsample: Option<ConvBn>,
}

impl Bottleneck {
    fn new(p: &nn::Path, cin: i64, width: i64, stride: i64, first: bool) -> Bottleneck {
        let cout = 4 * width;
        Bottleneck {
            reduce: ConvBn::new(p / "conv1", p / "bn1", cin, width, 1, 1),
            spatial: ConvBn::new(p / "conv2", p / "bn2", width, width, 3, stride),
            expand: ConvBn::new(p / "conv3", p / "bn3", width, cout, 1, 1),
            downsample: first.then(|| {
                let d = p / "downsample";
                ConvBn::new(&d / "0", &d / "1", cin, cout, 1, stride)
            }),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let y = self.reduce.forward(x).relu();
        let y = self.spatial.forward(&y).relu();
        let y = self.expand.forward(&y);
        let skip = match &self.downsample {
            Some(d) => d.forward(x),
            None => x.shallow_clone(),
        };
        (y + skip).relu()
    }
}

/// ResNet-50 stem + layer1..3 and the one-level FPN.
#[derive(Debug)]
pub(crate) struct ImageBranch {
    stem: ConvBn,
    blocks: Vec<Bottleneck>,
    lateral: nn::Conv2D,
    fpn: nn::Conv2D,
}

impl ImageBranch {
    /// Builds on the VarStore root (`img_backbone.*`, `img_neck.*`).
    pub(crate) fn new(root: &nn::Path) -> ImageBranch {
        let bb = root / "img_backbone";
        let stem = ConvBn::new(&bb / "conv1", &bb / "bn1", 3, 64, 7, 2);
        let mut blocks = Vec::new();
        let mut cin = 64;
        for (s, (n, width, stride)) in STAGES.into_iter().enumerate() {
            let layer = &bb / format!("layer{}", s + 1);
            for b in 0..n {
                let first = b == 0;
                blocks.push(Bottleneck::new(
                    &(&layer / b),
                    cin,
                    width,
                    if first { stride } else { 1 },
                    first,
                ));
                cin = 4 * width;
            }
        }
        let neck = root / "img_neck";
        ImageBranch {
            stem,
            blocks,
            lateral: conv(
                &neck / "lateral_convs" / "0" / "conv",
                cin,
                IMAGE_FEATURE_CHANNELS,
                1,
                1,
                0,
                true,
            ),
            fpn: conv(
                &neck / "fpn_convs" / "0" / "conv",
                IMAGE_FEATURE_CHANNELS,
                IMAGE_FEATURE_CHANNELS,
                3,
                1,
                1,
                true,
            ),
        }
    }

    /// The kind the branch computes in (its weights'; float32 unless the var store was cast).
    pub(crate) fn kind(&self) -> Kind {
        self.stem.conv.ws.kind()
    }

    /// The normalised image [3, H, W] -> (layer3 [1024, h, w], FPN output [128, h, w]) in
    /// the branch's kind, h = ceil-ish H / 16 as the strided convolutions round (24 x 77 at
    /// 370 x 1220).
    pub(crate) fn forward(&self, image: &Tensor) -> (Tensor, Tensor) {
        let image = image.to_kind(self.kind());
        let x = self.stem.forward(&image.unsqueeze(0)).relu().max_pool2d(
            [3, 3],
            [2, 2],
            [1, 1],
            [1, 1],
            false,
        );
        let c4 = self.blocks.iter().fold(x, |x, b| b.forward(&x));
        // FPN with one input level and num_outs = 1: no top-down path, no norm, no activation.
        let feat = c4.apply(&self.lateral).apply(&self.fpn);
        (c4.squeeze_dim(0), feat.squeeze_dim(0))
    }
}
