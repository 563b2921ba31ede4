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

/// The fixture's folder: `$PROOOD_RELEASED_FIXTURE`, else a folder under the test target's
/// temporary directory named by a hash of the reference scripts (a changed script makes a new
/// fixture; folders of other hashes are removed).
fn fixture_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("PROOOD_RELEASED_FIXTURE") {
        std::fs::create_dir_all(&d).unwrap();
        return PathBuf::from(d);
    }
    use std::hash::{Hash, Hasher};
    let scripts = reference_dir().join("released_sgn");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&scripts)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "py"))
        .collect();
    names.sort();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for n in &names {
        std::fs::read(n).unwrap().hash(&mut h);
    }
    PTH_TO_SAFETENSORS.hash(&mut h);
    let name = format!("released-head-{:016x}", h.finish());
    let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
    for e in std::fs::read_dir(root).into_iter().flatten().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with("released-head-") && n != name {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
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

/// The project's EchoOOD (as released by default) on the reference's logits, the upsampled
/// reference SDB output and the scoring prototypes, against the reference's released
/// EchoOOD and its three cues.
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
    let agree = pred_lg.eq_tensor(&pred_sm);
    let n_disagree = agree.logical_not().sum(Kind::Int64).int64_value(&[]);
    // The confidence rule: released 1 - (p1 - p2) < 0.9 on the float32 softmax; the project's
    // gap > tau_conf = 0.1 on exp(l1 - lse) - exp(l2 - lse).
    let l = logits.reshape([20, -1]);
    let top2 = l.softmax(0, Kind::Float).topk(2, 0, true, true).0;
    let released_conf = (top2.get(0) - top2.get(1)).neg().g_add_scalar(1.0).lt(0.9);
    let (l1, _) = l.max_dim(0, false);
    let lse = l.logsumexp([0i64].as_slice(), false);
    let l2 = l.topk(2, 0, true, true).0.get(1);
    let ours_conf = ((&l1 - &lse).exp() - (l2 - &lse).exp()).gt(0.1);
    let conf_differ = released_conf
        .ne_tensor(&ours_conf)
        .sum(Kind::Int64)
        .int64_value(&[]);
    eprintln!(
        "{label}: argmax(softmax) != argmax(logits) at {n_disagree} of {} voxels; confidence rules differ at {conf_differ}",
        agree.numel()
    );
    for (name, ours) in [
        ("echo_ood", &c.fused),
        ("echo_global", &c.global),
        ("echo_local_proto", &c.local_proto),
        ("echo_local_logit", &c.local_logit),
    ] {
        let theirs = npy(d, name);
        let all = max_diff(ours, &theirs);
        let on_agree = max_diff(&ours.masked_select(&agree), &theirs.masked_select(&agree));
        eprintln!(
            "{label} {name}: max |diff| {all:.2e} over the grid, {on_agree:.2e} where the class maps agree"
        );
        assert!(
            on_agree <= REL_TOL,
            "{label} {name}: {on_agree:.2e} where the class maps agree"
        );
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

/// Where the project's EchoOOD (default options: `LogitCue::Voxel`, `CueNorm::Released`)
/// still departs from the released step, pinned on inputs that trigger it (the reference
/// frames above do not). When EchoOOD adopts the released rule for these cases, turn each
/// block into an equality.
///
/// 1. A flat cue: the released min-max leaves a cue with max == min unchanged, the project
///    sets it to 0. With all-zero output prototypes the global cue is 1 everywhere, so the
///    released map is 1 everywhere; an all-empty frame gives 1 (released) against 0.
/// 2. Softmax ties: the released prototype cues take argmax(softmax), which ties (first index
///    wins) where the top two logits are within float32 rounding of exp; the project takes
///    argmax(logits) for every cue. Those voxels score against another class, and the fused
///    grid minimum, which every empty voxel takes, can move.
#[test]
fn echo_ood_known_gaps_to_the_released_step() {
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
    let close = |a: &Tensor, b: &Tensor| max_diff(a, b) <= REL_TOL;
    let constant = |t: &Tensor, v: f64| max_diff(t, &t.full_like(v)) == 0.0;

    // 1a. All-zero output prototypes: the global cue is flat.
    let zero = Tensor::zeros([19, 64], (Kind::Float, Device::Cpu));
    let r = reference_echo(&tmp.path().join("zero"), &logits, &feats, &zero);
    let c = echo_ood_components(&logits, &feats, &zero, &opts).unwrap();
    assert!(
        constant(&r["echo_global"], 1.0) && constant(&r["echo_ood"], 1.0),
        "released: flat global cue kept at 1"
    );
    assert!(
        constant(&c.global, 0.0),
        "project: flat global cue set to 0"
    );
    assert!(
        close(&c.local_proto, &r["echo_local_proto"])
            && close(&c.local_logit, &r["echo_local_logit"])
    );
    eprintln!(
        "zero prototypes: released map 1.0 everywhere; ours in [{:.3}, {:.3}]",
        c.fused.min().double_value(&[]),
        c.fused.max().double_value(&[])
    );

    // 1b. Every voxel predicted empty.
    let empty = &logits
        + Tensor::zeros([20, 1, 1, 1], (Kind::Float, Device::Cpu)).index_fill(
            0,
            &Tensor::from_slice(&[0i64]),
            100.0,
        );
    let r = reference_echo(&tmp.path().join("empty"), &empty, &feats, &protos);
    let c = echo_ood_components(&empty, &feats, &protos, &opts).unwrap();
    assert!(
        constant(&r["echo_ood"], 1.0) && constant(&c.fused, 0.0),
        "all empty: released 1, ours 0"
    );

    // 2. Softmax ties at three voxels: classes 3 and 7 at 1e-3 and one ulp above, the rest -5.
    let tie = logits.copy();
    let tie_voxels = [5000i64, 6000, 7000];
    {
        let flat = tie.view([20, -1]);
        for v in tie_voxels {
            let _ = flat.narrow(1, v, 1).fill_(-5.0);
            let _ = flat.get(3).get(v).fill_(1e-3);
            let _ = flat
                .get(7)
                .get(v)
                .fill_(f32::from_bits(1e-3f32.to_bits() + 1) as f64);
        }
    }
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
    assert_eq!(at(&r["pred"]), [7, 7, 7]);
    assert_eq!(
        at(&proood_model::score::predicted_classes(&tie)),
        [7, 7, 7],
        "project: argmax(logits) for every cue"
    );
    assert!(
        close(&c.local_logit, &r["echo_local_logit"]),
        "the logit cue uses argmax(logits) in both"
    );
    let tie_mask = Tensor::zeros([64 * 64 * 32], (Kind::Bool, Device::Cpu))
        .index_fill(0, &Tensor::from_slice(&tie_voxels), 1)
        .view([64, 64, 32]);
    let off = tie_mask.logical_not();
    assert!(
        close(
            &c.global.masked_select(&off),
            &r["echo_global"].masked_select(&off)
        ),
        "global cue differs at the tie voxels only"
    );
    let pred = r["pred"].to_kind(Kind::Int64);
    let classes_3_7 = pred
        .eq(3)
        .logical_or(&pred.eq(7))
        .logical_or(&r["pred_softmax"].to_kind(Kind::Int64).eq(3));
    let elsewhere = classes_3_7.logical_not();
    assert!(
        close(
            &c.local_proto.masked_select(&elsewhere),
            &r["echo_local_proto"].masked_select(&elsewhere)
        ),
        "local prototype cue differs in classes 3 and 7 only"
    );
    let fused_diff = (&c.fused - &r["echo_ood"]).abs().gt(REL_TOL);
    let floor_moved = fused_diff
        .logical_and(&pred.eq(0))
        .sum(Kind::Int64)
        .int64_value(&[]);
    let occupied_moved = fused_diff
        .logical_and(&pred.ne(0))
        .logical_and(&elsewhere)
        .sum(Kind::Int64)
        .int64_value(&[]);
    eprintln!(
        "softmax ties at 3 voxels: fused differs at {floor_moved} empty voxels (floor {:.4} ours, {:.4} released) and {occupied_moved} occupied voxels outside classes 3 and 7",
        c.fused.min().double_value(&[]),
        r["echo_ood"].min().double_value(&[])
    );
    assert_eq!(occupied_moved, 0);
}
