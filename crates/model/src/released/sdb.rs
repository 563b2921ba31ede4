//! SGN's dense diffusion block as released (`pts_bbox_head.sdb`): `conv_in` (Conv3d 3x3x3,
//! 136 -> 64), three MPAC blocks (`diffusion.{0,1,2}`), ASPP (`aspp`). docs/released-sgn.md,
//! sec. 1 "MPAC" and "ASPP".

use tch::Tensor;
use tch::nn;

use super::dense::Conv3d;

/// Kernel sizes of MPAC's three branches per axis.
const MPAC_KERNELS: [i64; 3] = [3, 5, 7];
/// Dilations of ASPP's three branches.
const ASPP_DILATIONS: [i64; 3] = [1, 2, 4];

/// One MPAC pass: the three 1-D convolutions along one tensor axis.
#[derive(Debug)]
struct AxisPass {
    convs: Vec<Conv3d>,
    /// Gate group (channels 3g..3g+2 of `conv_mx`) of this pass.
    gate_group: i64,
}

/// One MPAC block (`sdb.diffusion.i`), residual.
///
/// `conv_mx` (1x1x1, no bias) gives 9 gate maps, read as [3 groups, 3 kernels] = channel
/// 3g + i, softmax over the kernels within a group. Three passes in this order, each feeding
/// the next and each the sum over kernels k = 3, 5, 7 of gate * ReLU(conv_k):
/// `conv_1x1xk` (kernel along tensor axis 4 = grid Z) with gate group 2, then `conv_1xkx1`
/// (axis 3 = Y) with group 1, then `conv_kx1x1` (axis 2 = X) with group 0. Output
/// ReLU(pass 3 + input). (The released code calls group 0 "z", reading the tensor as
/// (D, H, W); in this grid tensor axis 2 is X.)
#[derive(Debug)]
struct Mpac {
    conv_mx: Conv3d,
    passes: [AxisPass; 3],
}

impl Mpac {
    fn new(p: &nn::Path, c: i64) -> Mpac {
        let pass = |name: &str, kernel: fn(i64) -> [i64; 3], gate_group: i64| AxisPass {
            convs: MPAC_KERNELS
                .iter()
                .enumerate()
                .map(|(i, &k)| Conv3d::new(&(p / name / i), c, c, kernel(k), 1, true))
                .collect(),
            gate_group,
        };
        Mpac {
            conv_mx: Conv3d::cube(&(p / "conv_mx"), c, 9, 1, 1, false),
            passes: [
                pass("conv_1x1xk", |k| [1, 1, k], 2),
                pass("conv_1xkx1", |k| [1, k, 1], 1),
                pass("conv_kx1x1", |k| [k, 1, 1], 0),
            ],
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let gates = self.conv_mx.forward(x);
        let mut y = x.shallow_clone();
        for pass in &self.passes {
            let g = gates
                .narrow(1, 3 * pass.gate_group, 3)
                .softmax(1, tch::Kind::Float)
                .to_kind(x.kind());
            let mut acc: Option<Tensor> = None;
            for (i, conv) in pass.convs.iter().enumerate() {
                let t = conv.forward(&y).relu() * g.narrow(1, i as i64, 1);
                acc = Some(match acc {
                    None => t,
                    Some(a) => a + t,
                });
            }
            y = acc.expect("three kernels");
        }
        (y + x).relu()
    }
}

/// ASPP (`sdb.aspp`): 1x1x1 `reduce` 64 -> 32, three 3x3x3 convs with dilation (and padding)
/// 1, 2, 4 (`aspp_1`, `aspp_2`, `aspp_4`), concatenation 96 -> 1x1x1 `fusion` -> 64, ReLU.
#[derive(Debug)]
struct Aspp {
    reduce: Conv3d,
    branches: Vec<Conv3d>,
    fusion: Conv3d,
}

impl Aspp {
    fn new(p: &nn::Path, c: i64) -> Aspp {
        let h = c / 2;
        Aspp {
            reduce: Conv3d::cube(&(p / "reduce"), c, h, 1, 1, true),
            branches: ASPP_DILATIONS
                .iter()
                .map(|&d| Conv3d::cube(&(p / format!("aspp_{d}")), h, h, 3, d, true))
                .collect(),
            fusion: Conv3d::cube(
                &(p / "fusion"),
                h * ASPP_DILATIONS.len() as i64,
                c,
                1,
                1,
                true,
            ),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let r = self.reduce.forward(x);
        let b: Vec<Tensor> = self.branches.iter().map(|c| c.forward(&r)).collect();
        self.fusion.forward(&Tensor::cat(&b, 1)).relu()
    }
}

/// SDB: `conv_in`, `depth` MPAC blocks, ASPP.
#[derive(Debug)]
pub(crate) struct Sdb {
    conv_in: Conv3d,
    diffusion: Vec<Mpac>,
    aspp: Aspp,
}

impl Sdb {
    /// On `p` (`pts_bbox_head.sdb`): `cin` -> `c` channels.
    pub(crate) fn new(p: &nn::Path, cin: i64, c: i64, depth: usize) -> Sdb {
        Sdb {
            conv_in: Conv3d::cube(&(p / "conv_in"), cin, c, 3, 1, true),
            diffusion: (0..depth)
                .map(|i| Mpac::new(&(p / "diffusion" / i), c))
                .collect(),
            aspp: Aspp::new(&(p / "aspp"), c),
        }
    }

    /// x [1, cin, X, Y, Z] -> [1, c, X, Y, Z].
    pub(crate) fn forward(&self, x: &Tensor) -> Tensor {
        let mut y = self.conv_in.forward(x);
        for m in &self.diffusion {
            y = m.forward(&y);
        }
        self.aspp.forward(&y)
    }
}
