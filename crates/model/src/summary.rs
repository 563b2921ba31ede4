//! Analytic parameter and FLOP counts per module, from the config's layer shapes alone (for
//! `proood model info`). Convention: a multiply-add is 2 FLOPs (`flops = 2 * macs`); counted
//! are convolutions (2 k^d Cin Cout per output element), transposed convolutions, linear
//! layers, the LayerNorms of the heads, bilinear/trilinear sampling (4 / 8 taps per output
//! value) and the prototype attention/similarity matrix products; batch norm, ReLU and other
//! elementwise work are left out. PGTM's psi and the tail head are counted for the upper
//! bound of K_top = `topk_ratio` x all feature voxels. Parameters are split into trainable
//! ones and buffers (batch-norm running statistics, prototypes); a test checks both against
//! the built var store.

use serde::Serialize;

use crate::config::{BlockKind, HeadPlacement, ModelConfig};

/// Cost of one module.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModuleCost {
    /// Module name, e.g. `lift.encoder`.
    pub name: String,
    /// Reporting group: `lift`, `refine`, `backbone`, `heads` or `prototypes`.
    pub group: &'static str,
    /// Trainable parameters.
    pub params: u64,
    /// Non-trainable buffers (batch-norm statistics, prototype state).
    pub buffers: u64,
    /// Multiply-adds per frame.
    pub macs: f64,
}

impl ModuleCost {
    /// FLOPs per frame (2 x multiply-adds).
    pub fn flops(&self) -> f64 {
        2.0 * self.macs
    }
}

/// Costs of every module for one image size.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSummary {
    /// Config name.
    pub config: String,
    /// Image [H, W] the encoder costs are for.
    pub image_hw: [i64; 2],
    /// One entry per module.
    pub modules: Vec<ModuleCost>,
}

impl ModelSummary {
    /// Trainable parameters in total.
    pub fn total_params(&self) -> u64 {
        self.modules.iter().map(|m| m.params).sum()
    }

    /// Buffers in total.
    pub fn total_buffers(&self) -> u64 {
        self.modules.iter().map(|m| m.buffers).sum()
    }

    /// FLOPs per frame in total.
    pub fn total_flops(&self) -> f64 {
        self.modules.iter().map(|m| m.flops()).sum()
    }

    /// (group, params, flops) summed per reporting group, in pipeline order.
    pub fn by_group(&self) -> Vec<(&'static str, u64, f64)> {
        ["lift", "refine", "backbone", "heads", "prototypes"]
            .into_iter()
            .map(|g| {
                let ms = self.modules.iter().filter(|m| m.group == g);
                let (p, f) = ms.fold((0, 0.0), |(p, f), m| (p + m.params, f + m.flops()));
                (g, p, f)
            })
            .collect()
    }

    /// A Markdown table (module | params | buffers | GFLOPs).
    pub fn to_markdown(&self) -> String {
        let mut s = format!(
            "Model `{}`, image {}x{} (W x H)\n\n| module | group | params | buffers | GFLOPs |\n|---|---|---:|---:|---:|\n",
            self.config, self.image_hw[1], self.image_hw[0]
        );
        for m in &self.modules {
            s += &format!(
                "| {} | {} | {} | {} | {:.3} |\n",
                m.name,
                m.group,
                m.params,
                m.buffers,
                m.flops() / 1e9
            );
        }
        s += &format!(
            "| **total** | | {} ({:.2} M) | {} | {:.3} |\n",
            self.total_params(),
            self.total_params() as f64 / 1e6,
            self.total_buffers(),
            self.total_flops() / 1e9
        );
        s
    }
}

fn conv_out(i: i64, k: i64, s: i64) -> i64 {
    (i + 2 * (k / 2) - k) / s + 1
}

#[derive(Default)]
struct Acc {
    params: u64,
    buffers: u64,
    macs: f64,
}

impl Acc {
    /// conv (no bias) + BN; `out` = output elements per channel.
    fn conv_bn(&mut self, kvol: i64, cin: i64, cout: i64, out: i64) {
        self.params += (kvol * cin * cout + 2 * cout) as u64;
        self.buffers += (2 * cout) as u64;
        self.macs += (kvol * cin * cout) as f64 * out as f64;
    }
    fn conv_bias(&mut self, kvol: i64, cin: i64, cout: i64, out: i64) {
        self.params += (kvol * cin * cout + cout) as u64;
        self.macs += (kvol * cin * cout) as f64 * out as f64;
    }
    fn linear(&mut self, cin: i64, cout: i64, rows: f64) {
        self.params += (cin * cout + cout) as u64;
        self.macs += (cin * cout) as f64 * rows;
    }
    fn norm_linear(&mut self, cin: i64, cout: i64, rows: f64, norm: bool) {
        if norm {
            self.params += (2 * cin) as u64;
            self.macs += 4.0 * cin as f64 * rows;
        }
        self.linear(cin, cout, rows);
    }
    fn done(self, name: &str, group: &'static str) -> ModuleCost {
        ModuleCost {
            name: name.into(),
            group,
            params: self.params,
            buffers: self.buffers,
            macs: self.macs,
        }
    }
}

impl ModelConfig {
    /// Parameters and FLOPs per module for an image of `image_hw` = [H, W].
    pub fn summary(&self, image_hw: [i64; 2]) -> ModelSummary {
        let mut modules = Vec::new();
        let e = &self.encoder;
        // lift.encoder
        let mut a = Acc::default();
        let (mut h, mut w) = (conv_out(image_hw[0], 7, 2), conv_out(image_hw[1], 7, 2));
        a.conv_bn(49, 3, e.stem_channels, h * w);
        h = conv_out(h, 3, 2);
        w = conv_out(w, 3, 2);
        let mut cin = e.stem_channels;
        let mut stage_shapes = Vec::new();
        for s in &e.stages {
            for b in 0..s.blocks {
                let stride = if b == 0 { s.stride } else { 1 };
                let (ho, wo) = (conv_out(h, 3, stride), conv_out(w, 3, stride));
                let cout = match e.block {
                    BlockKind::Basic => {
                        a.conv_bn(9, cin, s.width, ho * wo);
                        a.conv_bn(9, s.width, s.width, ho * wo);
                        s.width
                    }
                    BlockKind::Bottleneck => {
                        a.conv_bn(1, cin, s.width, h * w);
                        a.conv_bn(9, s.width, s.width, ho * wo);
                        a.conv_bn(1, s.width, 4 * s.width, ho * wo);
                        4 * s.width
                    }
                };
                if stride != 1 || cin != cout {
                    a.conv_bn(1, cin, cout, ho * wo);
                }
                cin = cout;
                h = ho;
                w = wo;
            }
            stage_shapes.push((cin, h, w));
        }
        let first = e.stages.len() - e.fuse_stages;
        for (i, &(c, sh, sw)) in stage_shapes.iter().enumerate().skip(first) {
            a.conv_bias(1, c, e.out_channels, sh * sw);
            if i > first {
                a.macs +=
                    4.0 * (e.out_channels * stage_shapes[i - 1].1 * stage_shapes[i - 1].2) as f64;
            }
        }
        let (_, fh, fw) = stage_shapes[first];
        a.conv_bn(9, e.out_channels, e.out_channels, fh * fw);
        modules.push(a.done("lift.encoder", "lift"));
        // lift.flosp: bilinear sampling, 4 taps per value.
        let n = self.feature_voxels();
        let a = Acc {
            macs: 4.0 * (e.out_channels * n) as f64,
            ..Default::default()
        };
        modules.push(a.done("lift.flosp", "lift"));
        // lift.proposal
        let mut a = Acc::default();
        let k = self.lift.proposal_kernel;
        a.conv_bn(k * k * k, e.out_channels + 1, self.feat_channels, n);
        modules.push(a.done("lift.proposal", "lift"));
        let c = self.feat_channels;
        let k1 = self.num_classes - 1;
        let r = &self.refine;
        if self.has_aux_head() {
            let mut a = Acc::default();
            a.conv_bn(27, c, r.aux_hidden, n);
            a.conv_bias(1, r.aux_hidden, 1, n);
            modules.push(a.done("refine.aux_head", "refine"));
        }
        if self.modules.pgsi {
            let a = Acc {
                params: 1,
                macs: 2.0 * (n * k1 * c) as f64,
                ..Default::default()
            }; // distances + weighted sum
            modules.push(a.done("refine.pgsi", "refine"));
        }
        let top = (r.topk_ratio * n as f64).ceil();
        if self.modules.pgtm {
            let mut a = Acc {
                macs: (n * k1 * c) as f64 + top * (k1 * c) as f64,
                ..Default::default()
            };
            a.linear(c, r.psi_hidden, top);
            a.linear(r.psi_hidden, c, top);
            modules.push(a.done("refine.pgtm", "refine"));
        }
        // backbone.unet
        let mut a = Acc::default();
        let levels = &self.backbone.levels;
        let nl = |l: usize| n / (1i64 << (3 * l));
        for (l, lv) in levels.iter().enumerate() {
            if l > 0 {
                a.conv_bn(27, levels[l - 1].channels, lv.channels, nl(l));
            }
            for _ in 0..lv.blocks {
                a.conv_bn(27, lv.channels, lv.channels, nl(l));
                a.conv_bn(27, lv.channels, lv.channels, nl(l));
            }
        }
        for l in 0..levels.len().saturating_sub(1) {
            let (ci, co) = (levels[l + 1].channels, levels[l].channels);
            a.params += (8 * ci * co + 2 * co) as u64;
            a.buffers += (2 * co) as u64;
            a.macs += (8 * ci * co * nl(l + 1)) as f64;
            for _ in 0..self.backbone.decoder_blocks {
                a.conv_bn(27, co, co, nl(l));
                a.conv_bn(27, co, co, nl(l));
            }
        }
        modules.push(a.done("backbone.unet", "backbone"));
        // heads
        let nlab = self.label_voxels();
        let upsampled = nlab != n;
        let kc = self.num_classes;
        let mut a = Acc::default();
        match self.backbone.head {
            HeadPlacement::LabelGrid => {
                a.norm_linear(c, kc, nlab as f64, self.backbone.head_layer_norm)
            }
            HeadPlacement::FeatureGrid => {
                a.norm_linear(c, kc, n as f64, self.backbone.head_layer_norm);
                if upsampled {
                    a.macs += 8.0 * (kc * nlab) as f64;
                }
            }
        }
        if self.backbone.head_depth_hits {
            // w_hit [K], one multiply-add per class and label voxel.
            a.params += kc as u64;
            a.macs += (kc * nlab) as f64;
        }
        if upsampled {
            a.macs += 8.0 * (c * nlab) as f64; // features to the label grid
        }
        modules.push(a.done("backbone.ssc_head", "heads"));
        if self.modules.pgtm {
            let mut a = Acc::default();
            a.norm_linear(c, kc, top, true);
            modules.push(a.done("backbone.tail_head", "heads"));
        }
        let a = Acc {
            buffers: (k1 * c + 2 * k1 + 1) as u64,
            ..Default::default()
        };
        modules.push(a.done("prototypes", "prototypes"));
        ModelSummary {
            config: self.name.clone(),
            image_hw,
            modules,
        }
    }
}
