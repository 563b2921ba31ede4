//! The released refine and backbone parts and EchoOOD against the plain-PyTorch reference of
//! the released ProOOD-SGN (`scripts/reference/released_sgn/`), on one small-semkitti frame
//! (preset `proood-sgn-small`) of seeded checkpoints with the released keys.
//!
//! The fixture is made once per test binary through the reference scripts with
//! `$PROOOD_PYTHON` (source scripts/env.sh): two checkpoints (as released, and with active
//! input prototypes so PGSI and tail mining really act), a synthetic frame, the reference's
//! intermediates (stable and torch tail tie-breaks), and each checkpoint as safetensors. It is
//! kept under the test target's temporary directory, keyed by a hash of the reference scripts
//! (about 400 MB; made again when a script changes); `PROOOD_RELEASED_FIXTURE=DIR` puts it
//! in DIR instead.
//!
//! SGB is not in the crate yet: the refine comparisons feed the reference's `sgb_out`.
//! Every comparison runs on one libtorch thread.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use common::{python, reference_dir};
use proood_model::released::{
    LiftOut, ReleasedBackbone, ReleasedConfig, ReleasedRefine, TailTieBreak, scoring_prototypes,
    upsample_features,
};
use proood_model::score::{ScoreOptions, echo_ood, echo_ood_components};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Float outputs: at most this share of the reference's largest magnitude (or range).
const REL_TOL: f64 = 1e-5;
/// Logit gap under which the argmax of two implementations may differ.
const ARGMAX_NEAR_TIE: f64 = 1e-4;

struct Fixture {
    /// Safetensors of the checkpoint as released (zero input prototypes).
    released: PathBuf,
    /// Safetensors of the checkpoint with active input prototypes.
    active: PathBuf,
    /// Reference dumps: released checkpoint, stable / torch tie-break; active checkpoint.
    stable: PathBuf,
    torch: PathBuf,
    active_dump: PathBuf,
}

fn run_script(script: &str, args: &[&str]) {
    let path = reference_dir().join("released_sgn").join(script);
    let out = Command::new(python())
        .arg(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} ({e}); source scripts/env.sh", python()));
    assert!(
        out.status.success(),
        "{} {args:?} failed:\n{}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// .pth (mmcv) -> .safetensors with the state dict's names, dtypes and shapes unchanged.
const PTH_TO_SAFETENSORS: &str = r#"
import json, os, struct, sys, torch
sd = torch.load(sys.argv[1], map_location="cpu", weights_only=True)["state_dict"]
names = {torch.float32: "F32", torch.int64: "I64", torch.bool: "BOOL"}
header, blobs, off = {}, [], 0
for k, t in sd.items():
    b = t.contiguous().numpy().tobytes()
    header[k] = {"dtype": names[t.dtype], "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
    blobs.append(b)
    off += len(b)
h = json.dumps(header).encode()
h += b" " * ((8 - len(h) % 8) % 8)
with open(sys.argv[2] + ".part", "wb") as f:
    f.write(struct.pack("<Q", len(h)))
    f.write(h)
    for b in blobs:
        f.write(b)
os.replace(sys.argv[2] + ".part", sys.argv[2])
"#;

fn to_safetensors(pth: &Path, out: &Path) {
    let o = Command::new(python())
        .arg("-c")
        .arg(PTH_TO_SAFETENSORS)
        .arg(pth)
        .arg(out)
        .output()
        .expect("python");
    assert!(
        o.status.success(),
        "converting {}: {}",
        pth.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The fixture's folder (`common::released::cached_dir`, its hash also over the converter).
fn fixture_dir() -> PathBuf {
    common::released::cached_dir("released-head", PTH_TO_SAFETENSORS)
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = fixture_dir();
        let s = |p: &Path| p.to_str().unwrap().to_owned();
        let frame = dir.join("frame");
        let image = s(&frame.join("image_2/000000.png"));
        let depth = s(&frame.join("depth/000000.npy"));
        let calib = s(&frame.join("calib.txt"));
        let checkpoints = [
            ("released", vec![]),
            ("active", vec!["--active-input-prototypes"]),
        ];
        let dumps = [
            ("ref-stable", "released", vec![]),
            (
                "ref-torch",
                "released",
                vec!["--tail-tie-break", "torch", "--skip-large"],
            ),
            ("ref-active", "active", vec!["--skip-large"]),
        ];
        let pth = |name: &str| dir.join(format!("{name}.pth"));
        let st = |name: &str| dir.join(format!("{name}.safetensors"));
        if !dir.join("fixture.done").exists() {
            if !dir.join("frame.done").exists() {
                run_script("synthetic_frame.py", &[&s(&frame), "--size", "small"]);
                std::fs::write(dir.join("frame.done"), "").unwrap();
            }
            let make_pth = |name: &str| {
                let (_, extra) = checkpoints.iter().find(|(n, _)| *n == name).unwrap();
                if !pth(name).exists() {
                    let part = dir.join(format!("{name}.part.pth"));
                    let mut args = vec![s(&part), "--calib-variant".into(), "small".into()];
                    args.extend(extra.iter().map(|a| a.to_string()));
                    run_script(
                        "make_checkpoint.py",
                        &args.iter().map(String::as_str).collect::<Vec<_>>(),
                    );
                    std::fs::rename(&part, pth(name)).unwrap();
                }
            };
            for (name, _) in &checkpoints {
                if !st(name).exists() {
                    make_pth(name);
                    to_safetensors(&pth(name), &st(name));
                }
            }
            for (out, ckpt, extra) in &dumps {
                let out = dir.join(out);
                if !out.join("manifest.json").exists() {
                    make_pth(ckpt);
                    let mut args: Vec<String> = [
                        "--checkpoint",
                        &s(&pth(ckpt)),
                        "--image",
                        &image,
                        "--depth",
                        &depth,
                        "--calib",
                        &calib,
                        "--variant",
                        "small",
                        "--out",
                        &s(&out),
                    ]
                    .iter()
                    .map(|a| a.to_string())
                    .collect();
                    args.extend(extra.iter().map(|a| a.to_string()));
                    run_script(
                        "run_reference.py",
                        &args.iter().map(String::as_str).collect::<Vec<_>>(),
                    );
                }
            }
            // The .pth files only feed the reference runs.
            for (name, _) in &checkpoints {
                let _ = std::fs::remove_file(pth(name));
            }
            std::fs::write(dir.join("fixture.done"), "").unwrap();
        }
        Fixture {
            released: st("released"),
            active: st("active"),
            stable: dir.join("ref-stable"),
            torch: dir.join("ref-torch"),
            active_dump: dir.join("ref-active"),
        }
    })
}

fn npy(dir: &Path, name: &str) -> Tensor {
    let p = dir.join(format!("{name}.npy"));
    Tensor::read_npy(&p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()))
}

fn config(tie: TailTieBreak) -> ReleasedConfig {
    ReleasedConfig {
        tail_tie_break: tie,
        ..ReleasedConfig::preset("proood-sgn-small").unwrap()
    }
}

fn refine_part(ckpt: &Path, cfg: &ReleasedConfig) -> (VarStore, ReleasedRefine) {
    let mut vs = VarStore::new(Device::Cpu);
    let part = ReleasedRefine::new(&vs.root(), cfg).unwrap();
    vs.load(ckpt).unwrap();
    (vs, part)
}

fn backbone_part(ckpt: &Path, cfg: &ReleasedConfig) -> (VarStore, ReleasedBackbone) {
    let mut vs = VarStore::new(Device::Cpu);
    let part = ReleasedBackbone::new(&vs.root(), cfg).unwrap();
    vs.load(ckpt).unwrap();
    (vs, part)
}

fn lift_out(dump: &Path) -> LiftOut {
    LiftOut {
        features: npy(dump, "x3d_bottleneck"),
        occupancy: npy(dump, "occ_logit"),
        guidance: npy(dump, "occ_guidance"),
    }
}

fn abs_max(t: &Tensor) -> f64 {
    t.to_kind(Kind::Double).abs().max().double_value(&[])
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size(), "shape");
    (a.to_kind(Kind::Double) - b.to_kind(Kind::Double))
        .abs()
        .max()
        .double_value(&[])
}

/// max |ours - ref| / max |ref|, printed and checked against `REL_TOL`.
fn check_rel(name: &str, ours: &Tensor, reference: &Tensor) -> f64 {
    let scale = abs_max(reference).max(f64::MIN_POSITIVE);
    let r = max_diff(ours, reference) / scale;
    eprintln!("{name}: max |diff| / max |ref| = {r:.2e} (max |ref| {scale:.3})");
    assert!(r <= REL_TOL, "{name}: {r:.2e} of the largest magnitude");
    r
}

/// max |ours - ref| / (max ref - min ref), printed and checked against `REL_TOL`.
fn check_range(name: &str, ours: &Tensor, reference: &Tensor) -> f64 {
    let r64 = reference.to_kind(Kind::Double);
    let range = (r64.max() - r64.min())
        .double_value(&[])
        .max(f64::MIN_POSITIVE);
    let r = max_diff(ours, reference) / range;
    eprintln!("{name}: max |diff| / range = {r:.2e} (range {range:.3})");
    assert!(r <= REL_TOL, "{name}: {r:.2e} of the range");
    r
}

fn ids(t: &Tensor) -> Vec<i64> {
    Vec::<i64>::try_from(&t.to_kind(Kind::Int64).reshape([-1])).unwrap()
}

#[test]
fn refine_matches_the_reference_from_its_sgb_output() {
    tch::set_num_threads(1);
    let fx = fixture();
    let cfg = config(TailTieBreak::Stable);
    let (_vs, refine) = refine_part(&fx.released, &cfg);
    assert!(
        !refine.pgsi_active(),
        "released checkpoints: the input prototypes are at step 0"
    );
    assert!(
        refine.tail_mining_active(),
        "released checkpoints: the output module is ready"
    );
    let d = &fx.stable;
    let lift = lift_out(d);

    let seeds = refine.seeds(&lift.occupancy).unwrap();
    assert!(seeds.mask.equal(&npy(d, "seed_mask")), "seed mask");
    let sgb_out = npy(d, "sgb_out");
    assert_eq!(sgb_out.size(), [seeds.count(), 128]);

    // The whole forward, SGB included.
    let full = refine.forward(&lift).unwrap();
    check_rel(
        "vox_after_tail (forward)",
        &full.features,
        &npy(d, "vox_after_tail"),
    );
    assert_eq!(
        ids(&full.tail_indices),
        ids(&npy(d, "tail_indices")),
        "tail picks (forward)"
    );

    let filled = refine.fill(&lift.features, &seeds, &sgb_out).unwrap();
    check_range("vox_after_sgb", &filled, &npy(d, "vox_after_sgb"));
    check_rel(
        "aux_occ_logit",
        &refine.aux_logits(&filled),
        &npy(d, "aux_occ_logit"),
    );

    let out = refine.forward_with_sgb_output(&lift, &sgb_out).unwrap();
    let tail = ids(&out.tail_indices);
    assert_eq!(tail, ids(&npy(d, "tail_indices")), "tail picks (stable)");
    assert_eq!(
        tail,
        (0..10).collect::<Vec<i64>>(),
        "stable tie-break: the k lowest flat indices"
    );
    check_range("vox_after_tail", &out.features, &npy(d, "vox_after_tail"));
    assert!(out.features.is_contiguous());

    // Zero tail prototypes: every pick gets the same residual W2 relu(b1) + b2, nothing else
    // changes.
    let delta = (&out.features - &filled).reshape([128, -1]).tr();
    let picked = delta.index_select(0, &out.tail_indices);
    assert!(max_diff(&picked, &picked.get(0).unsqueeze(0).expand_as(&picked)) < 1e-6);
    assert!(abs_max(&picked) > 1e-3);
    let n = delta.size()[0];
    let mut rest = vec![true; n as usize];
    for &t in &tail {
        rest[t as usize] = false;
    }
    let rest = Tensor::from_slice(&rest);
    assert_eq!(
        abs_max(&delta.index_select(0, &rest.nonzero().squeeze_dim(1))),
        0.0
    );
}

#[test]
fn torch_cpu_tie_break_takes_the_reference_torch_picks() {
    tch::set_num_threads(1);
    let fx = fixture();
    let cfg = config(TailTieBreak::TorchCpu);
    let (_vs, refine) = refine_part(&fx.released, &cfg);
    let d = &fx.torch;
    let out = refine
        .forward_with_sgb_output(&lift_out(d), &npy(d, "sgb_out"))
        .unwrap();
    let tail = ids(&out.tail_indices);
    assert_eq!(
        tail,
        ids(&npy(d, "tail_indices")),
        "tail picks (torch CPU sort)"
    );
    assert_ne!(
        tail,
        (0..tail.len() as i64).collect::<Vec<_>>(),
        "the CPU sort's picks are not the lowest indices"
    );
    check_range(
        "vox_after_tail (torch)",
        &out.features,
        &npy(d, "vox_after_tail"),
    );
}

#[test]
fn active_input_prototypes_run_pgsi_and_tail_mining_as_the_reference() {
    tch::set_num_threads(1);
    let fx = fixture();
    let d = &fx.active_dump;
    let manifest = std::fs::read_to_string(d.join("manifest.json")).unwrap();
    assert!(
        manifest.contains("\"pgsi_applied\": true"),
        "the active checkpoint's PGSI acts in the reference"
    );
    for tie in [TailTieBreak::Stable, TailTieBreak::TorchCpu] {
        let cfg = config(tie);
        let (_vs, refine) = refine_part(&fx.active, &cfg);
        assert!(refine.pgsi_active() && refine.tail_mining_active());
        let lift = lift_out(d);
        let sgb_out = npy(d, "sgb_out");
        let seeds = refine.seeds(&lift.occupancy).unwrap();
        let filled = refine.fill(&lift.features, &seeds, &sgb_out).unwrap();
        check_range("vox_after_sgb (active)", &filled, &npy(d, "vox_after_sgb"));
        check_rel(
            "aux_occ_logit (active)",
            &refine.aux_logits(&filled),
            &npy(d, "aux_occ_logit"),
        );
        let out = refine.forward_with_sgb_output(&lift, &sgb_out).unwrap();
        if tie == TailTieBreak::Stable {
            assert_eq!(
                ids(&out.tail_indices),
                ids(&npy(d, "tail_indices")),
                "tail picks (active)"
            );
            check_range(
                "vox_after_tail (active: PGSI + tail mining)",
                &out.features,
                &npy(d, "vox_after_tail"),
            );
        }
        // PGSI changed the non-seed voxels whose auxiliary argmax is not empty, only those.
        let aux_occ = refine
            .aux_logits(&filled)
            .argmax(0, false)
            .ne(0)
            .reshape([-1]);
        let moved = (&out.features - &filled)
            .reshape([128, -1])
            .abs()
            .amax([0i64].as_slice(), false)
            .gt(0.0);
        let pgsi_mask = seeds.mask.reshape([-1]).logical_not().logical_and(&aux_occ);
        let tail_mask = Tensor::zeros_like(&moved)
            .index_fill(0, &out.tail_indices, 1)
            .to_kind(Kind::Bool);
        assert!(
            moved.equal(&pgsi_mask.logical_or(&tail_mask)),
            "voxels PGSI or tail mining moved"
        );
        assert!(pgsi_mask.sum(Kind::Int64).int64_value(&[]) > 0);
    }
}

#[test]
fn backbone_and_header_match_the_reference() {
    tch::set_num_threads(1);
    let fx = fixture();
    let cfg = config(TailTieBreak::Stable);
    let (_vs, backbone) = backbone_part(&fx.released, &cfg);
    let d = &fx.stable;
    let out = backbone
        .forward(&npy(d, "vox_after_tail"), &npy(d, "occ_guidance"))
        .unwrap();
    check_rel("sdb_out", &out.features, &npy(d, "sdb_out"));
    let full = upsample_features(&out.features, cfg.label_grid);
    check_rel("feats_full", &full, &npy(d, "feats_full"));
    let ref_logits = npy(d, "ssc_logits");
    check_rel("ssc_logits", &out.logits, &ref_logits);
    assert!(out.logits.is_contiguous() && out.features.is_contiguous());
    // The header alone on the reference's features.
    check_rel(
        "ssc_logits (header on the reference features)",
        &backbone.header(&npy(d, "feats_full")),
        &ref_logits,
    );

    // Argmax: equal except where the reference's top two logits are within 1e-4.
    let ours = out.logits.argmax(0, false);
    let theirs = ref_logits.argmax(0, false);
    assert!(theirs.to_kind(Kind::Uint8).equal(&npy(d, "pred")));
    let top2 = ref_logits.topk(2, 0, true, true).0;
    let gap = top2.get(0) - top2.get(1);
    let differ = ours.ne_tensor(&theirs);
    let n_differ = differ.sum(Kind::Int64).int64_value(&[]);
    let near = gap.lt(ARGMAX_NEAR_TIE);
    eprintln!(
        "argmax: {n_differ} of {} voxels differ; {} reference near-ties (< {ARGMAX_NEAR_TIE})",
        ours.numel(),
        near.sum(Kind::Int64).int64_value(&[])
    );
    assert!(
        differ
            .logical_and(&near.logical_not())
            .sum(Kind::Int64)
            .int64_value(&[])
            == 0,
        "argmax differs off the near-ties"
    );
}

/// The released step's discrete decisions on class-major logits [K, N], stated here from
/// docs/released-sgn.md section 5 (float32 softmax, its top two): pred_sm, the confident
/// voxels (1 - (p1 - p2) < 0.9), and where the project's own rules (argmax of the logits,
/// softmax gap exp(l1 - lse) - exp(l2 - lse) > 0.1) would decide otherwise.
struct Decisions {
    pred_sm: Tensor,
    pred_lg: Tensor,
    confident: Tensor,
    project_confident: Tensor,
}

fn decisions(l: &Tensor) -> Decisions {
    let top2 = l.softmax(0, Kind::Float).topk(2, 0, true, true).0;
    let pred_sm = l.softmax(0, Kind::Float).argmax(0, false);
    let confident = (top2.get(0) - top2.get(1)).neg().g_add_scalar(1.0).lt(0.9);
    let (l1, pred_lg) = l.max_dim(0, false);
    let lse = l.logsumexp([0i64].as_slice(), false);
    let l2 = l.topk(2, 0, true, true).0.get(1);
    let project_confident = ((&l1 - &lse).exp() - (l2 - &lse).exp()).gt(0.1);
    Decisions {
        pred_sm,
        pred_lg,
        confident,
        project_confident,
    }
}

fn count(t: &Tensor) -> i64 {
    t.sum(Kind::Int64).int64_value(&[])
}

/// The project's EchoOOD (as released by default) on the reference's logits, the upsampled
/// reference SDB output and the scoring prototypes, against the reference's released
/// EchoOOD and its three cues, on every voxel.
fn echo_matches(ckpt: &Path, d: &Path, label: &str) {
    let cfg = config(TailTieBreak::Stable);
    let (_vs, refine) = refine_part(ckpt, &cfg);
    let protos = scoring_prototypes(refine.output_prototypes());
    let logits = npy(d, "ssc_logits");
    let feats = upsample_features(&npy(d, "sdb_out"), cfg.label_grid);
    let opts = ScoreOptions::default();
    let c = echo_ood_components(&logits, &feats, &protos, &opts).unwrap();
    assert!(
        echo_ood(&logits, &feats, &protos, &opts)
            .unwrap()
            .equal(&c.fused)
    );

    let pred_lg = npy(d, "pred").to_kind(Kind::Int64);
    let pred_sm = npy(d, "pred_softmax").to_kind(Kind::Int64);
    let dec = decisions(&logits.reshape([20, -1]));
    assert!(
        dec.pred_sm.equal(&pred_sm.reshape([-1])) && dec.pred_lg.equal(&pred_lg.reshape([-1])),
        "{label}: the class maps of the reference dump"
    );
    let n_disagree = count(&pred_lg.ne_tensor(&pred_sm));
    let conf_differ = count(&dec.confident.ne_tensor(&dec.project_confident));
    eprintln!(
        "{label}: argmax(softmax) != argmax(logits) at {n_disagree} of {} voxels; the confidence rules differ at {conf_differ}",
        pred_lg.numel()
    );
    for (name, ours) in [
        ("echo_ood", &c.fused),
        ("echo_global", &c.global),
        ("echo_local_proto", &c.local_proto),
        ("echo_local_logit", &c.local_logit),
    ] {
        let diff = max_diff(ours, &npy(d, name));
        eprintln!("{label} {name}: max |diff| {diff:.2e}");
        assert!(diff <= REL_TOL, "{label} {name}: {diff:.2e}");
    }
}

#[test]
fn echo_ood_equals_the_released_echo_ood() {
    tch::set_num_threads(1);
    let fx = fixture();
    echo_matches(&fx.released, &fx.stable, "released");
    echo_matches(&fx.active, &fx.active_dump, "active");
}

#[test]
fn scoring_prototypes_are_every_output_row_and_gates_follow_the_buffers() {
    tch::set_num_threads(1);
    let fx = fixture();
    let cfg = config(TailTieBreak::Stable);
    let (vs, refine) = refine_part(&fx.released, &cfg);
    let st: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&fx.released)
        .unwrap()
        .into_iter()
        .collect();
    let p = scoring_prototypes(refine.output_prototypes());
    assert!(p.equal(&st["pts_bbox_head.output_prototype_module.prototypes"]));
    assert_eq!(p.size(), [19, 64]);
    // Both copies of the shared module load; the unused keys are not built.
    let names: Vec<String> = vs.variables().into_keys().collect();
    for key in [
        "pts_bbox_head.input_prototype_module.prototypes",
        "pts_bbox_head.tail_voxel_selector.prototype_module.prototypes",
        "pts_bbox_head.tail_voxel_selector.min_tail_voxels",
    ] {
        assert!(names.iter().any(|n| n == key), "{key}");
    }
    assert!(!names.iter().any(|n| n.contains("tail_mlp")
        || n.contains("prototype_proj")
        || n.contains("occ_header")
        || n.contains("sem_header")));
    assert!(
        names.iter().all(|n| st.contains_key(n)),
        "every variable is a released key"
    );
    // k = trunc(float32(S) * 0.02), at least min_tail_voxels (10).
    assert_eq!(refine.tail_count(111), 10);
    assert_eq!(refine.tail_count(1000), 20);
    assert_eq!(refine.tail_count(262144), 5242);

    // The released gate on the output module: step >= 750, >= 70 % initialised, quality >= 0.3.
    let out = refine.output_prototypes();
    assert!(out.in_use());
    tch::no_grad(|| {
        let vars = vs.variables();
        let key =
            |s: &str| vars[&format!("pts_bbox_head.output_prototype_module.{s}")].shallow_clone();
        let (mut step, mut init, mut quality) = (
            key("prototype_step"),
            key("prototype_initialized"),
            key("prototype_quality"),
        );
        let (s0, i0, q0) = (step.copy(), init.copy(), quality.copy());
        let _ = step.fill_(749);
        assert!(!out.in_use(), "step 749");
        let _ = step.fill_(750);
        assert!(out.in_use());
        // 13 of 19 initialised (68 %) is too few; 14 (74 %) is enough.
        let _ = init.fill_(0);
        let _ = init.narrow(0, 0, 13).fill_(1);
        assert!(!out.in_use(), "13 of 19");
        let _ = init.narrow(0, 13, 1).fill_(1);
        let _ = quality.fill_(0.5);
        assert!(out.in_use(), "14 of 19");
        // Mean quality of the initialised rows only.
        let _ = quality.narrow(0, 0, 14).fill_(0.29);
        let _ = quality.narrow(0, 14, 5).fill_(1.0);
        assert!(!out.in_use(), "quality 0.29");
        let _ = init.fill_(0);
        assert!(!out.in_use(), "none initialised");
        step.copy_(&s0);
        init.copy_(&i0);
        quality.copy_(&q0);
    });
    assert!(out.in_use());
}

/// At full size (262144 half-grid voxels) with zero tail prototypes, libtorch's CPU sort
/// takes the block docs/released-sgn.md quirk 9 names (174768, 174753, 174754, ...), the
/// stable sort the k lowest indices.
#[test]
fn full_size_tie_breaks_pick_the_documented_voxels() {
    tch::set_num_threads(1);
    for (tie, first) in [
        (TailTieBreak::Stable, [0i64, 1, 2]),
        (TailTieBreak::TorchCpu, [174768, 174753, 174754]),
    ] {
        let cfg = ReleasedConfig {
            tail_tie_break: tie,
            ..ReleasedConfig::preset("proood-sgn").unwrap()
        };
        let vs = VarStore::new(Device::Cpu);
        let refine = ReleasedRefine::new(&vs.root(), &cfg).unwrap();
        // The output module ready (as in the released checkpoints), min_tail_voxels = 10.
        tch::no_grad(|| {
            let v = vs.variables();
            let o =
                |s: &str| v[&format!("pts_bbox_head.output_prototype_module.{s}")].shallow_clone();
            let _ = o("prototype_step").fill_(1000);
            let _ = o("prototype_initialized").fill_(1);
            let _ = o("prototype_quality").fill_(1.0);
            let _ = v["pts_bbox_head.tail_voxel_selector.min_tail_voxels"]
                .shallow_clone()
                .fill_(10);
        });
        assert!(refine.tail_mining_active() && !refine.pgsi_active());
        tch::manual_seed(1);
        let o = (Kind::Float, Device::Cpu);
        let lift = LiftOut {
            features: Tensor::randn([128, 128, 128, 16], o),
            occupancy: Tensor::randn([128, 128, 16], o) - 2.33,
            guidance: Tensor::zeros([8, 128, 128, 16], o),
        };
        let s = refine.seeds(&lift.occupancy).unwrap().count();
        let out = refine
            .forward_with_sgb_output(&lift, &Tensor::zeros([s, 128], o))
            .unwrap();
        let picks = ids(&out.tail_indices);
        assert_eq!(picks.len() as i64, refine.tail_count(s).max(10));
        assert_eq!(picks[..3], first, "{tie:?}");
    }
}

#[test]
fn shapes_are_checked_by_name() {
    let cfg = config(TailTieBreak::Stable);
    let vs = VarStore::new(Device::Cpu);
    let refine = ReleasedRefine::new(&vs.root(), &cfg).unwrap();
    let backbone = ReleasedBackbone::new(&vs.root(), &cfg).unwrap();
    let z = |s: &[i64]| Tensor::zeros(s, (Kind::Float, Device::Cpu));
    let e = refine.seeds(&z(&[32, 32, 8])).unwrap_err().to_string();
    assert!(e.contains("occupancy"), "{e}");
    let lift = LiftOut {
        features: z(&[64, 32, 32, 16]),
        occupancy: z(&[32, 32, 16]),
        guidance: z(&[8, 32, 32, 16]),
    };
    assert!(
        refine
            .forward_with_sgb_output(&lift, &z(&[0, 128]))
            .unwrap_err()
            .to_string()
            .contains("features")
    );
    // Fewer than 2 seeds: every voxel is a seed; then SGB's output must have a row per voxel.
    let lift = LiftOut {
        features: z(&[128, 32, 32, 16]),
        ..lift
    };
    let seeds = refine.seeds(&lift.occupancy).unwrap();
    assert_eq!(seeds.count(), 32 * 32 * 16);
    assert_eq!(ids(&seeds.xyz.get(17)), [0, 1, 1]);
    let e = refine
        .forward_with_sgb_output(&lift, &z(&[5, 128]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sgb_out") && e.contains("16384"), "{e}");
    let e = backbone
        .forward(&z(&[128, 32, 32, 16]), &z(&[4, 32, 32, 16]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("guidance"), "{e}");
}

/// Runs the reference's `echo_ood` (network.py) on logits / features / prototypes and returns
/// its fused map and cues by name.
fn reference_echo(
    dir: &Path,
    logits: &Tensor,
    feats: &Tensor,
    protos: &Tensor,
) -> std::collections::HashMap<String, Tensor> {
    std::fs::create_dir_all(dir).unwrap();
    logits
        .contiguous()
        .write_npy(dir.join("in_logits.npy"))
        .unwrap();
    feats
        .contiguous()
        .write_npy(dir.join("in_feats.npy"))
        .unwrap();
    protos
        .contiguous()
        .write_npy(dir.join("in_protos.npy"))
        .unwrap();
    let code = r#"
import os, sys
import numpy as np, torch
sys.path.insert(0, sys.argv[1])
import network as net
d = sys.argv[2]
ld = lambda n: torch.from_numpy(np.load(os.path.join(d, n)))
lg = ld("in_logits.npy")
out = net.echo_ood(lg, ld("in_feats.npy"), ld("in_protos.npy"), lg.shape[0])
for k, v in out.items():
    np.save(os.path.join(d, "out_" + k + ".npy"), v.numpy())
"#;
    let o = Command::new(python())
        .arg("-c")
        .arg(code)
        .arg(reference_dir().join("released_sgn"))
        .arg(dir)
        .output()
        .expect("python");
    assert!(
        o.status.success(),
        "reference echo_ood: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    [
        "echo_ood",
        "echo_global",
        "echo_local_proto",
        "echo_local_logit",
        "pred_softmax",
        "pred",
    ]
    .iter()
    .map(|n| (n.to_string(), npy(dir, &format!("out_{n}"))))
    .collect()
}

/// Every cue of `ours` equals the reference's (`r`) to `REL_TOL`, on every voxel.
fn assert_echo_equal(
    case: &str,
    ours: &proood_model::score::EchoComponents,
    r: &std::collections::HashMap<String, Tensor>,
) {
    for (name, t) in [
        ("echo_ood", &ours.fused),
        ("echo_global", &ours.global),
        ("echo_local_proto", &ours.local_proto),
        ("echo_local_logit", &ours.local_logit),
    ] {
        let diff = max_diff(t, &r[name]);
        eprintln!("{case} {name}: max |diff| {diff:.2e}");
        assert!(
            diff <= REL_TOL,
            "{case}: {name} differs from the released step by {diff:.2e}"
        );
    }
}

/// EchoOOD (default options: `LogitCue::Voxel`, `CueNorm::Released`) equals the released step
/// on inputs where its rules bite (the reference frames above exercise none of them):
///
/// 1. Flat cues: the released min-max leaves a cue with max == min unchanged. All-zero
///    output prototypes make the global cue 1 everywhere and so the fused map 1 everywhere; an
///    all-empty frame gives 1 everywhere too.
/// 2. Softmax ties: the prototype cues take argmax(softmax), which ties (first index wins)
///    where the top two logits are within float32 rounding of exp, while the logit cue and
///    the empty mask take argmax(logits).
/// 3. The confidence rule 1 - (p1 - p2) < 0.9 on the float32 softmax, at logits where the
///    project's own gap rule decides otherwise.
/// 4. torch's cosine (each norm floored at 1e-8), on a class whose features are so small that
///    the product of the norms falls below 1e-8.
#[test]
fn echo_ood_equals_the_released_step_on_flat_cues_ties_confidence_and_small_norms() {
    tch::set_num_threads(1);
    let fx = fixture();
    let d = &fx.stable;
    let cfg = config(TailTieBreak::Stable);
    let logits = npy(d, "ssc_logits");
    let feats = upsample_features(&npy(d, "sdb_out"), cfg.label_grid);
    let st: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&fx.released)
        .unwrap()
        .into_iter()
        .collect();
    let protos = st["pts_bbox_head.output_prototype_module.prototypes"].shallow_clone();
    let opts = ScoreOptions::default();
    let tmp = tempfile::tempdir().unwrap();
    let constant = |t: &Tensor, v: f64| max_diff(t, &t.full_like(v)) == 0.0;

    // 1a. All-zero output prototypes: the global cue is flat at 1, and so is the fused map.
    let zero = Tensor::zeros([19, 64], (Kind::Float, Device::Cpu));
    let r = reference_echo(&tmp.path().join("zero"), &logits, &feats, &zero);
    let c = echo_ood_components(&logits, &feats, &zero, &opts).unwrap();
    assert!(
        constant(&r["echo_global"], 1.0) && constant(&r["echo_ood"], 1.0),
        "released: flat global cue kept at 1"
    );
    assert!(constant(&c.global, 1.0) && constant(&c.fused, 1.0));
    assert_echo_equal("zero prototypes", &c, &r);

    // 1b. Every voxel predicted empty: 1 everywhere (the flat global cue), the logit cue flat at 0.
    let empty = &logits
        + Tensor::zeros([20, 1, 1, 1], (Kind::Float, Device::Cpu)).index_fill(
            0,
            &Tensor::from_slice(&[0i64]),
            100.0,
        );
    let r = reference_echo(&tmp.path().join("empty"), &empty, &feats, &protos);
    let c = echo_ood_components(&empty, &feats, &protos, &opts).unwrap();
    assert!(
        constant(&r["echo_ood"], 1.0) && constant(&c.fused, 1.0) && constant(&c.local_logit, 0.0),
        "all empty: 1 everywhere"
    );
    assert_echo_equal("all empty", &c, &r);

    // 2. Softmax ties at three voxels: classes 3 and 7 at 1e-3 and one ulp above, the rest -5.
    let tie = logits.copy();
    let tie_voxels = [5000i64, 6000, 7000];
    let set_tie = |t: &Tensor, above: f64| {
        let flat = t.view([20, -1]);
        for v in tie_voxels {
            let _ = flat.narrow(1, v, 1).fill_(-5.0);
            let _ = flat.get(3).get(v).fill_(1e-3);
            let _ = flat.get(7).get(v).fill_(above);
        }
    };
    set_tie(&tie, f32::from_bits(1e-3f32.to_bits() + 1) as f64);
    let r = reference_echo(&tmp.path().join("tie"), &tie, &feats, &protos);
    let c = echo_ood_components(&tie, &feats, &protos, &opts).unwrap();
    let at = |t: &Tensor| {
        ids(&t
            .reshape([-1])
            .index_select(0, &Tensor::from_slice(&tie_voxels)))
    };
    assert_eq!(
        at(&r["pred_softmax"]),
        [3, 3, 3],
        "released prototype cues: argmax(softmax) ties to class 3"
    );
    assert_eq!(
        at(&r["pred"]),
        [7, 7, 7],
        "released logit cue and empty mask: argmax(logits)"
    );
    assert_echo_equal("softmax ties", &c, &r);
    // Not vacuous: with class 7 clearly on top the prototype cues score those voxels otherwise.
    let clear = logits.copy();
    set_tie(&clear, 1.0);
    let c7 = echo_ood_components(&clear, &feats, &protos, &opts).unwrap();
    assert!(
        at(&c.global.ne_tensor(&c7.global)).iter().all(|&d| d == 1),
        "the tie voxels' global cue depends on their class map"
    );

    // 3 and 4 on a synthetic 16 x 16 x 8 frame, 64 channels.
    let (grid, n) = ([16i64, 16, 8], 16 * 16 * 8);
    tch::manual_seed(7);
    let o = (Kind::Float, Device::Cpu);
    let l = Tensor::randn([20, n], o);
    let x = Tensor::randn([64, n], o);
    let cls = |range: std::ops::Range<i64>, k: i64, margin: f64| {
        let _ = l
            .narrow(1, range.start, range.end - range.start)
            .get(k)
            .g_add_scalar_(margin);
    };
    cls(0..900, 0, 6.0); // empty
    for (i, k) in (1..20).enumerate() {
        cls(
            900 + 50 * i as i64..950 + 50 * i as i64,
            k,
            if i % 2 == 0 || k == 12 { 6.0 } else { 1.0 },
        );
    }
    // 3. Ten class-7 voxels whose top two (classes 3 and 7, the rest -30) sit at the released
    //    threshold: the first logit gap, in float32 steps from 0.20066, where the released step
    //    finds them unsure and the project's gap rule confident. Their features are far from
    //    the class's others, so the local prototype of class 7 depends on the rule.
    let start = 0.20066f32.to_bits();
    let cand = Tensor::from_slice(
        &(0..4000u32)
            .map(|i| f32::from_bits(start + i))
            .collect::<Vec<_>>(),
    );
    let probe = Tensor::full([20, 4000], -30.0, o);
    let _ = probe.get(3).fill_(0.0);
    probe.get(7).copy_(&cand);
    let pd = decisions(&probe);
    let pick = ids(&pd
        .confident
        .logical_not()
        .logical_and(&pd.project_confident)
        .nonzero()
        .reshape([-1]));
    assert!(
        !pick.is_empty(),
        "no logit gap at the threshold where the two confidence rules differ"
    );
    let gap = cand.double_value(&[pick[0]]);
    let border: Vec<i64> = (1500..1510).collect();
    for &v in &border {
        let _ = l.narrow(1, v, 1).fill_(-30.0);
        let _ = l.get(3).get(v).fill_(0.0);
        let _ = l.get(7).get(v).fill_(gap);
        let _ = x.narrow(1, v, 1).fill_(5.0);
    }
    // 4. The features of every class-12 voxel at 1e-5 of the others: its local prototype and
    //    voxel norms are below 1e-4, their product below 1e-8.
    let dec = decisions(&l);
    let is12 = dec.pred_sm.eq(12);
    let x = &x * Tensor::ones([n], o).masked_fill(&is12, 1e-5);
    let b = Tensor::from_slice(&border);
    assert!(
        ids(&dec.pred_sm.index_select(0, &b))
            .iter()
            .all(|&k| k == 7)
    );
    assert_eq!(
        count(&dec.confident.index_select(0, &b)),
        0,
        "released: the border voxels are unsure"
    );
    assert_eq!(
        count(&dec.project_confident.index_select(0, &b)),
        10,
        "project's rule: confident"
    );
    let logits3 = l.view([20, grid[0], grid[1], grid[2]]);
    let feats3 = x.view([64, grid[0], grid[1], grid[2]]);
    let protos3 = Tensor::randn([19, 64], o);
    let r = reference_echo(&tmp.path().join("synthetic"), &logits3, &feats3, &protos3);
    let c = echo_ood_components(&logits3, &feats3, &protos3, &opts).unwrap();
    assert_echo_equal("confidence threshold and small norms", &c, &r);
    // Not vacuous: the project's normalisation (its own rules throughout) scores class 7 with
    // the border voxels in its prototype, and class 12 with the product floor.
    let scene = echo_ood_components(
        &logits3,
        &feats3,
        &protos3,
        &ScoreOptions {
            cue_norm: proood_model::score::CueNorm::Scene,
            ..opts.clone()
        },
    )
    .unwrap();
    let small = x
        .square()
        .sum_dim_intlist(0, false, Kind::Float)
        .sqrt()
        .masked_select(&is12);
    assert!(
        count(&is12) > 40 && small.max().double_value(&[]) < 1e-4,
        "class 12's feature norms"
    );
    let raw_differs = |k: i64| {
        let m = dec.pred_sm.eq(k).view([grid[0], grid[1], grid[2]]);
        let (a, b) = (
            c.local_proto.masked_select(&m),
            scene.local_proto.masked_select(&m),
        );
        // Both are min-max ranges of one class's raw scores; compare their orders.
        max_diff(&a.argsort(0, false), &b.argsort(0, false)) > 0.0
    };
    assert!(
        raw_differs(12),
        "class 12: the cosine floor changes the local prototype cue"
    );
    assert!(
        raw_differs(7),
        "class 7: the confidence rule changes the local prototype cue"
    );
}
