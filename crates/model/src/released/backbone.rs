//! The released backbone part: the refined grid and the depth branch's guidance (136
//! channels) through SDB (`pts_bbox_head.sdb`), the x2 trilinear upsampling with
//! `align_corners = true` (docs quirk 10), and the SSC header
//! `pts_bbox_head.ssc_header.mlp_head.{0,1}` (LayerNorm(64) + Linear 64 -> K per voxel).
//!
//! The 3-D convolutions run in libtorch's channels-last layout (the same numbers to float
//! noise, faster on the CPU); the part's outputs are C order.

use tch::nn;
use tch::{Device, Kind, Tensor};

use super::config::{EMBED, GUIDANCE_CHANNELS, HEAD_CHANNELS, ReleasedConfig};
use super::dense::{LayerNorm, Linear, channels_last_batch, grid_rows, rows_to_grid};
use super::parts::BackboneOut;
use super::sdb::Sdb;
use crate::error::{Result, shape_error};

/// MPAC blocks in the released SDB.
const SDB_DEPTH: usize = 3;

/// The released backbone part (see the module docs).
#[derive(Debug)]
pub struct ReleasedBackbone {
    sdb: Sdb,
    header: ReleasedHeader,
    grid: [i64; 3],
    label_grid: [i64; 3],
}

/// The SSC header alone (`pts_bbox_head.ssc_header.mlp_head.{0,1}`, [`super::prefixes::HEADER`]):
/// LayerNorm(64) + Linear 64 -> K per voxel of the upsampled SDB output.
#[derive(Debug)]
pub struct ReleasedHeader {
    norm: LayerNorm,
    fc: Linear,
    classes: i64,
    device: Device,
}

impl ReleasedHeader {
    /// Builds the header's variables under `root` (the checkpoint root).
    pub fn new(root: &nn::Path, cfg: &ReleasedConfig) -> Result<ReleasedHeader> {
        cfg.validate()?;
        let mh = root / "pts_bbox_head" / "ssc_header" / "mlp_head";
        Ok(ReleasedHeader {
            norm: LayerNorm::new(&(&mh / "0"), HEAD_CHANNELS),
            fc: Linear::new(&(&mh / "1"), HEAD_CHANNELS, cfg.num_classes),
            classes: cfg.num_classes,
            device: root.device(),
        })
    }

    /// The header on features [64, X, Y, Z] (any strides; channels-last storage is the fast
    /// case, as [`upsample_features`] gives): LayerNorm over the 64 channels and Linear per
    /// voxel -> logits [K, X, Y, Z] float32, C order (class-major).
    pub fn forward(&self, features: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let s = features.size();
            let rows = grid_rows(&features.to_device(self.device).to_kind(self.kind()));
            let normed = self.norm.forward(&rows);
            self.fc
                .bias
                .unsqueeze(1)
                .addmm(&self.fc.weight, &normed.tr())
                .view([self.classes, s[1], s[2], s[3]])
                .to_kind(Kind::Float)
        })
    }

    /// The kind it computes in (its weights').
    pub fn kind(&self) -> Kind {
        self.fc.weight.kind()
    }

    /// Number of classes K.
    pub fn num_classes(&self) -> i64 {
        self.classes
    }
}

impl ReleasedBackbone {
    /// Builds the part's variables under `root` (the checkpoint root: paths are the released
    /// keys, `pts_bbox_head.sdb.conv_in.weight`, ...).
    pub fn new(root: &nn::Path, cfg: &ReleasedConfig) -> Result<ReleasedBackbone> {
        cfg.validate()?;
        let h = root / "pts_bbox_head";
        Ok(ReleasedBackbone {
            sdb: Sdb::new(
                &(&h / "sdb"),
                EMBED + GUIDANCE_CHANNELS,
                HEAD_CHANNELS,
                SDB_DEPTH,
            ),
            header: ReleasedHeader::new(root, cfg)?,
            grid: cfg.feature_grid(),
            label_grid: cfg.label_grid,
        })
    }

    /// Inference: refined [128, x, y, z] and guidance [8, x, y, z] -> SDB's output
    /// [64, x, y, z] and the SSC logits [K, X, Y, Z] (both C order).
    pub fn forward(&self, refined: &Tensor, guidance: &Tensor) -> Result<BackboneOut> {
        let features = self.sdb_features(refined, guidance)?;
        let logits = self.header(&upsample_features(&features, self.label_grid));
        Ok(BackboneOut { features, logits })
    }

    /// SDB alone: refined [128, x, y, z] and guidance [8, x, y, z] -> [64, x, y, z], C order.
    pub fn sdb_features(&self, refined: &Tensor, guidance: &Tensor) -> Result<Tensor> {
        let [x, y, z] = self.grid;
        if refined.size() != [EMBED, x, y, z] {
            return Err(shape_error(
                "refined",
                format!("[{EMBED}, {x}, {y}, {z}] (the refined half grid)"),
                refined.size(),
            ));
        }
        if guidance.size() != [GUIDANCE_CHANNELS, x, y, z] {
            return Err(shape_error(
                "guidance",
                format!("[{GUIDANCE_CHANNELS}, {x}, {y}, {z}] (the depth branch's guidance)"),
                guidance.size(),
            ));
        }
        Ok(tch::no_grad(|| {
            let f = |t: &Tensor| t.to_device(self.header.device).to_kind(self.kind());
            let both = Tensor::cat(
                &[
                    f(refined).reshape([EMBED, -1]),
                    f(guidance).reshape([GUIDANCE_CHANNELS, -1]),
                ],
                0,
            );
            let input = channels_last_batch(&both.view([EMBED + GUIDANCE_CHANNELS, x, y, z]));
            rows_to_grid(
                &grid_rows(&self.sdb.forward(&input).squeeze_dim(0)),
                self.grid,
            )
            .to_kind(Kind::Float)
        }))
    }

    /// The SSC header on header features [64, X, Y, Z] ([`ReleasedHeader::forward`]).
    pub fn header(&self, features: &Tensor) -> Tensor {
        self.header.forward(features)
    }

    /// The kind the part computes in: float32, or bfloat16 once its var store is cast
    /// ([`super::LoadedReleased::at_precision`]); its outputs are float32 either way.
    pub fn kind(&self) -> Kind {
        self.header.kind()
    }

    /// Number of classes K.
    pub fn num_classes(&self) -> i64 {
        self.header.num_classes()
    }
}

/// The features EchoOOD scores and the header sees: SDB's output [64, x, y, z] upsampled x2,
/// trilinear with `align_corners = true`, to `label_grid` -> [64, X, Y, Z]. The result's
/// storage is channels-last (per-voxel rows of 64 contiguous channels: the header's and
/// EchoOOD's fast layout); call `.contiguous()` for C order.
pub fn upsample_features(sdb_out: &Tensor, label_grid: [i64; 3]) -> Tensor {
    tch::no_grad(|| {
        channels_last_batch(&sdb_out.to_kind(Kind::Float))
            .upsample_trilinear3d(label_grid, true, None, None, None)
            .squeeze_dim(0)
    })
}
