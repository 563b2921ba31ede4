//! The released refine part: seeds from the depth branch's occupancy logit, SGB over the
//! seeds, the prior MLP for every other voxel (the filled grid), then the two prototype steps
//! as released, PGSI and tail mining (PGTM). docs/released-sgn.md, sec. 1 and quirks 6-9.
//!
//! Variables (paths = released keys, under the checkpoint root):
//! `pts_bbox_head.mlp_prior.{0,1,3}`, `pts_bbox_head.aux_occ_head.{0,1,3}`,
//! `pts_bbox_head.input_prototype_module.*`, `pts_bbox_head.tail_voxel_selector.
//! {prototype_module.*, proto_adapter.{0,2}, min_tail_voxels}` and
//! `pts_bbox_head.output_prototype_module.*` (its readiness gates tail mining), and SGB
//! (`pts_bbox_head.sgb.*`, [`Sgb`]: submanifold sparse convolutions over the seeds;
//! [`ReleasedRefine::forward_with_sgb_output`] takes its output from elsewhere instead).
//! Not built, as they never act at inference: `tail_voxel_selector.tail_mlp.*`, every
//! `prototype_proj.*`, `occ_header.*`, `sem_header.*`.
//!
//! Layouts: grids [C, x, y, z] (half grid), flat indices in C order over (x, y, z).

use tch::nn;
use tch::{Device, Kind, Tensor};

use super::config::{EMBED, ReleasedConfig, TailTieBreak};
use super::dense::{
    Conv3d, GroupNorm, LayerNorm, Linear, buffer, grid_rows, normalize_rows, rows_to_grid,
};
use super::parts::{LiftOut, RefineOut};
use super::prototypes::ReleasedPrototypeModule;
use super::sgb::Sgb;
use crate::error::{Result, shape_error};

/// Hidden width of the prior MLP (128 -> 64 -> 128).
const PRIOR_HIDDEN: i64 = 64;
/// Hidden width of the tail selector's prototype adapter (128 -> 32 -> 128).
const ADAPTER_HIDDEN: i64 = 32;
/// Channels and groups of the auxiliary head's GroupNorm.
const AUX_CHANNELS: i64 = 64;
const AUX_GROUPS: i64 = 32;
/// PGSI's softmax temperature over the cosines.
const PGSI_TEMPERATURE: f64 = 0.2;
/// Tail mining's scale of the cosines before its softmax.
const TAIL_SOFTMAX_SCALE: f64 = 10.0;

/// The seed voxels of one frame.
#[derive(Debug)]
pub struct Seeds {
    /// bool [x, y, z]: occupancy logit > 0 (every voxel when fewer than 2 are).
    pub mask: Tensor,
    /// Flat indices of the seeds, int64 [S], ascending (the order of SGB's rows).
    pub indices: Tensor,
    /// Grid coordinates (x, y, z) of the seeds, int64 [S, 3], rows as `indices`.
    pub xyz: Tensor,
}

impl Seeds {
    /// S.
    pub fn count(&self) -> i64 {
        self.indices.size()[0]
    }
}

/// The GroupNorm auxiliary occupancy head `pts_bbox_head.aux_occ_head`: Conv3d 128 -> 64
/// (3x3x3), GroupNorm(32), ReLU, Conv3d 64 -> K (1x1x1). Its argmax is PGSI's mask.
#[derive(Debug)]
struct AuxHead {
    conv0: Conv3d,
    norm1: GroupNorm,
    conv3: Conv3d,
}

/// The released refine part (see the module docs).
#[derive(Debug)]
pub struct ReleasedRefine {
    sgb: Sgb,
    prior0: Linear,
    prior1: LayerNorm,
    prior3: Linear,
    aux: AuxHead,
    /// `input_prototype_module`: built so its keys load, never read. The released module is
    /// registered twice and loading leaves the second copy, `tail_voxel_selector.
    /// prototype_module`, in force; `shared_prototypes` below is that copy.
    _input_prototypes: ReleasedPrototypeModule,
    /// `tail_voxel_selector.prototype_module`: the in-force copy of the shared input / tail
    /// module (PGSI's gate and prototypes, tail mining's ranking prototypes).
    shared_prototypes: ReleasedPrototypeModule,
    /// `output_prototype_module`: its readiness gates tail mining (as released).
    output_prototypes: ReleasedPrototypeModule,
    adapter0: Linear,
    adapter2: Linear,
    min_tail_voxels: Tensor,
    /// Prototype rows of the tail classes (class id - 1), int64 [T].
    tail_rows: Tensor,
    tail_ratio: f64,
    tie_break: TailTieBreak,
    grid: [i64; 3],
    classes: i64,
    device: Device,
}

impl ReleasedRefine {
    /// Builds the part's variables under `root` (the checkpoint root: paths are the released
    /// keys, `pts_bbox_head.mlp_prior.0.weight`, ...).
    pub fn new(root: &nn::Path, cfg: &ReleasedConfig) -> Result<ReleasedRefine> {
        cfg.validate()?;
        let h = root / "pts_bbox_head";
        let k = cfg.num_classes;
        let mp = &h / "mlp_prior";
        let ap = &h / "aux_occ_head";
        let tv = &h / "tail_voxel_selector";
        let pa = &tv / "proto_adapter";
        let dev = root.device();
        Ok(ReleasedRefine {
            sgb: Sgb::new(&(&h / "sgb"), cfg)?,
            prior0: Linear::new(&(&mp / "0"), EMBED, PRIOR_HIDDEN),
            prior1: LayerNorm::new(&(&mp / "1"), PRIOR_HIDDEN),
            prior3: Linear::new(&(&mp / "3"), PRIOR_HIDDEN, EMBED),
            aux: AuxHead {
                conv0: Conv3d::cube(&(&ap / "0"), EMBED, AUX_CHANNELS, 3, 1, true),
                norm1: GroupNorm::new(&(&ap / "1"), AUX_GROUPS, AUX_CHANNELS),
                conv3: Conv3d::cube(&(&ap / "3"), AUX_CHANNELS, k, 1, 1, true),
            },
            _input_prototypes: ReleasedPrototypeModule::input(
                &(&h / "input_prototype_module"),
                cfg,
            ),
            shared_prototypes: ReleasedPrototypeModule::input(&(&tv / "prototype_module"), cfg),
            output_prototypes: ReleasedPrototypeModule::output(root, cfg),
            adapter0: Linear::new(&(&pa / "0"), EMBED, ADAPTER_HIDDEN),
            adapter2: Linear::new(&(&pa / "2"), ADAPTER_HIDDEN, EMBED),
            min_tail_voxels: buffer(&tv, "min_tail_voxels", &[], Kind::Int64),
            tail_rows: Tensor::from_slice(
                &cfg.tail_classes.iter().map(|c| c - 1).collect::<Vec<i64>>(),
            )
            .to_device(dev),
            tail_ratio: cfg.tail_topk_ratio,
            tie_break: cfg.tail_tie_break,
            grid: cfg.feature_grid(),
            classes: k,
            device: dev,
        })
    }

    /// The in-force input / tail prototype module (`tail_voxel_selector.prototype_module`).
    pub fn shared_prototypes(&self) -> &ReleasedPrototypeModule {
        &self.shared_prototypes
    }

    /// The output prototype module (EchoOOD's prototypes: [`super::scoring_prototypes`]).
    pub fn output_prototypes(&self) -> &ReleasedPrototypeModule {
        &self.output_prototypes
    }

    /// Whether PGSI acts (the shared module's own gate; false for the released checkpoints,
    /// whose input prototypes are at step 0).
    pub fn pgsi_active(&self) -> bool {
        self.shared_prototypes.in_use()
    }

    /// Whether tail mining acts: gated, as released, by the OUTPUT module's readiness (true
    /// for the released checkpoints) although it ranks with the shared input module's
    /// prototypes.
    pub fn tail_mining_active(&self) -> bool {
        self.output_prototypes.in_use()
    }

    /// Inference: lift's output -> the refined grid and the tail picks.
    pub fn forward(&self, lift: &LiftOut) -> Result<RefineOut> {
        tch::no_grad(|| {
            let features = self.check_features(&lift.features)?;
            let seeds = self.seeds(&lift.occupancy)?;
            let seed_feats = features
                .reshape([EMBED, -1])
                .index_select(1, &seeds.indices)
                .tr()
                .contiguous();
            let seed_out = self.sgb(&seed_feats, &seeds.xyz)?;
            let filled = self.fill(&features, &seeds, &seed_out)?;
            self.prototype_steps(&filled, &seeds)
        })
    }

    /// The kind the part computes in: float32, or bfloat16 once its var store is cast
    /// ([`super::LoadedReleased::at_precision`]); its outputs are float32 either way.
    pub fn kind(&self) -> Kind {
        self.prior0.weight.kind()
    }

    /// [`ReleasedRefine::forward`] with SGB's output given: `sgb_out` [S, 128], one row per
    /// seed in ascending flat order ([`Seeds::indices`]).
    pub fn forward_with_sgb_output(&self, lift: &LiftOut, sgb_out: &Tensor) -> Result<RefineOut> {
        tch::no_grad(|| {
            let features = self.check_features(&lift.features)?;
            let seeds = self.seeds(&lift.occupancy)?;
            let filled = self.fill(&features, &seeds, sgb_out)?;
            self.prototype_steps(&filled, &seeds)
        })
    }

    /// SGB over the seeds: seed features [S, 128] (the lifted features at the seeds,
    /// ascending flat order) and their (x, y, z) coordinates int64 [S, 3] -> [S, 128], rows
    /// in the same order ([`Sgb::forward`]).
    fn sgb(&self, seed_feats: &Tensor, seed_xyz: &Tensor) -> Result<Tensor> {
        self.sgb.forward(seed_feats, seed_xyz)
    }

    fn check_features(&self, features: &Tensor) -> Result<Tensor> {
        let [x, y, z] = self.grid;
        if features.size() != [EMBED, x, y, z] {
            return Err(shape_error(
                "features",
                format!("[{EMBED}, {x}, {y}, {z}] (the lifted half grid)"),
                features.size(),
            ));
        }
        Ok(features.to_device(self.device).to_kind(self.kind()))
    }

    /// The seeds of an occupancy logit [x, y, z]: logit > 0; fewer than 2 such voxels makes
    /// every voxel a seed (as released).
    pub fn seeds(&self, occupancy: &Tensor) -> Result<Seeds> {
        let [x, y, z] = self.grid;
        if occupancy.size() != [x, y, z] {
            return Err(shape_error(
                "occupancy",
                format!("[{x}, {y}, {z}] (the half grid)"),
                occupancy.size(),
            ));
        }
        let mut mask = occupancy.to_device(self.device).gt(0.0);
        if mask.sum(Kind::Int64).int64_value(&[]) < 2 {
            mask = mask.ones_like();
        }
        let flat = mask.reshape([-1]);
        let indices = flat.nonzero().squeeze_dim(1);
        let xyz = Tensor::stack(
            &[
                indices.floor_divide_scalar(y * z),
                indices.floor_divide_scalar(z).remainder(y),
                indices.remainder(z),
            ],
            1,
        );
        Ok(Seeds { mask, indices, xyz })
    }

    /// The filled grid (`vox_after_sgb`) [128, x, y, z]: SGB's rows at the seeds, the prior
    /// MLP (Linear 128->64, LayerNorm, LeakyReLU(0.01), Linear 64->128) of the lifted
    /// features elsewhere. Storage is channels-last (per-voxel rows of 128 channels).
    pub fn fill(&self, features: &Tensor, seeds: &Seeds, sgb_out: &Tensor) -> Result<Tensor> {
        let features = self.check_features(features)?;
        let s = seeds.count();
        if sgb_out.size() != [s, EMBED] {
            return Err(shape_error(
                "sgb_out",
                format!("[{s}, {EMBED}] (one row per seed)"),
                sgb_out.size(),
            ));
        }
        let [x, y, z] = self.grid;
        // The prior MLP runs on every voxel's row (the seeds are ~1 % of the grid) and SGB's
        // rows then replace the seeds': the same values as the prior on the non-seeds alone,
        // without gathering them.
        let rows = grid_rows(&features);
        let mut rows = self.prior3.forward(
            &self
                .prior1
                .forward(&self.prior0.forward(&rows))
                .leaky_relu(),
        );
        let _ = rows.index_copy_(
            0,
            &seeds.indices,
            &sgb_out.to_device(self.device).to_kind(self.kind()),
        );
        Ok(rows.view([x, y, z, EMBED]).permute([3, 0, 1, 2]))
    }

    /// The auxiliary head's logits [K, x, y, z] of a filled grid [128, x, y, z] (PGSI's mask
    /// is "non-seed and argmax != empty").
    pub fn aux_logits(&self, filled: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let x = filled.to_device(self.device).unsqueeze(0);
            let a = self.aux.norm1.forward(&self.aux.conv0.forward(&x)).relu();
            self.aux.conv3.forward(&a).squeeze_dim(0)
        })
    }

    /// PGSI then tail mining on a filled grid [128, x, y, z] (as released; see the methods).
    pub fn prototype_steps(&self, filled: &Tensor, seeds: &Seeds) -> Result<RefineOut> {
        tch::no_grad(|| {
            let filled = self.check_features(filled)?;
            let mut rows = grid_rows(&filled);
            if self.pgsi_active() {
                let aux = self.aux_logits(&filled);
                rows = self.pgsi(&rows, &seeds.mask, &aux);
            }
            let tail_indices = if self.tail_mining_active() {
                let k = self.tail_count(seeds.count());
                let (r, chosen) = self.tail_mining(&rows, k);
                rows = r;
                chosen
            } else {
                Tensor::zeros([0], (Kind::Int64, self.device))
            };
            Ok(RefineOut {
                features: rows_to_grid(&rows, self.grid).to_kind(Kind::Float),
                tail_indices,
            })
        })
    }

    /// PGSI as released, on voxel rows [N, 128]: every non-seed voxel whose auxiliary argmax is
    /// not empty gets `alpha * softmax(cos(x, P) / 0.2) @ P` added, P the initialised rows of
    /// the shared module. (Docs quirk 8: never runs for the released checkpoints.)
    fn pgsi(&self, rows: &Tensor, seed_mask: &Tensor, aux: &Tensor) -> Tensor {
        let m = &self.shared_prototypes;
        let live = m.initialized().to_kind(Kind::Bool).nonzero().squeeze_dim(1);
        let kind = rows.kind();
        let p = m.prototypes().index_select(0, &live).to_kind(kind);
        let sim = normalize_rows(rows).matmul(&normalize_rows(&p).tr()); // [N, K']
        let weights = (sim / PGSI_TEMPERATURE)
            .softmax(1, Kind::Float)
            .to_kind(kind);
        let add = weights.matmul(&p) * m.alpha().to_kind(kind);
        let mask = seed_mask
            .reshape([-1])
            .logical_not()
            .logical_and(&aux.argmax(0, false).reshape([-1]).ne(0));
        rows + add.where_self(&mask.unsqueeze(1), &add.zeros_like())
    }

    /// The number of voxels tail mining takes for S seeds, as released: trunc(float32(S) *
    /// ratio) in float32, at least the checkpoint's `min_tail_voxels`.
    pub fn tail_count(&self, seeds: i64) -> i64 {
        let k = (Tensor::from(seeds).to_kind(Kind::Float) * self.tail_ratio)
            .to_kind(Kind::Int64)
            .int64_value(&[]);
        k.max(self.min_tail_voxels.int64_value(&[]))
    }

    /// Tail mining as released, on voxel rows [N, 128]: rank every voxel by its best cosine to
    /// the tail classes' prototypes of the shared module (initialised or not), take the first
    /// k (ties by `TailTieBreak`), add `proto_adapter(softmax(10 cos) @ P)` to them. Returns
    /// the rows and the picks (int64 [k], rank order).
    ///
    /// Docs quirk 9: the released tail prototypes are zero, so every similarity is exactly 0,
    /// the k voxels come from the tie-break alone, and each gets the constant
    /// `W2 relu(b1) + b2`.
    fn tail_mining(&self, rows: &Tensor, k: i64) -> (Tensor, Tensor) {
        let n = rows.size()[0];
        let k = k.min(n);
        let p = self
            .shared_prototypes
            .prototypes()
            .index_select(0, &self.tail_rows)
            .to_kind(rows.kind());
        let pn = normalize_rows(&p);
        let best = normalize_rows(rows)
            .matmul(&pn.tr())
            .amax([1i64].as_slice(), false); // [N]
        let order = match self.tie_break {
            TailTieBreak::Stable => best.sort_stable(true, 0, true).1,
            // libtorch's default (unstable) sort on the CPU, as the released code calls it there.
            TailTieBreak::TorchCpu => best
                .to_device(Device::Cpu)
                .sort(0, true)
                .1
                .to_device(self.device),
        };
        let chosen = order.narrow(0, 0, k);
        let sel = rows.index_select(0, &chosen);
        let w = (normalize_rows(&sel).matmul(&pn.tr()) * TAIL_SOFTMAX_SCALE)
            .softmax(1, Kind::Float)
            .to_kind(rows.kind());
        let residual = self
            .adapter2
            .forward(&self.adapter0.forward(&w.matmul(&p)).relu());
        (rows.index_add(0, &chosen, &residual), chosen)
    }

    /// Number of classes K (the auxiliary head's outputs).
    pub fn num_classes(&self) -> i64 {
        self.classes
    }
}
