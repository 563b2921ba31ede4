//! The network end to end on small grids: shapes (tiny and sgn), analytic parameter counts vs
//! the var store, geometry of the depth proposal and FLoSP, training lowers the loss,
//! determinism, checkpoint round trip, strict loading errors, part-wise loading.

mod common;

use common::{add_named, max_abs_diff, rng_lock, small_tiny};
use proood_model::fixtures::{synthetic_frame, synthetic_labels};
use proood_model::{
    Checkpoint, FrameInputs, ImageFromVelo, ModelConfig, ModelError, ModuleSwitches, Part,
    ProoodModel, TrainBatch, save_checkpoint,
};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

const H: i64 = 32;
const W: i64 = 64;

fn frame(seed: i64) -> FrameInputs {
    synthetic_frame(H, W, seed, Device::Cpu)
}

fn batch(cfg: &ModelConfig, seed: i64) -> TrainBatch {
    TrainBatch {
        inputs: frame(seed),
        labels: synthetic_labels(cfg.label_grid, Device::Cpu),
    }
}

fn same(a: &Tensor, b: &Tensor) -> bool {
    a.size() == b.size()
        && a.to_kind(Kind::Double)
            .eq_tensor(&b.to_kind(Kind::Double))
            .all()
            .int64_value(&[])
            == 1
}

fn trained(cfg: &ModelConfig, steps: usize) -> ProoodModel {
    tch::manual_seed(7);
    let mut m = ProoodModel::new(cfg, Device::Cpu).unwrap();
    let mut opt = nn::AdamW::default().build(m.var_store(), 1e-3).unwrap();
    for s in 0..steps {
        let (_, l) = m.forward_train(&batch(cfg, s as i64)).unwrap();
        opt.backward_step(&l.total);
    }
    m
}

#[test]
fn forward_shapes_tiny_and_sgn() {
    let _rng = rng_lock();
    let mut sgn = ModelConfig::sgn_dense().with_grids([32, 32, 4], [16, 16, 2]);
    sgn.voxel_size = 0.8;
    sgn.grid_origin = [0.0, -12.8, -2.0];
    for cfg in [small_tiny(), sgn] {
        tch::manual_seed(0);
        let m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
        let out = m.forward(&frame(1)).unwrap();
        let c = cfg.feat_channels;
        assert_eq!(out.lift.coarse.size(), vec![c, 16, 16, 2], "{}", cfg.name);
        assert_eq!(out.lift.visible.size(), vec![16, 16, 2]);
        assert_eq!(out.lift.visible.kind(), Kind::Bool);
        assert!(
            out.lift.visible.any().int64_value(&[]) == 1,
            "{}: the road must be visible",
            cfg.name
        );
        assert_eq!(out.refine.features.size(), vec![c, 16, 16, 2]);
        assert_eq!(
            out.refine.occupancy_logits.as_ref().unwrap().size(),
            vec![16, 16, 2]
        );
        assert_eq!(out.backbone.features.size(), vec![c, 32, 32, 4]);
        assert_eq!(out.backbone.logits.size(), vec![20, 32, 32, 4]);
        assert_eq!(out.backbone.tail_logits.size()[1], 20);
        assert!(
            !out.refine.prototypes_used,
            "fresh prototypes are not mature"
        );
        assert!(out.backbone.logits.isfinite().all().int64_value(&[]) == 1);
    }
}

#[test]
fn analytic_counts_match_the_var_store() {
    let _rng = rng_lock();
    let cfgs = [
        ModelConfig::tiny(),
        ModelConfig::sgn_dense(),
        ModelConfig::tiny().with_modules(ModuleSwitches::BASELINE),
        small_tiny().with_modules(ModuleSwitches {
            pgsi: false,
            pgtm: true,
            pbcl: false,
        }),
        {
            let mut c = ModelConfig::tiny();
            c.backbone.head_depth_hits = !c.backbone.head_depth_hits;
            c
        },
    ];
    for cfg in cfgs {
        let m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
        let trainable: i64 = m
            .var_store()
            .trainable_variables()
            .iter()
            .map(|t| t.numel() as i64)
            .sum();
        let all: i64 = m
            .var_store()
            .variables()
            .values()
            .map(|t| t.numel() as i64)
            .sum();
        let s = cfg.summary([370, 1226]);
        assert_eq!(
            s.total_params() as i64,
            trainable,
            "{}: trainable parameters",
            cfg.name
        );
        assert_eq!(
            s.total_buffers() as i64,
            all - trainable,
            "{}: buffers",
            cfg.name
        );
        assert!(s.total_flops() > 0.0);
    }
    // Hand-worked: tiny's proposal is a 1x1x1 conv (16 + 1 -> 16 channels, no bias) + BN at
    // 128 x 128 x 16: 17 * 16 + 2 * 16 parameters, 2 * 17 * 16 * 262144 FLOPs.
    let tiny = ModelConfig::tiny().summary([370, 1226]);
    let prop = tiny
        .modules
        .iter()
        .find(|m| m.name == "lift.proposal")
        .unwrap();
    assert_eq!(prop.params, 17 * 16 + 32);
    assert_eq!(prop.flops(), 2.0 * 17.0 * 16.0 * 262144.0);
    // Stem of the encoder: 7x7/2 conv 3 -> 16 on 370 x 1226 gives 185 x 613 outputs.
    let enc = tiny
        .modules
        .iter()
        .find(|m| m.name == "lift.encoder")
        .unwrap();
    assert!(enc.macs > (49 * 3 * 16 * 185 * 613) as f64);
    assert_eq!(
        tiny.by_group().iter().map(|g| g.1).sum::<u64>(),
        tiny.total_params()
    );
    // sgn: ResNet-50 encoder (23.5 M) dominates; the paper reports 28.44 M for ProOOD+SGN.
    let p = ModelConfig::sgn_dense().summary([370, 1226]).total_params();
    assert!(
        (20_000_000..40_000_000).contains(&p),
        "sgn-dense has {p} parameters"
    );
}

/// A camera looking along velodyne x: f = 90, (cx, cy) = (32, 16), no offset.
fn simple_camera() -> ImageFromVelo {
    ImageFromVelo([
        [32.0, -90.0, 0.0, 0.0],
        [16.0, 0.0, -90.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
    ])
}

/// `small_tiny` on a grid of 0.2 m label voxels (0.4 m feature voxels) from (0, -3.2, -0.8)
/// in front of `simple_camera`.
fn camera_grid_tiny() -> ModelConfig {
    let mut cfg = small_tiny();
    cfg.voxel_size = 0.2;
    cfg.grid_origin = [0.0, -3.2, -0.8];
    cfg
}

#[test]
fn depth_proposal_and_flosp_geometry() {
    let _rng = rng_lock();
    let cfg = camera_grid_tiny();
    let vs = nn::VarStore::new(Device::Cpu);
    let lift = proood_model::Lift::new(&(vs.root() / "lift"), &cfg).unwrap();
    // Feature voxel (4, 8, 1) (0.4 m voxels) has centre (1.8, 0.2, -0.2): camera
    // (X, Y, Z) = (-0.2, 0.2, 1.8) -> pixel u = 90 * -0.2 / 1.8 + 32 = 22, v = 26, depth 1.8.
    let depth = Tensor::zeros([H, W], (Kind::Float, Device::Cpu));
    let _ = depth.get(26).get(22).fill_(1.8);
    let _ = depth.get(5).get(5).fill_(50.0); // x = 50 m: outside the 6.4 m grid, dropped
    let _ = depth.get(6).get(6).fill_(f64::NAN); // unknown depth, skipped
    let inputs = FrameInputs {
        image: Tensor::rand([3, H, W], (Kind::Float, Device::Cpu)),
        depth,
        image_from_velo: simple_camera(),
    };
    let v = lift.visible_set(&inputs).unwrap();
    assert_eq!(v.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]), 1);
    assert_eq!(v.get(4).get(8).get(1).int64_value(&[]), 1);
    // FLoSP projects the same centre to (22, 26), inside the image.
    let (uv, inside) = lift.voxel_pixels(&simple_camera(), [H, W]);
    let flat = 4 * 32 + 8 * 2 + 1;
    let p = Vec::<f32>::try_from(uv.get(flat)).unwrap();
    assert!(
        (p[0] - 22.0).abs() < 1e-4 && (p[1] - 26.0).abs() < 1e-4,
        "{p:?}"
    );
    assert_eq!(inside.get(flat).int64_value(&[]), 1);
    // Voxel (0, 0, 0): centre (0.2, -3.0, -0.6): u = 90 * 3.0 / 0.2 + 32 = 1382 > W: outside.
    assert_eq!(inside.get(0).int64_value(&[]), 0);
}

#[test]
fn visible_image_features_reach_only_the_voxels_hit_by_depth() {
    let _rng = rng_lock();
    let mut cfg = camera_grid_tiny();
    cfg.lift.proposal_kernel = 1;
    let depth = Tensor::zeros([H, W], (Kind::Float, Device::Cpu));
    let _ = depth.get(26).get(22).fill_(1.8); // hits feature voxel (4, 8, 1) only
    let frame_with = |seed: i64| {
        tch::manual_seed(seed);
        FrameInputs {
            image: Tensor::rand([3, H, W], (Kind::Float, Device::Cpu)),
            depth: depth.copy(),
            image_from_velo: simple_camera(),
        }
    };
    let (a, b) = (frame_with(1), frame_with(2));
    for (features, other_voxels_move) in [
        (proood_model::ImageFeatures::All, true),
        (proood_model::ImageFeatures::Visible, false),
    ] {
        cfg.lift.image_features = features;
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let lift = proood_model::Lift::new(&(vs.root() / "lift"), &cfg).unwrap();
        let (ca, cb) = (
            lift.forward(&a).unwrap().coarse,
            lift.forward(&b).unwrap().coarse,
        );
        let moved = (&ca - &cb)
            .abs()
            .sum_dim_intlist(0, false, Kind::Float)
            .gt(1e-6);
        // The hit voxel sees the image either way.
        assert_eq!(
            moved.get(4).get(8).get(1).int64_value(&[]),
            1,
            "{features:?}"
        );
        // Voxel (5, 8, 1), centre (2.2, 0.2, -0.2), lies behind the hit on nearly the same
        // ray: it projects to (23.8, 24.2), inside the image, and is not in V.
        let (_, inside) = lift.voxel_pixels(&simple_camera(), [H, W]);
        assert_eq!(inside.get(5 * 32 + 8 * 2 + 1).int64_value(&[]), 1);
        let behind = moved.get(5).get(8).get(1).int64_value(&[]) == 1;
        assert_eq!(
            behind, other_voxels_move,
            "{features:?}: the voxel behind the hit"
        );
        let others = moved.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]) - 1;
        assert_eq!(
            others > 0,
            other_voxels_move,
            "{features:?}: {others} voxels outside V follow the image"
        );
    }
}

/// The backbone's label-grid inputs with the depth hits only.
fn hits_only(hits: &Tensor) -> Option<&Tensor> {
    Some(hits)
}

/// A random image and a depth map with one point: pixel (u, v) = (22, 26) at 1.7 m
/// back-projects to velodyne (1.7, 0.189, -0.189), label voxel (8, 16, 3) of the 0.2 m grid
/// from (0, -3.2, -0.8), feature voxel (4, 8, 1).
fn one_point_inputs() -> FrameInputs {
    let depth = Tensor::zeros([H, W], (Kind::Float, Device::Cpu));
    let _ = depth.get(26).get(22).fill_(1.7);
    FrameInputs {
        image: Tensor::rand([3, H, W], (Kind::Float, Device::Cpu)),
        depth,
        image_from_velo: simple_camera(),
    }
}

#[test]
fn the_head_adds_its_depth_hit_weight_exactly_at_the_label_voxels_hit() {
    let _rng = rng_lock();
    let mut cfg = camera_grid_tiny();
    cfg.backbone.head_depth_hits = true;
    let inputs = one_point_inputs();
    tch::manual_seed(3);
    let m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
    let k = cfg.num_classes;
    let w = m
        .var_store()
        .variables()
        .remove("backbone.ssc_head.depth_hit.weight")
        .expect("the head's hit weight is a checkpoint variable");
    assert_eq!(w.size(), [k]);
    assert_eq!(
        w.abs().sum(Kind::Float).double_value(&[]),
        0.0,
        "initialised to zero"
    );
    tch::no_grad(|| {
        w.shallow_clone()
            .copy_(&(Tensor::arange(k, (Kind::Float, Device::Cpu)) + 1.0));
    });
    let out = m.forward(&inputs).unwrap();
    let hits = out
        .lift
        .label_hits
        .as_ref()
        .expect("label-grid hits with head_depth_hits");
    assert_eq!(hits.size(), cfg.label_grid);
    assert_eq!(
        hits.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]),
        1
    );
    assert_eq!(hits.get(8).get(16).get(3).int64_value(&[]), 1);
    assert_eq!(out.lift.visible.get(4).get(8).get(1).int64_value(&[]), 1);
    // The same pass with no hit: the logits differ by w_hit at the hit voxel, nowhere else,
    // and the features for scoring do not change.
    let none = Tensor::zeros_like(hits);
    let bare = m.backbone().forward(&out.refine, hits_only(&none)).unwrap();
    let diff = &out.backbone.logits - &bare.logits;
    let at = diff.select(1, 8).select(1, 16).select(1, 3);
    assert!(max_abs_diff(&at, &(Tensor::arange(k, (Kind::Float, Device::Cpu)) + 1.0)) < 1e-5);
    let _ = diff.select(1, 8).select(1, 16).select(1, 3).zero_();
    assert_eq!(diff.abs().max().double_value(&[]), 0.0);
    assert!(same(&out.backbone.features, &bare.features));
    // A head that takes hits refuses to run without them, by name.
    let err = m
        .backbone()
        .forward(&out.refine, None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("label_hits") && err.contains("head_depth_hits"),
        "{err}"
    );
    let err = m
        .backbone()
        .forward(
            &out.refine,
            hits_only(&Tensor::zeros([2, 2, 2], (Kind::Bool, Device::Cpu))),
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("label_hits"), "{err}");
    // Without the switch there are no label-grid hits and no hit weight.
    let plain = ProoodModel::new(&camera_grid_tiny(), Device::Cpu).unwrap();
    assert!(plain.forward(&inputs).unwrap().lift.label_hits.is_none());
    assert!(
        !plain
            .var_store()
            .variables()
            .contains_key("backbone.ssc_head.depth_hit.weight")
    );
}

#[test]
fn configs_written_before_the_depth_hit_switch_read_it_as_off() {
    let mut cfg = small_tiny();
    cfg.backbone.head_depth_hits = true;
    let json = cfg.to_json();
    assert_eq!(ModelConfig::from_json(&json).unwrap(), cfg);
    let old = json.replace(",\"head_depth_hits\":true", "");
    assert_ne!(old, json);
    assert!(
        !ModelConfig::from_json(&old)
            .unwrap()
            .backbone
            .head_depth_hits
    );
}

#[test]
fn bad_inputs_give_named_errors() {
    let _rng = rng_lock();
    let cfg = small_tiny();
    let m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
    let mut f = frame(0);
    f.depth = Tensor::zeros([H, W + 1], (Kind::Float, Device::Cpu));
    let e = m.forward(&f).unwrap_err().to_string();
    assert!(e.contains("depth") && e.contains("[32, 64]"), "{e}");
    let mut f = frame(0);
    f.image = Tensor::zeros([4, H, W], (Kind::Float, Device::Cpu));
    assert!(m.forward(&f).unwrap_err().to_string().contains("[3, H, W]"));
    let mut f = frame(0);
    f.image_from_velo = ImageFromVelo([[0.0; 4]; 3]);
    assert!(m.forward(&f).unwrap_err().to_string().contains("singular"));
    let b = TrainBatch {
        inputs: frame(0),
        labels: Tensor::zeros([32, 32, 5], (Kind::Int64, Device::Cpu)),
    };
    let mut m = m;
    assert!(
        m.forward_train(&b)
            .unwrap_err()
            .to_string()
            .contains("labels")
    );
}

#[test]
fn training_steps_lower_the_loss_and_use_every_module() {
    let _rng = rng_lock();
    let cfg = small_tiny();
    tch::manual_seed(3);
    let mut m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
    m.set_class_weights(proood_model::ClassWeights::from_frequencies(&[5e9; 20]).unwrap())
        .unwrap();
    let mut opt = nn::AdamW::default().build(m.var_store(), 5e-3).unwrap();
    let b = batch(&cfg, 1);
    let mut history = Vec::new();
    let mut used = false;
    let mut selected = 0;
    for _ in 0..12 {
        let (out, l) = m.forward_train(&b).unwrap();
        used |= out.refine.prototypes_used;
        selected = selected.max(out.refine.tail_indices.size()[0]);
        history.push(l.values());
        opt.backward_step(&l.total);
    }
    assert!(used, "prototypes must mature and be used (warm-up 1)");
    assert!(selected > 0, "PGTM must select tail voxels");
    assert!(
        history.iter().skip(2).any(|v| v.proto > 0.0),
        "PBCL must be active after maturity"
    );
    assert!(history.iter().all(|v| v.aux > 0.0 && v.total.is_finite()));
    let (first, last) = (history[0], history[history.len() - 1]);
    assert!(
        last.ssc < 0.8 * first.ssc,
        "ssc {} -> {}",
        first.ssc,
        last.ssc
    );
    assert!(
        last.total < history[2].total,
        "total {} -> {}",
        history[2].total,
        last.total
    );
    assert_eq!(m.prototypes().step(), 12);
}

#[test]
fn sgn_training_step_runs() {
    let _rng = rng_lock();
    let mut cfg = ModelConfig::sgn_dense().with_grids([32, 32, 4], [16, 16, 2]);
    cfg.voxel_size = 0.8;
    cfg.grid_origin = [0.0, -12.8, -2.0];
    tch::manual_seed(1);
    let mut m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
    let mut opt = nn::AdamW::default().build(m.var_store(), 2e-4).unwrap();
    let (_, l) = m.forward_train(&batch(&cfg, 0)).unwrap();
    let v = l.values();
    assert!(v.total.is_finite() && v.ssc > 0.0 && v.aux > 0.0, "{v:?}");
    opt.backward_step_clip_norm(&l.total, 35.0);
    assert_eq!(m.prototypes().step(), 1);
}

#[test]
fn deterministic_on_cpu() {
    let _rng = rng_lock();
    let cfg = small_tiny();
    let a = trained(&cfg, 2);
    let b = trained(&cfg, 2);
    let (oa, ob) = (a.forward(&frame(5)).unwrap(), b.forward(&frame(5)).unwrap());
    assert!(same(&oa.backbone.logits, &ob.backbone.logits));
    assert!(same(&a.prototypes().global(), &b.prototypes().global()));
}

#[test]
fn checkpoint_round_trip_and_part_wise_loading() {
    let _rng = rng_lock();
    let cfg = small_tiny();
    let m = trained(&cfg, 3);
    assert!(m.prototypes().is_mature());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    m.save(&path).unwrap();
    let inputs = frame(9);
    let want = m.forward(&inputs).unwrap();
    assert!(want.refine.prototypes_used);

    // Whole model.
    let back = ProoodModel::load(&path, Device::Cpu).unwrap();
    assert_eq!(back.config(), &cfg);
    assert_eq!(back.prototypes().step(), 3);
    let got = back.forward(&inputs).unwrap();
    assert!(same(&want.backbone.logits, &got.backbone.logits));
    assert!(same(&want.backbone.features, &got.backbone.features));
    assert!(same(&want.refine.tail_indices, &got.refine.tail_indices));

    // The three parts on their own var stores, as separate processes would run them.
    let ckpt = Checkpoint::read(&path).unwrap();
    let lift = ckpt.load_lift(Device::Cpu).unwrap();
    let refine = ckpt.load_refine(Device::Cpu).unwrap();
    let backbone = ckpt.load_backbone(Device::Cpu).unwrap();
    assert!(
        backbone
            .vs
            .variables()
            .keys()
            .all(|k| k.starts_with("backbone."))
    );
    let l = lift.forward(&inputs).unwrap();
    assert!(same(&l.coarse, &want.lift.coarse) && same(&l.visible, &want.lift.visible));
    let r = refine.forward(&l).unwrap();
    assert!(same(&r.features, &want.refine.features));
    let bo = backbone.forward(&r, l.label_hits.as_ref()).unwrap();
    assert!(same(&bo.logits, &want.backbone.logits));
    assert!(same(&bo.tail_logits, &want.backbone.tail_logits));
    // Backbone alone on the full model's refine output.
    let bo2 = backbone
        .forward(&want.refine, want.lift.label_hits.as_ref())
        .unwrap();
    assert!(same(&bo2.features, &want.backbone.features));
    // Prototypes alone (scoring stage).
    let protos = ckpt.load_prototypes(Device::Cpu).unwrap();
    assert!(same(&protos.for_scoring(), &m.prototypes().for_scoring()));

    // load_parts into a fresh model: only the backbone changes.
    tch::manual_seed(99);
    let mut fresh = ProoodModel::new(&cfg, Device::Cpu).unwrap();
    let lift_before = fresh.var_store().variables()["lift.proposal.conv.weight"].copy();
    fresh.load_parts(&path, &[Part::Backbone]).unwrap();
    let vars = fresh.var_store().variables();
    assert!(same(
        &vars["backbone.ssc_head.fc.weight"],
        &m.var_store().variables()["backbone.ssc_head.fc.weight"]
    ));
    assert!(same(&vars["lift.proposal.conv.weight"], &lift_before));
}

#[test]
fn strict_loading_errors() {
    let _rng = rng_lock();
    let cfg = small_tiny();
    let dir = tempfile::tempdir().unwrap();
    let m = ProoodModel::new(&cfg, Device::Cpu).unwrap();
    let path = dir.path().join("m.safetensors");
    m.save(&path).unwrap();

    // Another config: the differing fields are named.
    let mut other = cfg.clone();
    other.refine.eta = 0.5;
    other.feat_channels = 24;
    other.backbone.levels[0].channels = 24;
    let mut m2 = ProoodModel::new(&other, Device::Cpu).unwrap();
    match m2.load_parts(&path, &Part::ALL) {
        Err(ModelError::ConfigMismatch { differences, .. }) => {
            let text = differences.join("; ");
            assert!(
                text.contains("feat_channels: checkpoint 16, model 24"),
                "{text}"
            );
            assert!(
                text.contains("refine.eta: checkpoint -1.0, model 0.5"),
                "{text}"
            );
        }
        other => panic!("expected ConfigMismatch, got {other:?}"),
    }

    // Rewrites the lift variables with one change, saved under the same config.
    let lift_file = |edit: &dyn Fn(&nn::VarStore, &str, &Tensor) -> bool, extra: Option<&str>| {
        let src = nn::VarStore::new(Device::Cpu);
        let _lift = proood_model::Lift::new(&(src.root() / "lift"), &cfg).unwrap();
        let dst = nn::VarStore::new(Device::Cpu);
        for (name, t) in src.variables() {
            if !edit(&dst, &name, &t) {
                add_named(&dst, &name, t.copy());
            }
        }
        if let Some(x) = extra {
            add_named(&dst, x, Tensor::zeros([2], (Kind::Float, Device::Cpu)));
        }
        let p = dir.path().join("lift.safetensors");
        save_checkpoint(&p, &dst, &cfg).unwrap();
        p
    };
    let load_lift = |p: &std::path::Path| {
        Checkpoint::read(p)
            .unwrap()
            .load_lift(Device::Cpu)
            .map(|_| ())
    };

    // Missing tensor.
    let p = lift_file(&|_, name, _| name == "lift.proposal.bn.running_var", None);
    match load_lift(&p) {
        Err(ModelError::CheckpointTensors {
            missing,
            unexpected,
            ..
        }) => {
            assert_eq!(missing, vec!["lift.proposal.bn.running_var".to_string()]);
            assert!(unexpected.is_empty());
        }
        other => panic!("expected CheckpointTensors, got {other:?}"),
    }
    // Unexpected tensor.
    let p = lift_file(&|_, _, _| false, Some("lift.extra"));
    let e = load_lift(&p).unwrap_err().to_string();
    assert!(
        e.contains("unexpected in the checkpoint: [lift.extra]"),
        "{e}"
    );
    // Shape mismatch.
    let p = lift_file(
        &|vs, name, _| {
            if name == "lift.proposal.conv.weight" {
                add_named(
                    vs,
                    name,
                    Tensor::zeros([16, 17, 2, 2, 2], (Kind::Float, Device::Cpu)),
                );
                true
            } else {
                false
            }
        },
        None,
    );
    let e = load_lift(&p).unwrap_err().to_string();
    assert!(
        e.contains("lift.proposal.conv.weight")
            && e.contains("[16, 17, 1, 1, 1]")
            && e.contains("[16, 17, 2, 2, 2]"),
        "{e}"
    );
    // The lift-only file cannot fill the whole model.
    let e = ProoodModel::load(&p, Device::Cpu).unwrap_err().to_string();
    assert!(
        e.contains("missing in the checkpoint") && e.contains("backbone."),
        "{e}"
    );
    // Not a checkpoint at all.
    std::fs::write(dir.path().join("junk"), b"nope").unwrap();
    assert!(
        Checkpoint::read(dir.path().join("junk"))
            .unwrap_err()
            .to_string()
            .contains("junk")
    );
}
