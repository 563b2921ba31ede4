//! EMA prototypes (Eq. 1) and the maturity gate, against hand-worked values.

use proood_model::{ModelConfig, Prototypes};
use tch::{Device, Kind, Tensor, nn};

/// K = 4 (3 non-empty classes), C = 2, n_min = 3, t_warm = 2.
fn config() -> ModelConfig {
    let mut c = ModelConfig::tiny().with_grids([2, 2, 2], [2, 2, 2]);
    c.num_classes = 4;
    c.tail_classes = vec![3];
    c.feat_channels = 2;
    c.backbone.levels = vec![proood_model::config::LevelConfig {
        channels: 2,
        blocks: 1,
    }];
    c.prototypes.ema_start_step = 0;
    c.prototypes.warmup_steps = 2;
    c.prototypes.min_voxels = 3;
    c
}

/// Features [2, 1, 1, 6] from six (a, b) columns, labels [1, 1, 6].
fn batch(cols: [(f32, f32); 6], labels: [i64; 6]) -> (Tensor, Tensor) {
    let a: Vec<f32> = cols.iter().map(|c| c.0).collect();
    let b: Vec<f32> = cols.iter().map(|c| c.1).collect();
    let f = Tensor::stack(&[Tensor::from_slice(&a), Tensor::from_slice(&b)], 0).view([2, 1, 1, 6]);
    (f, Tensor::from_slice(&labels).view([1, 1, 6]))
}

fn vec2(t: &Tensor) -> Vec<Vec<f64>> {
    (0..t.size()[0])
        .map(|i| Vec::<f64>::try_from(t.get(i).to_kind(Kind::Double)).unwrap())
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-5 * b.abs().max(1.0)
}

#[test]
fn ema_quality_and_gate_hand_worked() {
    let cfg = config();
    let vs = nn::VarStore::new(Device::Cpu);
    let mut p = Prototypes::new(&(vs.root() / "prototypes"), &cfg).unwrap();
    assert!(!p.is_mature());

    // Batch 1: class 1 at voxels 0, 1, 5 -> mean (2, 1), variance mean((1,1,0)) = 2/3, measured
    // (3 >= n_min); class 2 at voxel 2 -> mean (0, 4), 1 voxel: not measured; 0 and 255 skipped.
    let (f, l) = batch(
        [(1., 0.), (3., 2.), (0., 4.), (9., 9.), (9., 9.), (2., 1.)],
        [1, 1, 2, 0, 255, 1],
    );
    let r = p.update(&f, &l).unwrap();
    assert!(r.applied);
    assert_eq!(r.counts, vec![3, 1, 0]);
    assert_eq!(
        vec2(&p.global()),
        vec![vec![2.0, 1.0], vec![0.0, 4.0], vec![0.0, 0.0]]
    );
    assert_eq!(
        Vec::<f32>::try_from(p.initialised()).unwrap(),
        vec![1.0, 1.0, 0.0]
    );
    let q1 = 1.0 / (2.0 / 3.0 + 1e-5);
    let q = Vec::<f64>::try_from(p.quality().to_kind(Kind::Double)).unwrap();
    assert!(close(q[0], q1) && q[1] == 0.0 && q[2] == 0.0, "{q:?}");
    assert_eq!(p.step(), 1);
    assert!(!p.is_mature(), "step 1 < t_warm 2");
    // Scoring takes every initialised prototype, mature or not (as released).
    assert_eq!(
        vec2(&p.for_scoring()),
        vec![vec![2.0, 1.0], vec![0.0, 4.0], vec![0.0, 0.0]]
    );

    // Batch 2: class 1 (4, 1) x3 -> p = (2, 1) + 0.05 ((4, 1) - (2, 1)) = (2.1, 1), q =
    // 0.9 q1 + 0.1 / (0 + 1e-5); class 3 first seen: mean (1, 2), variance 1/3; class 2 absent.
    let (f, l) = batch(
        [(4., 1.), (4., 1.), (4., 1.), (1., 1.), (1., 3.), (1., 2.)],
        [1, 1, 1, 3, 3, 3],
    );
    p.update(&f, &l).unwrap();
    let g = vec2(&p.global());
    assert!(close(g[0][0], 2.1) && close(g[0][1], 1.0), "{g:?}");
    assert_eq!(g[1], vec![0.0, 4.0]);
    assert_eq!(g[2], vec![1.0, 2.0]);
    let q = Vec::<f64>::try_from(p.quality().to_kind(Kind::Double)).unwrap();
    assert!(close(q[0], 0.9 * q1 + 0.1 / 1e-5), "{q:?}");
    assert!(
        q[1] == 0.0 && close(q[2], 1.0 / (1.0 / 3.0 + 1e-5)),
        "{q:?}"
    );
    // Gate: step 2 >= 2, 3/3 initialised >= 0.7, mean quality >= 0.3 -> mature; class 2 has
    // quality 0 < 0.3 -> not usable by the refinement, but scoring keeps its row.
    assert!(p.is_mature());
    let v = p.view();
    assert_eq!(
        Vec::<bool>::try_from(&v.usable).unwrap(),
        vec![true, false, true]
    );
    let s = vec2(&p.for_scoring());
    assert!(
        close(s[0][0], 2.1) && s[1] == vec![0.0, 4.0] && s[2] == vec![1.0, 2.0],
        "{s:?}"
    );
}

#[test]
fn ratio_gate_and_ema_start() {
    let mut cfg = config();
    cfg.prototypes.ema_start_step = 1;
    cfg.prototypes.warmup_steps = 0;
    cfg.prototypes.min_voxels = 1;
    let vs = nn::VarStore::new(Device::Cpu);
    let mut p = Prototypes::new(&(vs.root() / "prototypes"), &cfg).unwrap();
    let (f, l) = batch(
        [(1., 0.), (1., 0.), (0., 1.), (0., 1.), (5., 5.), (5., 5.)],
        [1, 1, 2, 2, 0, 0],
    );
    // Step 0 < ema_start 1: counted, not applied.
    let r = p.update(&f, &l).unwrap();
    assert!(!r.applied);
    assert_eq!(p.global().abs().sum(Kind::Float).double_value(&[]), 0.0);
    // Step 1: applied; 2 of 3 classes initialised = 0.667 < 0.7 -> not mature.
    assert!(p.update(&f, &l).unwrap().applied);
    let (ratio, _) = p.statistics();
    assert!(close(ratio, 2.0 / 3.0));
    assert!(!p.is_mature());
    // Class 3 appears -> 3/3 -> mature.
    let (f, l) = batch(
        [(1., 0.), (1., 0.), (0., 1.), (0., 1.), (5., 5.), (5., 5.)],
        [1, 1, 2, 2, 3, 3],
    );
    p.update(&f, &l).unwrap();
    assert!(p.is_mature());
    assert_eq!(p.step(), 3);
}

#[test]
fn update_rejects_bad_shapes() {
    let cfg = config();
    let vs = nn::VarStore::new(Device::Cpu);
    let mut p = Prototypes::new(&(vs.root() / "prototypes"), &cfg).unwrap();
    let e = p.update(
        &Tensor::zeros([3, 1, 1, 6], (Kind::Float, Device::Cpu)),
        &Tensor::zeros([1, 1, 6], (Kind::Int64, Device::Cpu)),
    );
    assert!(e.unwrap_err().to_string().contains("[2, X, Y, Z]"));
    let e = p.update(
        &Tensor::zeros([2, 1, 1, 6], (Kind::Float, Device::Cpu)),
        &Tensor::zeros([1, 2, 6], (Kind::Int64, Device::Cpu)),
    );
    assert!(e.unwrap_err().to_string().contains("labels"));
}
