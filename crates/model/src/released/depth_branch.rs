//! The dense end of the released depth branch (SGN's `SGNHeadOcc` after its sparse stage):
//! the BEV U-Net over the soft occupancy with z as channels, and the 3-D segmentation head
//! `seg_head_1_2` giving the occupancy logit and the 8-channel guidance at the half grid
//! (docs/released-sgn.md sec. 1, "BEV U-Net" and "3-D seg head").
//!
//! Keys under `pts_bbox_head.pts_header`: `Encoder_block1..4`, `conv_out_scale_1_8`,
//! `deconv1_8`, `conv1_4`, `conv_out_scale_1_4`, `deconv1_4`, `deconv_1_8__1_2`, `conv1_2`,
//! `conv_out_scale_1_2`, `seg_head_1_2.*`. `deconv_1_8__1_1` and `deconv_1_4__1_1` are stored
//! in the checkpoints but no released forward uses them: not built.

use tch::Tensor;
use tch::nn::{self, ModuleT};

use super::config::GUIDANCE_CHANNELS;

/// Channels of the BEV U-Net's encoder blocks.
const ENCODER: [i64; 4] = [32, 48, 64, 80];
/// Dilations of the seg head's three residual branches.
const DILATIONS: [i64; 3] = [1, 2, 3];

fn conv2(p: nn::Path, cin: i64, cout: i64) -> nn::Conv2D {
    nn::conv2d(
        p,
        cin,
        cout,
        3,
        nn::ConvConfig {
            padding: 1,
            ..Default::default()
        },
    )
}

fn deconv2(p: nn::Path, c: i64, k: i64, stride: i64, padding: i64) -> nn::ConvTranspose2D {
    nn::conv_transpose2d(
        p,
        c,
        c,
        k,
        nn::ConvTransposeConfig {
            stride,
            padding,
            ..Default::default()
        },
    )
}

fn conv3(p: nn::Path, cin: i64, cout: i64, dilation: i64, bias: bool) -> nn::Conv3D {
    nn::conv3d(
        p,
        cin,
        cout,
        3,
        nn::ConvConfig {
            padding: dilation,
            dilation,
            bias,
            ..Default::default()
        },
    )
}

/// One encoder block: [max-pool 2], conv 3x3, ReLU, conv 3x3, ReLU (released indices 0, 2
/// for block 1 and 1, 3 after the pool).
#[derive(Debug)]
struct EncoderBlock {
    pool: bool,
    a: nn::Conv2D,
    b: nn::Conv2D,
}

impl EncoderBlock {
    fn new(p: &nn::Path, cin: i64, cout: i64, pool: bool) -> EncoderBlock {
        let (ia, ib) = if pool { ("1", "3") } else { ("0", "2") };
        EncoderBlock {
            pool,
            a: conv2(p / ia, cin, cout),
            b: conv2(p / ib, cout, cout),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let x = if self.pool {
            x.max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false)
        } else {
            x.shallow_clone()
        };
        x.apply(&self.a).relu().apply(&self.b).relu()
    }
}

/// BEV U-Net + `seg_head_1_2`.
#[derive(Debug)]
pub(crate) struct OccupancyHead {
    encoders: Vec<EncoderBlock>,
    out_1_8: nn::Conv2D,
    deconv1_8: nn::ConvTranspose2D,
    conv1_4: nn::Conv2D,
    out_1_4: nn::Conv2D,
    deconv1_4: nn::ConvTranspose2D,
    deconv_1_8_to_1_2: nn::ConvTranspose2D,
    conv1_2: nn::Conv2D,
    out_1_2: nn::Conv2D,
    seg_conv0: nn::Conv3D,
    seg_branches: Vec<[(nn::Conv3D, nn::BatchNorm); 2]>,
    guidance_conv: nn::Conv3D,
    guidance_bn: nn::BatchNorm,
    classes: nn::Conv3D,
}

impl OccupancyHead {
    /// Builds on `pts_bbox_head.pts_header`; `z_levels` = the point grid's Z (32), the
    /// U-Net's input channels.
    pub(crate) fn new(p: &nn::Path, z_levels: i64) -> OccupancyHead {
        let mut encoders = Vec::new();
        let mut cin = z_levels;
        for (i, c) in ENCODER.into_iter().enumerate() {
            encoders.push(EncoderBlock::new(
                &(p / format!("Encoder_block{}", i + 1)),
                cin,
                c,
                i > 0,
            ));
            cin = c;
        }
        let (o8, o4, o2) = (4, 8, z_levels / 2);
        let sh = p / "seg_head_1_2";
        let g = GUIDANCE_CHANNELS;
        let seg_branches = (0..DILATIONS.len())
            .map(|i| {
                let d = DILATIONS[i];
                [
                    (
                        conv3(&sh / "conv1" / i, g, g, d, false),
                        nn::batch_norm3d(&sh / "bn1" / i, g, Default::default()),
                    ),
                    (
                        conv3(&sh / "conv2" / i, g, g, d, false),
                        nn::batch_norm3d(&sh / "bn2" / i, g, Default::default()),
                    ),
                ]
            })
            .collect();
        OccupancyHead {
            encoders,
            out_1_8: conv2(p / "conv_out_scale_1_8", ENCODER[3], o8),
            deconv1_8: deconv2(p / "deconv1_8", o8, 6, 2, 2),
            conv1_4: conv2(p / "conv1_4", o8 + ENCODER[2], ENCODER[2]),
            out_1_4: conv2(p / "conv_out_scale_1_4", ENCODER[2], o4),
            deconv1_4: deconv2(p / "deconv1_4", o4, 6, 2, 2),
            deconv_1_8_to_1_2: deconv2(p / "deconv_1_8__1_2", o8, 4, 4, 0),
            conv1_2: conv2(p / "conv1_2", o4 + ENCODER[1] + o8, ENCODER[1]),
            out_1_2: conv2(p / "conv_out_scale_1_2", ENCODER[1], o2),
            seg_conv0: conv3(&sh / "conv0", 1, g, 1, true),
            seg_branches,
            guidance_conv: conv3(&sh / "guidance_layer" / "0", g, g, 1, true),
            guidance_bn: nn::batch_norm3d(&sh / "guidance_layer" / "1", g, Default::default()),
            classes: conv3(&sh / "conv_classes", g, 1, 1, true),
        }
    }

    /// The BEV U-Net on the dense soft occupancy [X, Y, Z]: its z levels are the channels,
    /// rows x, columns y. Returns [Z/2, X/2, Y/2] (channels = half-grid z).
    pub(crate) fn bev(&self, soft_occupancy: &Tensor) -> Tensor {
        let x = soft_occupancy.permute([2, 0, 1]).unsqueeze(0).contiguous();
        let e1 = self.encoders[0].forward(&x);
        let e2 = self.encoders[1].forward(&e1);
        let e3 = self.encoders[2].forward(&e2);
        let e4 = self.encoders[3].forward(&e3);
        let o8 = e4.apply(&self.out_1_8);
        let u4 = Tensor::cat(&[o8.apply(&self.deconv1_8), e3], 1)
            .apply(&self.conv1_4)
            .relu();
        let o4 = u4.apply(&self.out_1_4);
        // concatenation order as released: [up(o4), e2, up(o8)]
        let u2 = Tensor::cat(
            &[
                o4.apply(&self.deconv1_4),
                e2,
                o8.apply(&self.deconv_1_8_to_1_2),
            ],
            1,
        )
        .apply(&self.conv1_2)
        .relu();
        u2.apply(&self.out_1_2).squeeze_dim(0)
    }

    /// The seg head on the BEV map [Zh, Xh, Yh] read as a one-channel volume (Zh, Xh, Yh):
    /// its Conv3d kernels run over the axes (z, x, y), as released. Returns the occupancy
    /// logit [Xh, Yh, Zh] and the guidance [8, Xh, Yh, Zh], permuted back to (x, y, z).
    pub(crate) fn seg_head(&self, bev: &Tensor) -> (Tensor, Tensor) {
        let x = bev.unsqueeze(0).unsqueeze(0).apply(&self.seg_conv0).relu();
        let mut acc: Option<Tensor> = None;
        for [(c1, b1), (c2, b2)] in &self.seg_branches {
            let y = b1.forward_t(&x.apply(c1), false).relu();
            let y = b2.forward_t(&y.apply(c2), false);
            acc = Some(match acc {
                Some(a) => a + y,
                None => y,
            });
        }
        let x = match acc {
            Some(a) => (a + &x).relu(),
            None => x,
        };
        let guidance = self
            .guidance_bn
            .forward_t(&x.apply(&self.guidance_conv), false)
            .relu();
        let logit = x.apply(&self.classes);
        let back = |t: Tensor| t.squeeze_dim(0).permute([0, 2, 3, 1]).contiguous();
        (back(logit).squeeze_dim(0), back(guidance))
    }
}
