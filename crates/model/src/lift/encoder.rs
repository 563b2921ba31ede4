//! The 2D image encoder of the lift part: a ResNet (torchvision layout and key names: `conv1`,
//! `bn1`, `layer1..`, blocks `0..`, `downsample.0/1`) followed by a small top-down neck that
//! fuses the last `fuse_stages` stages into F^2D (paper Sec. 3.2, "2D image encoder that
//! extracts multi-scale features"). `sgn-dense` is ResNet-50 (the paper's encoder for ProOOD+SGN);
//! `tiny` a two-stage ResNet-18-style net.
//!
//! Differs from SGN: SGN feeds its own multi-scale 2D decoder; here one 1x1 lateral per fused
//! stage, bilinear top-down sums (align_corners = true) and one 3x3 conv + BN + ReLU.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::layers::{ConvBn, ResBlock2d};

use super::config::EncoderConfig;

/// ResNet-style encoder with a fusion neck.
#[derive(Debug)]
pub(crate) struct ImageEncoder {
    stem: ConvBn<nn::Conv2D>,
    layers: Vec<Vec<ResBlock2d>>,
    laterals: Vec<nn::Conv2D>,
    out: ConvBn<nn::Conv2D>,
    fuse: usize,
    mean: Tensor,
    std: Tensor,
}

impl ImageEncoder {
    /// Output channels of every stage.
    pub(crate) fn stage_channels(cfg: &EncoderConfig) -> Vec<i64> {
        cfg.stages
            .iter()
            .map(|s| ResBlock2d::out_channels(cfg.block, s.width))
            .collect()
    }

    pub(crate) fn new(p: &nn::Path, cfg: &EncoderConfig) -> ImageEncoder {
        let stem = ConvBn::new2d(p / "conv1", p / "bn1", 3, cfg.stem_channels, 7, 2);
        let mut cin = cfg.stem_channels;
        let mut layers = Vec::new();
        for (i, s) in cfg.stages.iter().enumerate() {
            let lp = p / format!("layer{}", i + 1);
            let mut blocks = Vec::new();
            for b in 0..s.blocks {
                let stride = if b == 0 { s.stride } else { 1 };
                blocks.push(ResBlock2d::new(&(&lp / b), cfg.block, cin, s.width, stride));
                cin = ResBlock2d::out_channels(cfg.block, s.width);
            }
            layers.push(blocks);
        }
        let chans = Self::stage_channels(cfg);
        let neck = p / "neck";
        let first = cfg.stages.len() - cfg.fuse_stages;
        let laterals = (first..cfg.stages.len())
            .map(|i| {
                nn::conv2d(
                    &neck / format!("lateral{}", i + 1),
                    chans[i],
                    cfg.out_channels,
                    1,
                    Default::default(),
                )
            })
            .collect();
        let out = ConvBn::new2d(
            &neck / "conv",
            &neck / "bn",
            cfg.out_channels,
            cfg.out_channels,
            3,
            1,
        );
        let dev = p.device();
        let mean = to_tensor3(cfg.pixel_mean, dev);
        let std = to_tensor3(cfg.pixel_std, dev);
        ImageEncoder {
            stem,
            layers,
            laterals,
            out,
            fuse: cfg.fuse_stages,
            mean,
            std,
        }
    }

    /// image [1, 3, H, W] in [0, 1] -> F^2D [1, C2, h, w].
    pub(crate) fn forward(&self, image: &Tensor, train: bool) -> Tensor {
        let x = (image - &self.mean) / &self.std;
        let mut x =
            self.stem
                .forward(&x, train, true)
                .max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        let mut outs = Vec::with_capacity(self.layers.len());
        for blocks in &self.layers {
            for b in blocks {
                x = b.forward(&x, train);
            }
            outs.push(x.shallow_clone());
        }
        let fused = &outs[outs.len() - self.fuse..];
        let mut y = self.laterals[self.fuse - 1].forward(&fused[self.fuse - 1]);
        for i in (0..self.fuse - 1).rev() {
            let lat = self.laterals[i].forward(&fused[i]);
            let size = lat.size();
            y = y.upsample_bilinear2d([size[2], size[3]], true, None, None) + lat;
        }
        self.out.forward(&y, train, true)
    }
}

fn to_tensor3(v: [f64; 3], dev: Device) -> Tensor {
    Tensor::from_slice(&[v[0] as f32, v[1] as f32, v[2] as f32])
        .view([1, 3, 1, 1])
        .to_device(dev)
        .to_kind(Kind::Float)
}
