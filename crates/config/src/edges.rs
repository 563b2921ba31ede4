//! The edge contract: what crosses each edge of the pipeline, written once. From this one
//! table follow the size of every edge's shared memory ([`plan_edges`]), the tensors a stage
//! must make and those the runtime carries on unchanged for it (the side channels: ground
//! truth, the depth hits, the seen space; [`EdgePlan::contract`]), and the table of
//! `stages/README.md` ([`markdown_table`], checked by a test).
//!
//! Whether a tensor is on an edge depends on the run ([`When`], decided at resolve time from
//! the checkpoint and the score options); whether it is in a given frame's message, for the
//! two tensors that exist only for frames with ground truth, on the frame ([`Presence`]).

use proood_runtime::message::{DType, MessageLayout, TensorSpec};
use serde::{Deserialize, Serialize};

use crate::resolved::StageName;

/// Camera image, u8 [3, H, W] (C, H, W order, as the model takes it).
pub const IMAGE: &str = "image";
/// P2 @ [Tr; 0 0 0 1], f64 [3, 4].
pub const IMAGE_FROM_VELO: &str = "image_from_velo";
/// The sequence's P0, P2 and Tr, f64 [3, 3, 4] (the released network back-projects with P0
/// and projects with P2's 3 x 3 block).
pub const CALIB: &str = "calib";
/// The released network's depth-branch occupancy logit, f32 [x, y, z] (seeds: > 0).
pub const OCCUPANCY: &str = "occupancy";
/// The released network's guidance feature, f32 [8, x, y, z].
pub const GUIDANCE: &str = "guidance";
/// The released network's SDB output at the feature grid, f32 [64, x, y, z]: the score stage
/// upsamples it (x2 trilinear) into the features EchoOOD scores.
pub const HEAD_FEATURES: &str = "head_features";
/// Depth map in metres, f32 [H, W].
pub const DEPTH: &str = "depth";
/// Precomputed pseudo-LiDAR points (the released point files), velodyne x, y, z, f32 [N, 3].
pub const POINTS: &str = "points";
/// Ground truth in training ids, u8 [X, Y, Z] (only for frames that have it).
pub const GT: &str = "gt";
/// F_coarse, f32 [C, x, y, z].
pub const COARSE: &str = "coarse";
/// Visible set V, bool [x, y, z].
pub const VISIBLE: &str = "visible";
/// The depth hits at the label grid as points per voxel, u8 [X, Y, Z] saturated at 255.
pub const LABEL_HITS: &str = "label_hits";
/// The frame's seen space at the label grid, bool [X, Y, Z].
pub const SEEN: &str = "seen";
/// F' (refine -> backbone) or F_refined (backbone -> score), f32 at the feature grid.
pub const FEATURES: &str = "features";
/// I_tail, i64 [n].
pub const TAIL_INDICES: &str = "tail_indices";
/// Predicted training ids, u8 [X*Y*Z].
pub const PRED: &str = "pred";
/// The primary OOD score, f32 [X*Y*Z].
pub const SCORES: &str = "scores";
/// The classes the scores saw (`pred` with the depth-conflict rule's voxels occupied), u8.
pub const SCORED_PRED: &str = "scored_pred";
/// The frame's ECE bins, made by the score stage from the softmax and the ground truth
/// ([`proood_metrics::EceFrame::to_bytes`]), u8 [`proood_metrics::EceFrame::BYTES`]; the
/// metrics stage adds them exactly as the 168 MB of probabilities they replace.
pub const ECE_BINS: &str = "ece_bins";

/// One dimension of a tensor, resolved against the run's [`Shapes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    Fixed(u64),
    /// Image height H (the run's largest).
    Height,
    /// Image width W.
    Width,
    /// Feature channels C.
    Channels,
    /// Feature grid axis 0, 1, 2.
    Feature(usize),
    /// Label grid axis 0, 1, 2.
    Label(usize),
    /// Every voxel of the label grid (X * Y * Z).
    LabelVoxels,
    /// Up to every voxel of the feature grid (x * y * z): a list of feature voxels.
    FeatureVoxels,
    /// Up to one row a pixel of the largest image (H * W): a list of points.
    Pixels,
}

/// When a tensor is on its edge at all.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum When {
    /// Always.
    Always,
    /// The label-grid depth hits travel from lift: the SSC head takes them, or the
    /// depth-conflict rule is on.
    Hits,
    /// `[score] unseen = "floor"` (the score stage needs the seen space).
    Seen,
    /// The depth-conflict rule is on in a run that records an MCAP (its OOD points).
    ScoredPred,
    /// The run's depth comes as depth maps (every source but `"points"`).
    DepthMaps,
    /// The run's depth comes as the released point files (`[stages.depth] source = "points"`).
    PointFiles,
}

/// Whether a tensor on its edge is in every frame's message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presence {
    /// Every frame.
    EveryFrame,
    /// Frames with ground truth only.
    FramesWithGt,
}

/// Which networks send a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// Every network.
    Any,
    /// The project's network (`tiny`, `sgn-dense`).
    Proood,
    /// The released ProOOD-SGN.
    Released,
}

/// Who puts a tensor on an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The producing stage computes it.
    Made,
    /// The runtime passes it on unchanged from the producer's input.
    Carried,
}

/// One tensor of an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TensorDef {
    /// Its name in the message.
    pub name: &'static str,
    /// Element type.
    pub dtype: DType,
    /// Shape (the largest, for a list).
    pub dims: &'static [Dim],
    /// Whether it may travel with a `<name>.strides` companion (a libtorch result in its own
    /// memory order).
    pub strided: bool,
    /// When it is on the edge.
    pub when: When,
    /// Whether every frame holds it.
    pub presence: Presence,
    /// Made or carried.
    pub origin: Origin,
    /// Which networks send it.
    pub family: Family,
    /// What it is, for the docs.
    pub what: &'static str,
}

/// The tensors of one edge, named by its producer.
#[derive(Debug, Clone, Copy)]
pub struct EdgeDef {
    /// The producing stage (the consumer is the next one).
    pub from: StageName,
    /// Its tensors.
    pub tensors: &'static [TensorDef],
}

const fn made(
    name: &'static str,
    dtype: DType,
    dims: &'static [Dim],
    strided: bool,
    when: When,
    what: &'static str,
) -> TensorDef {
    TensorDef {
        name,
        dtype,
        dims,
        strided,
        when,
        presence: Presence::EveryFrame,
        origin: Origin::Made,
        family: Family::Any,
        what,
    }
}

const fn only(family: Family, def: TensorDef) -> TensorDef {
    TensorDef { family, ..def }
}

const fn carried(def: TensorDef, when: When) -> TensorDef {
    TensorDef {
        origin: Origin::Carried,
        when,
        ..def
    }
}

use Dim::{Channels, Feature, FeatureVoxels, Fixed, Height, Label, LabelVoxels, Pixels, Width};

const LABEL_GRID: &[Dim] = &[Label(0), Label(1), Label(2)];
const FEATURE_GRID: &[Dim] = &[Feature(0), Feature(1), Feature(2)];

const GT_DEF: TensorDef = TensorDef {
    name: GT,
    dtype: DType::U8,
    dims: LABEL_GRID,
    strided: false,
    when: When::Always,
    presence: Presence::FramesWithGt,
    origin: Origin::Made,
    family: Family::Any,
    what: "ground truth in training ids (frames that have it)",
};
const IMAGE_DEF: TensorDef = made(
    IMAGE,
    DType::U8,
    &[Fixed(3), Height, Width],
    false,
    When::Always,
    "camera image, RGB, channels first",
);
const PROJECTION_DEF: TensorDef = made(
    IMAGE_FROM_VELO,
    DType::F64,
    &[Fixed(3), Fixed(4)],
    false,
    When::Always,
    "P2 @ [Tr; 0 0 0 1]",
);
const CALIB_DEF: TensorDef = made(
    CALIB,
    DType::F64,
    &[Fixed(3), Fixed(3), Fixed(4)],
    false,
    When::Always,
    "P0, P2, Tr",
);
const GUIDANCE_DEF: TensorDef = only(
    Family::Released,
    made(
        GUIDANCE,
        DType::F32,
        &[Fixed(8), Feature(0), Feature(1), Feature(2)],
        true,
        When::Always,
        "guidance feature",
    ),
);
const HITS_DEF: TensorDef = made(
    LABEL_HITS,
    DType::U8,
    LABEL_GRID,
    true,
    When::Hits,
    "depth points per label voxel (saturated at 255)",
);
const SEEN_DEF: TensorDef = made(
    SEEN,
    DType::Bool,
    LABEL_GRID,
    true,
    When::Seen,
    "the frame's seen space",
);
const GT_CARRIED: TensorDef = carried(GT_DEF, When::Always);

/// Every edge of the pipeline, in stream order.
pub const EDGES: [EdgeDef; 6] = [
    EdgeDef {
        from: StageName::Decode,
        tensors: &[IMAGE_DEF, PROJECTION_DEF, CALIB_DEF, GT_DEF],
    },
    EdgeDef {
        from: StageName::Depth,
        tensors: &[
            carried(IMAGE_DEF, When::Always),
            carried(PROJECTION_DEF, When::Always),
            carried(CALIB_DEF, When::Always),
            made(
                DEPTH,
                DType::F32,
                &[Height, Width],
                false,
                When::DepthMaps,
                "depth map, metres",
            ),
            only(
                Family::Released,
                made(
                    POINTS,
                    DType::F32,
                    &[Pixels, Fixed(3)],
                    false,
                    When::PointFiles,
                    "the released point file's points, velodyne x, y, z",
                ),
            ),
            GT_CARRIED,
        ],
    },
    EdgeDef {
        from: StageName::Lift,
        tensors: &[
            made(
                COARSE,
                DType::F32,
                &[Channels, Feature(0), Feature(1), Feature(2)],
                true,
                When::Always,
                "F_coarse (the released network: after the bottleneck)",
            ),
            only(
                Family::Proood,
                made(
                    VISIBLE,
                    DType::Bool,
                    FEATURE_GRID,
                    true,
                    When::Always,
                    "visible set V",
                ),
            ),
            only(
                Family::Released,
                made(
                    OCCUPANCY,
                    DType::F32,
                    FEATURE_GRID,
                    true,
                    When::Always,
                    "depth-branch occupancy logit",
                ),
            ),
            GUIDANCE_DEF,
            HITS_DEF,
            SEEN_DEF,
            GT_CARRIED,
        ],
    },
    EdgeDef {
        from: StageName::Refine,
        tensors: &[
            made(
                FEATURES,
                DType::F32,
                &[Channels, Feature(0), Feature(1), Feature(2)],
                true,
                When::Always,
                "F' (PGSI, PGTM)",
            ),
            made(
                TAIL_INDICES,
                DType::I64,
                &[FeatureVoxels],
                true,
                When::Always,
                "I_tail, flat feature-grid indices",
            ),
            carried(GUIDANCE_DEF, When::Always),
            carried(HITS_DEF, When::Hits),
            carried(SEEN_DEF, When::Seen),
            GT_CARRIED,
        ],
    },
    EdgeDef {
        from: StageName::Backbone,
        tensors: &[
            only(
                Family::Proood,
                made(
                    FEATURES,
                    DType::F32,
                    &[Channels, Feature(0), Feature(1), Feature(2)],
                    true,
                    When::Always,
                    "F_refined at the feature grid (the score stage runs the SSC head)",
                ),
            ),
            only(
                Family::Released,
                made(
                    HEAD_FEATURES,
                    DType::F32,
                    &[Fixed(64), Feature(0), Feature(1), Feature(2)],
                    true,
                    When::Always,
                    "SDB output (the score stage upsamples it and runs the header)",
                ),
            ),
            carried(HITS_DEF, When::Hits),
            carried(SEEN_DEF, When::Seen),
            GT_CARRIED,
        ],
    },
    EdgeDef {
        from: StageName::Score,
        tensors: &[
            made(
                PRED,
                DType::U8,
                &[LabelVoxels],
                false,
                When::Always,
                "predicted training ids",
            ),
            made(
                SCORES,
                DType::F32,
                &[LabelVoxels],
                false,
                When::Always,
                "the primary OOD score",
            ),
            made(
                SCORED_PRED,
                DType::U8,
                &[LabelVoxels],
                false,
                When::ScoredPred,
                "the classes the scores saw",
            ),
            TensorDef {
                presence: Presence::FramesWithGt,
                ..made(
                    ECE_BINS,
                    DType::U8,
                    &[Fixed(proood_metrics::EceFrame::BYTES as u64)],
                    false,
                    When::Always,
                    "the frame's ECE bins (from the softmax and gt)",
                )
            },
            GT_CARRIED,
        ],
    },
];

/// The shapes and settings of a run that the contract depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct Shapes {
    /// Largest camera image (width, height).
    pub image: (u32, u32),
    /// Label grid [X, Y, Z].
    pub label_grid: [i64; 3],
    /// Feature grid [x, y, z].
    pub feature_grid: [i64; 3],
    /// Feature channels C.
    pub channels: i64,
    /// The SSC head takes the label-grid depth hits.
    pub head_hits: bool,
    /// The depth-conflict rule is on.
    pub depth_conflict: bool,
    /// `[score] unseen = "floor"`.
    pub seen: bool,
    /// The run records an MCAP.
    pub mcap: bool,
    /// The depth comes as the released point files, not as depth maps.
    pub points: bool,
    /// The checkpoint's network.
    pub network: proood_model::NetworkKind,
}

impl Shapes {
    /// Whether a tensor of `def` is on its edge in this run.
    pub fn has(&self, def: &TensorDef) -> bool {
        let family = match def.family {
            Family::Any => true,
            Family::Proood => self.network == proood_model::NetworkKind::Proood,
            Family::Released => self.network == proood_model::NetworkKind::ReleasedSgn,
        };
        family && self.on(def.when)
    }

    /// Whether a tensor that is on under `when` is on in this run.
    pub fn on(&self, when: When) -> bool {
        match when {
            When::Always => true,
            When::Hits => self.head_hits || self.depth_conflict,
            When::Seen => self.seen,
            When::ScoredPred => self.depth_conflict && self.mcap,
            When::DepthMaps => !self.points,
            When::PointFiles => self.points,
        }
    }

    fn size(&self, d: Dim) -> u64 {
        let u = |v: i64| v.max(0) as u64;
        match d {
            Dim::Fixed(n) => n,
            Dim::Height => u64::from(self.image.1),
            Dim::Width => u64::from(self.image.0),
            Dim::Channels => u(self.channels),
            Dim::Feature(a) => u(self.feature_grid[a]),
            Dim::Label(a) => u(self.label_grid[a]),
            Dim::LabelVoxels => self.label_grid.iter().map(|&v| u(v)).product(),
            Dim::FeatureVoxels => self.feature_grid.iter().map(|&v| u(v)).product(),
            Dim::Pixels => u64::from(self.image.0) * u64::from(self.image.1),
        }
    }
}

/// One tensor of an edge in a resolved run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlannedTensor {
    /// Name.
    pub name: String,
    /// Element type name (`u8`, `f32`, ...).
    pub dtype: String,
    /// Largest shape.
    pub shape: Vec<u64>,
    /// Passed on unchanged from the producer's input.
    pub carried: bool,
    /// Only in frames with ground truth.
    pub frames_with_gt: bool,
}

/// One edge of a resolved run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgePlan {
    /// `"<from>-<to>"`.
    pub name: String,
    /// Producer.
    pub from: StageName,
    /// Consumer.
    pub to: StageName,
    /// Messages that may exist at once (the consumer's queue depth).
    pub depth: usize,
    /// Largest message on the edge, bytes (shared memory is preallocated for `depth` of them).
    pub max_message_len: usize,
    /// Its tensors in this run.
    pub tensors: Vec<PlannedTensor>,
}

impl EdgePlan {
    /// Whether tensor `name` is on this edge in this run.
    pub fn has(&self, name: &str) -> bool {
        self.tensors.iter().any(|t| t.name == name)
    }

    /// The runtime's view of the contract: what the producer's adapter carries and allows.
    pub fn contract(&self) -> proood_runtime::Contract {
        proood_runtime::Contract {
            edge: self.name.clone(),
            carried: self
                .tensors
                .iter()
                .filter(|t| t.carried)
                .map(|t| t.name.clone())
                .collect(),
            allowed: self.tensors.iter().map(|t| t.name.clone()).collect(),
        }
    }
}

/// The tensors of the edge out of `from` in a run of `shapes`, with their largest shapes.
pub fn tensors_of(from: StageName, shapes: &Shapes) -> Vec<(&'static TensorDef, Vec<u64>)> {
    EDGES
        .iter()
        .find(|e| e.from == from)
        .map(|e| {
            e.tensors
                .iter()
                .filter(|t| shapes.has(t))
                .map(|t| (t, t.dims.iter().map(|&d| shapes.size(d)).collect()))
                .collect()
        })
        .unwrap_or_default()
}

/// The largest message of the edge out of `from`: every tensor of the run present, lists as
/// long as they can be, every strided tensor with its companion. `None` for the metrics stage,
/// which sends nothing.
pub fn max_message_len(from: StageName, shapes: &Shapes) -> Option<usize> {
    EDGES.iter().find(|e| e.from == from)?;
    let mut specs = Vec::new();
    for (t, shape) in tensors_of(from, shapes) {
        specs.push(TensorSpec::new(t.name, t.dtype, &shape));
        if t.strided {
            specs.push(TensorSpec::new(
                &proood_runtime::tensors::strides_name(t.name),
                DType::I64,
                &[shape.len() as u64],
            ));
        }
    }
    MessageLayout::new(&specs).ok().map(|l| l.total_len())
}

/// Every edge of a run: its tensors and sizes; `depth(to)` is the consumer's queue depth.
pub fn plan_edges(shapes: &Shapes, depth: &dyn Fn(StageName) -> usize) -> Vec<EdgePlan> {
    EDGES
        .iter()
        .filter_map(|e| {
            let to = e.from.downstream()?;
            let tensors = tensors_of(e.from, shapes)
                .into_iter()
                .map(|(t, shape)| PlannedTensor {
                    name: t.name.to_owned(),
                    dtype: t.dtype.to_string(),
                    shape,
                    carried: t.origin == Origin::Carried,
                    frames_with_gt: t.presence == Presence::FramesWithGt,
                })
                .collect();
            Some(EdgePlan {
                name: crate::resolved::edge_name(e.from, to),
                from: e.from,
                to,
                depth: depth(to),
                max_message_len: max_message_len(e.from, shapes)?,
                tensors,
            })
        })
        .collect()
}

fn when_text(w: When) -> &'static str {
    match w {
        When::Always => "",
        When::Hits => " (the head takes the hits, or `depth_conflict` > 0)",
        When::Seen => " (`unseen = \"floor\"`)",
        When::ScoredPred => " (`depth_conflict` > 0 in a run recording an MCAP)",
        When::DepthMaps => " (every depth source but `points`)",
        When::PointFiles => " (`[stages.depth] source = \"points\"`)",
    }
}

fn dim_text(d: Dim) -> String {
    match d {
        Dim::Fixed(n) => n.to_string(),
        Dim::Height => "H".into(),
        Dim::Width => "W".into(),
        Dim::Channels => "C".into(),
        Dim::Feature(a) => ["x", "y", "z"][a].into(),
        Dim::Label(a) => ["X", "Y", "Z"][a].into(),
        Dim::LabelVoxels => "X*Y*Z".into(),
        Dim::FeatureVoxels => "n <= x*y*z".into(),
        Dim::Pixels => "N <= H*W".into(),
    }
}

/// The edge table of `stages/README.md` for a run of `shapes` (sizes in MB of its largest
/// message tensor by tensor): generated here, checked against the file by a test.
pub fn markdown_table(shapes: &Shapes) -> String {
    let mut s = String::from(
        "| edge | tensor | dtype | shape | size (tiny) | who | network | when |\n|---|---|---|---|---|---|---|---|\n",
    );
    for e in &EDGES {
        let Some(to) = e.from.downstream() else {
            continue;
        };
        for t in e.tensors {
            let shape: Vec<String> = t.dims.iter().map(|&d| dim_text(d)).collect();
            let bytes: u64 =
                t.dims.iter().map(|&d| shapes.size(d)).product::<u64>() * t.dtype.size() as u64;
            let who = match t.origin {
                Origin::Made => format!("made by {}", e.from),
                Origin::Carried => "carried".to_owned(),
            };
            let mut when = when_text(t.when)
                .trim()
                .trim_start_matches('(')
                .trim_end_matches(')')
                .to_owned();
            if t.presence == Presence::FramesWithGt {
                when = if when.is_empty() {
                    "frames with ground truth".into()
                } else {
                    format!("{when}, frames with ground truth")
                };
            }
            let network = match t.family {
                Family::Any => "all",
                Family::Proood => "proood",
                Family::Released => "released",
            };
            let size = if t.family == Family::Released {
                "-".to_owned()
            } else {
                format!("{:.1} MB", bytes as f64 / 1e6)
            };
            s.push_str(&format!(
                "| {}-{} | `{}` | {} | [{}] | {size} | {} | {network} | {} |\n",
                e.from,
                to,
                t.name,
                t.dtype,
                shape.join(", "),
                who,
                if when.is_empty() {
                    "always".into()
                } else {
                    when
                }
            ));
        }
    }
    s
}

/// The shapes of the shipped `tiny` model on a full-size SemanticKITTI frame with every
/// optional tensor on (the figures of the docs table).
pub fn tiny_full_size() -> Shapes {
    Shapes {
        image: (1226, 370),
        label_grid: [256, 256, 32],
        feature_grid: [128, 128, 16],
        channels: 16,
        head_hits: true,
        depth_conflict: true,
        seen: true,
        mcap: true,
        points: false,
        network: proood_model::NetworkKind::Proood,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Shapes {
        Shapes {
            head_hits: false,
            depth_conflict: false,
            seen: false,
            mcap: false,
            ..tiny_full_size()
        }
    }

    #[test]
    fn full_size_edges_have_the_documented_sizes() {
        // tiny at 256x256x32, 1226x370: hand-computed tensor bytes (64-byte alignment and
        // the 1920-byte header add at most a few KB).
        let s = base();
        let n = 256 * 256 * 32usize;
        let f = 128 * 128 * 16usize;
        let check = |stage, tensor_bytes: usize| {
            let len = max_message_len(stage, &s).unwrap();
            assert!(
                len >= tensor_bytes && len < tensor_bytes + 4096,
                "{stage}: {len} vs {tensor_bytes}"
            );
        };
        let image = 3 * 370 * 1226;
        check(StageName::Decode, image + 96 + 288 + n);
        check(StageName::Depth, image + 96 + 288 + 4 * 370 * 1226 + n);
        check(StageName::Lift, 16 * f * 4 + 32 + f + 24 + n);
        check(StageName::Refine, 16 * f * 4 + 32 + 8 * f + 8 + n);
        // backbone -> score: F_refined at the feature grid (and its strides companion), the
        // ground truth; the score stage runs the SSC head. score -> metrics: the classes, the
        // score, the ECE bins and the ground truth.
        check(StageName::Backbone, 16 * f * 4 + 32 + n);
        check(
            StageName::Score,
            n + 4 * n + proood_metrics::EceFrame::BYTES + n,
        );
        assert!(max_message_len(StageName::Backbone, &s).unwrap() <= 40_000_000);
        assert!(max_message_len(StageName::Score, &s).unwrap() <= 20_000_000);
        assert_eq!(max_message_len(StageName::Metrics, &s), None);
        // The label-grid hits: one byte per label voxel more from lift and refine (a head that
        // takes them), and on to the score stage only with the depth-conflict rule, which also
        // adds the scored classes to the score stage's edge in a run recording an MCAP.
        let more = |a: &Shapes, stage| {
            max_message_len(stage, a).unwrap() - max_message_len(stage, &s).unwrap()
        };
        let hits = Shapes {
            head_hits: true,
            ..base()
        };
        for stage in [StageName::Lift, StageName::Refine] {
            assert!(
                (n + 24..n + 24 + 256).contains(&more(&hits, stage)),
                "{stage}"
            );
        }
        // ... and on to the score stage, which runs the head.
        assert!((n + 24..n + 24 + 256).contains(&more(&hits, StageName::Backbone)));
        for stage in [StageName::Decode, StageName::Depth, StageName::Score] {
            assert_eq!(more(&hits, stage), 0, "{stage}");
        }
        let rule = Shapes {
            depth_conflict: true,
            ..base()
        };
        for stage in [StageName::Lift, StageName::Refine, StageName::Backbone] {
            assert!(
                (n + 24..n + 24 + 256).contains(&more(&rule, stage)),
                "{stage}"
            );
        }
        assert_eq!(
            more(&rule, StageName::Score),
            0,
            "no scored classes without a recording"
        );
        let recorded = Shapes {
            depth_conflict: true,
            mcap: true,
            ..base()
        };
        assert!((n..n + 256).contains(&more(&recorded, StageName::Score)));
        // The seen space: one bool per label voxel more from lift, refine and backbone.
        let seen = Shapes {
            seen: true,
            ..base()
        };
        for stage in [StageName::Lift, StageName::Refine, StageName::Backbone] {
            assert!(
                (n + 24..n + 24 + 256).contains(&more(&seen, stage)),
                "{stage}"
            );
        }
        assert_eq!(more(&seen, StageName::Score), 0);
    }

    #[test]
    fn carried_tensors_are_made_upstream_and_every_edge_carries_the_ground_truth() {
        for (i, e) in EDGES.iter().enumerate() {
            assert!(e.tensors.iter().any(|t| t.name == GT), "{}", e.from);
            for t in e.tensors.iter().filter(|t| t.origin == Origin::Carried) {
                let before = &EDGES[i - 1];
                assert!(
                    before
                        .tensors
                        .iter()
                        .any(|u| u.name == t.name && u.dtype == t.dtype),
                    "{} carries {} that {} does not send",
                    e.from,
                    t.name,
                    before.from
                );
            }
        }
        let plans = plan_edges(&tiny_full_size(), &|_| 2);
        assert_eq!(plans.len(), 6);
        let score = plans.iter().find(|e| e.from == StageName::Score).unwrap();
        assert_eq!(score.contract().carried, vec![GT]);
        let backbone = plans
            .iter()
            .find(|e| e.from == StageName::Backbone)
            .unwrap()
            .contract();
        assert_eq!(backbone.carried, vec![LABEL_HITS, SEEN, GT]);
        assert_eq!(backbone.allowed, vec![FEATURES, LABEL_HITS, SEEN, GT]);
        // The released network sends its own tensors between the model stages.
        let released = Shapes {
            network: proood_model::NetworkKind::ReleasedSgn,
            channels: 128,
            head_hits: false,
            ..tiny_full_size()
        };
        let plans = plan_edges(&released, &|_| 2);
        let names = |from: StageName| {
            plans
                .iter()
                .find(|e| e.from == from)
                .unwrap()
                .contract()
                .allowed
        };
        assert_eq!(
            names(StageName::Lift),
            vec![COARSE, OCCUPANCY, GUIDANCE, LABEL_HITS, SEEN, GT]
        );
        assert_eq!(
            names(StageName::Refine),
            vec![FEATURES, TAIL_INDICES, GUIDANCE, LABEL_HITS, SEEN, GT]
        );
        assert_eq!(
            names(StageName::Backbone),
            vec![HEAD_FEATURES, LABEL_HITS, SEEN, GT]
        );
        let refine = plans
            .iter()
            .find(|e| e.from == StageName::Refine)
            .unwrap()
            .contract();
        assert_eq!(refine.carried, vec![GUIDANCE, LABEL_HITS, SEEN, GT]);
        assert_eq!(
            names(StageName::Depth),
            vec![IMAGE, IMAGE_FROM_VELO, CALIB, DEPTH, GT]
        );
        // With the released point files the depth stage sends their points instead of a map.
        let points = Shapes {
            points: true,
            seen: false,
            ..released
        };
        let plans = plan_edges(&points, &|_| 2);
        let depth = plans.iter().find(|e| e.from == StageName::Depth).unwrap();
        assert_eq!(
            depth.contract().allowed,
            vec![IMAGE, IMAGE_FROM_VELO, CALIB, POINTS, GT]
        );
        let spec = depth.tensors.iter().find(|t| t.name == POINTS).unwrap();
        assert_eq!(spec.shape, vec![1226 * 370, 3]);
        assert!(depth.max_message_len >= 1226 * 370 * 3 * 4);
    }

    #[test]
    fn the_docs_hold_the_generated_table() {
        let table = markdown_table(&tiny_full_size());
        for (name, text) in [
            (
                "stages/README.md",
                include_str!("../../../stages/README.md"),
            ),
            ("ARCHITECTURE.md", include_str!("../../../ARCHITECTURE.md")),
        ] {
            assert!(
                text.contains(&table),
                "{name} must hold the edge table generated by proood_config::edges::markdown_table(&tiny_full_size()):\n{table}"
            );
        }
    }
}
