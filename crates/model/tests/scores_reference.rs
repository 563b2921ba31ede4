//! EchoOOD and the baselines against the independent numpy implementation
//! `scripts/reference/score_ref.py` (float64; the released EchoOOD's class map and confidence
//! on a float32 softmax, as released), to 1e-6, on cases with ties (in the logits and, within
//! float32 rounding, in the softmax), empty and single-voxel classes, zero prototypes, zero
//! vectors, features of norms below 1e-4 and an all-empty grid.

mod common;

use common::{max_abs_diff, read_npy, run_reference, write_npy};
use proood_model::score::{self, CueNorm, EchoComponents, LogitCue, ScoreMethod, ScoreOptions};
use tch::{Device, Kind, Tensor};

const TOL: f64 = 1e-6;

/// Logits [K, X, Y, Z] whose arg-max follows `targets` (per voxel, C order) with margins that
/// alternate between confident and ambiguous.
fn logits_for(targets: &[i64], k: i64, grid: [i64; 3], seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let n = targets.len() as i64;
    let noise = Tensor::randn([n, k], (Kind::Float, Device::Cpu));
    let bonus: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { 0.3 } else { 4.0 }).collect();
    let bonus = Tensor::from_slice(&bonus);
    let t = Tensor::from_slice(targets);
    let l = noise.scatter_add(1, &t.unsqueeze(1), &bonus.unsqueeze(1));
    l.tr().contiguous().view([k, grid[0], grid[1], grid[2]])
}

struct Case {
    name: &'static str,
    logits: Tensor,
    features: Tensor,
    prototypes: Tensor,
}

fn cases() -> Vec<Case> {
    let k = 20;
    let grid = [6, 5, 4];
    let n = 120usize;
    let c = 7;
    let mut out = Vec::new();

    // 1. Mixed classes: class 7 predicted at exactly one voxel, classes 4, 10.. never predicted,
    //    exact ties, a zero feature vector, a zero logit vector, some zero prototypes.
    let pool = [0i64, 1, 2, 3, 9, 11, 13, 15];
    let mut targets: Vec<i64> = (0..n).map(|i| pool[(i * 7 + i / 5) % pool.len()]).collect();
    targets[17] = 7;
    let mut logits = logits_for(&targets, k, grid, 3);
    {
        let flat = logits.view([k, -1]);
        // Tie between classes 2 and 9 at voxel 5 (arg-max -> 2), tie 0 vs 13 at voxel 8 (-> 0).
        let _ = flat.get(2).get(5).fill_(6.0);
        let _ = flat.get(9).get(5).fill_(6.0);
        let _ = flat.get(0).get(8).fill_(7.0);
        let _ = flat.get(13).get(8).fill_(7.0);
        // All-zero logits at voxel 30 (arg-max 0: empty).
        let _ = flat.narrow(1, 30, 1).fill_(0.0);
        // Equal logits at voxel 31 except class 11 (margin case).
        let _ = flat.narrow(1, 31, 1).fill_(1.0);
        let _ = flat.get(11).get(31).fill_(1.5);
        logits = flat.view([k, grid[0], grid[1], grid[2]]);
    }
    tch::manual_seed(11);
    let features = Tensor::randn([c, grid[0], grid[1], grid[2]], (Kind::Float, Device::Cpu)) + 0.5;
    {
        let flat = features.view([c, -1]);
        let _ = flat.narrow(1, 40, 1).fill_(0.0);
    }
    let prototypes = Tensor::randn([k - 1, c], (Kind::Float, Device::Cpu));
    for zero_row in [0i64, 8, 12, 18] {
        let _ = prototypes.get(zero_row).fill_(0.0); // classes 1, 9, 13, 19
    }
    out.push(Case {
        name: "mixed",
        logits: logits.shallow_clone(),
        features: features.shallow_clone(),
        prototypes,
    });

    // 2. All prototypes zero, same logits/features.
    out.push(Case {
        name: "zero_prototypes",
        logits: logits.shallow_clone(),
        features: features.shallow_clone(),
        prototypes: Tensor::zeros([k - 1, c], (Kind::Float, Device::Cpu)),
    });

    // 3. All-empty grid.
    let all_empty: Vec<i64> = vec![0; n];
    out.push(Case {
        name: "all_empty",
        logits: logits_for(&all_empty, k, grid, 5)
            + Tensor::zeros([k, 1, 1, 1], (Kind::Float, Device::Cpu)).index_fill(
                0,
                &Tensor::from_slice(&[0i64]),
                10.0,
            ),
        features: features.shallow_clone(),
        prototypes: Tensor::randn([k - 1, c], (Kind::Float, Device::Cpu)),
    });

    // 4. Two classes only, every voxel of class 5 ambiguous (empty Omega_5 for ClassMean), a class
    //    whose voxels share identical features (max == min -> 0).
    let targets: Vec<i64> = (0..n).map(|i| if i % 2 == 0 { 5 } else { 16 }).collect();
    let logits4 = logits_for(&targets, k, grid, 9);
    {
        let flat = logits4.view([k, -1]);
        for i in (0..n as i64).step_by(2) {
            let _ = flat.narrow(1, i, 1).fill_(0.0);
            let _ = flat.get(5).get(i).fill_(0.05);
        }
    }
    let f4 = Tensor::randn([c, grid[0], grid[1], grid[2]], (Kind::Float, Device::Cpu));
    {
        let flat = f4.view([c, -1]);
        let same = Tensor::from_slice(&[1.0f32, -2.0, 0.5, 0.0, 3.0, 1.0, -1.0]).view([c, 1]);
        for i in (1..n as i64).step_by(2) {
            flat.narrow(1, i, 1).copy_(&same);
        }
    }
    out.push(Case {
        name: "ambiguous_and_flat",
        logits: logits4,
        features: f4,
        prototypes: Tensor::randn([k - 1, c], (Kind::Float, Device::Cpu)),
    });

    // 5. Softmax ties and small norms. At voxels 50..53 classes 4 and 11 sit at 1e-3 and one
    //    float32 step above, the rest at -5: argmax(logits) = 11, while their softmax
    //    probabilities round to one value and argmax(softmax) = 4 (the released prototype
    //    cues' class map). Every voxel predicted 3 has its features at 1e-5: norms below 1e-4,
    //    so the cosines of its class differ between torch's per-norm floor and a floor on the
    //    product of the norms.
    let logits5 = logits.copy();
    {
        let flat = logits5.view([k, -1]);
        for v in 50..53 {
            let _ = flat.narrow(1, v, 1).fill_(-5.0);
            let _ = flat.get(4).get(v).fill_(1e-3);
            let _ = flat
                .get(11)
                .get(v)
                .fill_(f32::from_bits(1e-3f32.to_bits() + 1) as f64);
        }
    }
    let pred3 = logits5.argmax(0, false).eq(3).unsqueeze(0);
    let f5 = &features
        * Tensor::ones_like(&pred3)
            .to_kind(Kind::Float)
            .masked_fill(&pred3, 1e-5);
    out.push(Case {
        name: "softmax_ties_and_small_norms",
        logits: logits5,
        features: f5,
        prototypes: Tensor::randn([k - 1, c], (Kind::Float, Device::Cpu)),
    });
    out
}

#[test]
fn the_ties_and_small_norms_case_exercises_both_rules() {
    let case = {
        let _rng = common::rng_lock();
        cases()
            .into_iter()
            .find(|c| c.name == "softmax_ties_and_small_norms")
            .unwrap()
    };
    let l = case.logits.view([20, -1]);
    let at = |t: &Tensor| Vec::<i64>::try_from(&t.narrow(0, 50, 3)).unwrap();
    assert_eq!(at(&l.argmax(0, false)), [11, 11, 11]);
    assert_eq!(at(&l.softmax(0, Kind::Float).argmax(0, false)), [4, 4, 4]);
    let pred3 = l.argmax(0, false).eq(3);
    let norms = case
        .features
        .view([7, -1])
        .square()
        .sum_dim_intlist(0, false, Kind::Float)
        .sqrt()
        .masked_select(&pred3);
    assert!(norms.numel() > 5 && norms.max().double_value(&[]) < 1e-4);
}

#[test]
fn scores_match_numpy_reference() {
    let opts = ScoreOptions::default();
    let cases = {
        let _rng = common::rng_lock();
        cases()
    };
    for case in cases {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        write_npy(&case.logits, &d.join("logits.npy"));
        write_npy(&case.features, &d.join("features.npy"));
        write_npy(&case.prototypes, &d.join("prototypes.npy"));
        run_reference(
            "score_ref.py",
            &[d.to_str().unwrap(), &opts.tau_conf.to_string()],
        );
        let check = |name: &str, got: &Tensor| {
            let want = read_npy(&d.join(format!("{name}.npy")));
            let diff = max_abs_diff(got, &want);
            assert!(
                diff <= TOL,
                "case {}: {name}: max |rust - numpy| = {diff:e} > {TOL:e}",
                case.name
            );
            // The comparison must not be vacuous: outside the all-empty case every output varies.
            if case.name == "mixed" {
                let spread = (want.max() - want.min()).double_value(&[]);
                assert!(
                    spread > 0.1,
                    "case mixed: {name} is nearly constant ({spread})"
                );
            }
        };
        let EchoComponents {
            global,
            local_proto,
            local_logit,
            fused,
            ..
        } = score::echo_ood_components(&case.logits, &case.features, &case.prototypes, &opts)
            .unwrap();
        check("echo_global", &global);
        check("echo_local_proto", &local_proto);
        check("echo_local_logit_voxel", &local_logit);
        check("echo_voxel", &fused);
        let cm = ScoreOptions {
            logit_cue: LogitCue::ClassMean,
            ..opts.clone()
        };
        check(
            "echo_classmean",
            &score::echo_ood(&case.logits, &case.features, &case.prototypes, &cm).unwrap(),
        );
        let scene = ScoreOptions {
            cue_norm: CueNorm::Scene,
            ..opts.clone()
        };
        let s = score::echo_ood_components(&case.logits, &case.features, &case.prototypes, &scene)
            .unwrap();
        check("echo_scene_global", &s.global);
        check("echo_scene_local_proto", &s.local_proto);
        check("echo_scene_local_logit", &s.local_logit);
        check("echo_scene_voxel", &s.fused);
        let scene_cm = ScoreOptions {
            logit_cue: LogitCue::ClassMean,
            ..scene.clone()
        };
        check(
            "echo_scene_classmean",
            &score::echo_ood(&case.logits, &case.features, &case.prototypes, &scene_cm).unwrap(),
        );
        for m in [
            ScoreMethod::Msp,
            ScoreMethod::MaxLogit,
            ScoreMethod::Entropy,
            ScoreMethod::Energy,
            ScoreMethod::Ass,
        ] {
            let s = score::score(m, &case.logits, None, None, &opts).unwrap();
            assert_eq!(s.kind(), Kind::Float);
            assert_eq!(s.size(), case.logits.size()[1..].to_vec());
            check(m.name(), &s);
        }
        let emin = ScoreOptions {
            baseline_empty_to_min: true,
            ..opts.clone()
        };
        for m in [
            ScoreMethod::Msp,
            ScoreMethod::MaxLogit,
            ScoreMethod::Entropy,
            ScoreMethod::Energy,
        ] {
            check(
                &format!("{}_emin", m.name()),
                &score::score(m, &case.logits, None, None, &emin).unwrap(),
            );
        }
    }
}

/// The hand-worked grid: 1 x 1 x 3, K = 3, C = 2. Voxel 0: tie between classes 1 and 2 ->
/// class 1. Voxel 1: class 2 (its only voxel). Voxel 2: class 0 (empty). Returns the
/// components under `opts`.
fn hand_worked(opts: &ScoreOptions) -> EchoComponents {
    let logits =
        Tensor::from_slice(&[0.0f32, 0.0, 5.0, 2.0, 0.0, 0.0, 2.0, 3.0, 0.0]).view([3, 1, 1, 3]);
    let features = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 0.0, 1.0, 1.0]).view([2, 1, 1, 3]);
    let protos = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]).view([2, 2]);
    score::echo_ood_components(&logits, &features, &protos, opts).unwrap()
}

fn flat(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.reshape([-1])).unwrap()
}

#[test]
fn hand_worked_tie_and_single_voxel_class() {
    // Voxel 1, its class's only voxel -> local proto score 0; voxel 2 empty -> fused = grid
    // minimum.
    let c = hand_worked(&ScoreOptions::default());
    // Global raw: voxel0 1 - cos((1,0),(1,0)) = 0; voxel1 prototype of class 2 is zero -> 1;
    // voxel2 empty -> 1. Min-max -> [0, 1, 1].
    assert_eq!(flat(&c.global), vec![0.0, 1.0, 1.0]);
    // Alone, as a score, the cue takes the fusion's empty rule: the empty voxel at its minimum.
    assert_eq!(flat(&c.part(score::EchoPart::Global)), vec![0.0, 1.0, 0.0]);
    assert_eq!(flat(&c.part(score::EchoPart::Fused)), flat(&c.fused));
    // Local proto: each class has one voxel -> 0.
    assert_eq!(flat(&c.local_proto), vec![0.0, 0.0, 0.0]);
    // Fused before the empty rule: max(global, local_proto, local_logit) for voxel 0/1; the empty
    // voxel takes the grid minimum.
    let f = flat(&c.fused);
    assert!((f[2] - f[0].min(f[1]).min(1.0)).abs() < 1e-7, "{f:?}");
    assert_eq!(f[1], 1.0);
}

#[test]
fn hand_worked_scene_normalisation() {
    // The grid of `hand_worked`. Voxel 0: class 1 (tie 1/2), gap 0,
    // so class 1 has no confident voxel and a zero local prototype: raw local score 1. Voxel 1:
    // class 2, confident (gap 0.86), its own local prototype: raw 0. Voxel 2: empty.
    let c = hand_worked(&ScoreOptions {
        cue_norm: CueNorm::Scene,
        ..ScoreOptions::default()
    });
    // Global raw over the occupied voxels: [0, 1] -> [0, 1]; the empty voxel 0 (released: 1).
    assert_eq!(flat(&c.global), vec![0.0, 1.0, 0.0]);
    // Local prototype: one range over the occupied voxels, [1, 0] -> [1, 0]; released gives
    // 0 to both, each being its class's only voxel.
    assert_eq!(flat(&c.local_proto), vec![1.0, 0.0, 0.0]);
    assert_eq!(
        flat(&c.part(score::EchoPart::LocalProto)),
        vec![1.0, 0.0, 0.0]
    );
    assert_eq!(
        flat(&hand_worked(&ScoreOptions::default()).local_proto),
        vec![0.0, 0.0, 0.0]
    );
    // Both occupied voxels reach 1 through one cue each; the empty voxel takes the grid minimum,
    // 0 (its own value).
    assert_eq!(flat(&c.fused), vec![1.0, 1.0, 0.0]);
}

#[test]
fn method_names_parse() {
    for m in ScoreMethod::ALL {
        assert_eq!(m.name().parse::<ScoreMethod>().unwrap(), m);
    }
    let e = "softmax".parse::<ScoreMethod>().unwrap_err().to_string();
    assert!(
        e.contains("softmax") && e.contains("echo, echo-global, echo-local-proto, echo-local-logit, msp, maxlogit, entropy, energy, ass"),
        "{e}"
    );
    let bad = score::score(
        ScoreMethod::Echo,
        &Tensor::zeros([20, 2, 2, 2], (Kind::Float, Device::Cpu)),
        None,
        None,
        &ScoreOptions::default(),
    );
    assert!(bad.unwrap_err().to_string().contains("features"));
    let wrong = score::echo_ood(
        &Tensor::zeros([20, 2, 2, 2], (Kind::Float, Device::Cpu)),
        &Tensor::zeros([4, 2, 2, 3], (Kind::Float, Device::Cpu)),
        &Tensor::zeros([19, 4], (Kind::Float, Device::Cpu)),
        &ScoreOptions::default(),
    );
    assert!(wrong.unwrap_err().to_string().contains("[C, 2, 2, 2]"));
}
