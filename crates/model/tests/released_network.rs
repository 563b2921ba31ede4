//! The golden test of the released network: a seeded checkpoint in the released (mmcv)
//! format, read by the reader `proood model import` runs and imported by
//! [`released::import`], its three parts built from the imported file by their key prefixes
//! (as the lift, refine and backbone stages build them), one frame forward, then EchoOOD
//! with the run's default score options (as the score stage scores) -- against the
//! plain-PyTorch statement of the released forward (`scripts/reference/released_sgn/`) on the
//! same frame: SSC logits within 1e-4 of their largest magnitude, the EchoOOD map within
//! 1e-4, the predicted classes equal but for near-ties.
//!
//! The small variant (`proood-sgn-small`: every weight shape of the released checkpoint, a
//! 64 x 64 x 32 label grid) runs in the suite; the full-size one (256 x 256 x 32, the
//! released crop) is `#[ignore]`d: `cargo test --release -p proood-model --test
//! released_network -- --ignored` (about 3 minutes on two cores, most of it the reference).

mod common;

use std::path::Path;

use common::released::{self as fixture, npy, read_calib};
use proood_model::released::checkpoint::prefixes;
use proood_model::released::{
    self, BackboneOut, LiftInputs, LoadedReleased, ReleasedBackbone, ReleasedCheckpoint,
    ReleasedConfig, ReleasedLift, ReleasedPrototypeModule, ReleasedRefine, Source,
    scoring_prototypes, upsample_features,
};
use proood_model::score::{ScoreInputs, score_frame};
use proood_model::{Precision, ScoreMethod, ScoreOptions};
use tch::{Device, Kind, Tensor};

/// SSC logits: largest difference over the reference's largest magnitude.
const LOGITS_REL_TOL: f64 = 1e-4;
/// EchoOOD map (in [0, 1]): largest absolute difference.
const ECHO_TOL: f64 = 1e-4;
/// The predicted class may differ only where the reference's top two logits are this close.
const ARGMAX_NEAR_TIE: f64 = 1e-4;
/// bf16 against float32, each part on the float32 part's inputs: mean absolute difference
/// over mean magnitude of its outputs.
const BF16_MEAN_REL_TOL: f64 = 0.03;
/// bf16 against float32: share of voxels whose predicted class (and seed state) is the same.
const BF16_MIN_AGREEMENT: f64 = 0.99;
/// bf16 against float32: mean absolute difference of the EchoOOD map (in [0, 1]).
const BF16_ECHO_MEAN_TOL: f64 = 0.01;

/// What one forward gives.
struct Forward {
    logits: Tensor,
    echo: Tensor,
    classes: Tensor,
}

/// Imports `raw` (read_pth.py's output) with the preset `preset` into `dir`, then runs the
/// frame through the parts built from the imported file and scores it.
fn import_and_run(raw: &Path, preset: &str, dir: &Path, inputs: &LiftInputs<'_>) -> Forward {
    let cfg = ReleasedConfig::preset(preset).unwrap();
    let ck = import_into(raw, &cfg, dir);
    let (lift, refine, backbone) = model_parts(&ck, Precision::Fp32);
    let output = scoring_part(&ck);
    let lifted = lift.forward(inputs).unwrap();
    let refined = refine.forward(&lifted).unwrap();
    let out = backbone
        .forward(&refined.features, &lifted.guidance)
        .unwrap();
    let (classes, echo) = echo_ood(&out, &output, cfg.label_grid, cfg.voxel_size);
    Forward {
        logits: out.logits,
        echo,
        classes,
    }
}

/// The lift, refine and backbone parts of `ck`, built by their key prefixes (as the stages
/// build them) and computing in `precision`.
fn model_parts(
    ck: &ReleasedCheckpoint,
    precision: Precision,
) -> (
    LoadedReleased<ReleasedLift>,
    LoadedReleased<ReleasedRefine>,
    LoadedReleased<ReleasedBackbone>,
) {
    let dev = Device::Cpu;
    let parts = (
        ck.build(dev, prefixes::LIFT, ReleasedLift::new)
            .unwrap()
            .at_precision(precision),
        ck.build(dev, prefixes::REFINE, ReleasedRefine::new)
            .unwrap()
            .at_precision(precision),
        ck.build(dev, prefixes::BACKBONE, ReleasedBackbone::new)
            .unwrap()
            .at_precision(precision),
    );
    for kind in [parts.0.kind(), parts.1.kind(), parts.2.kind()] {
        assert_eq!(kind, precision.kind(), "the parts compute in {precision}");
    }
    parts
}

/// The output prototype module of `ck` (what the score stage reads).
fn scoring_part(ck: &ReleasedCheckpoint) -> LoadedReleased<ReleasedPrototypeModule> {
    ck.build(Device::Cpu, prefixes::SCORING, |p, c| {
        Ok(ReleasedPrototypeModule::output(p, c))
    })
    .unwrap()
}

/// Imports `raw` (read_pth.py's output) as `cfg` into `dir` and reads the imported file.
fn import_into(raw: &Path, cfg: &ReleasedConfig, dir: &Path) -> ReleasedCheckpoint {
    let imported = dir.join("imported.safetensors");
    let source = Source {
        file: "ckpt.pth".into(),
        sha256: "0".repeat(64),
        meta: String::new(),
    };
    let inference = released::inference_tensors(cfg).unwrap();
    released::import(raw, cfg, &inference, &source, &imported).unwrap();
    let ck = ReleasedCheckpoint::read(&imported).unwrap();
    assert_eq!(ck.config(), cfg, "the imported file keeps its config");
    ck
}

/// The predicted classes and the EchoOOD map of a backbone output, with the run's default
/// score options (as the score stage scores).
fn echo_ood(
    out: &BackboneOut,
    output_prototypes: &ReleasedPrototypeModule,
    label_grid: [i64; 3],
    voxel_size: f64,
) -> (Tensor, Tensor) {
    let features = upsample_features(&out.features, label_grid);
    let prototypes = scoring_prototypes(output_prototypes);
    let opts = ScoreOptions::default();
    assert_eq!(opts.methods, vec![ScoreMethod::Echo]);
    let scored = score_frame(
        &ScoreInputs {
            logits: &out.logits,
            classes: None,
            features: Some(&features),
            prototypes: Some(&prototypes),
            hits: None,
            seen: None,
            voxel_size,
        },
        &opts,
    )
    .unwrap();
    (scored.classes, scored.scores[0].1.shallow_clone())
}

/// Asserts the forward against the reference dump `dump`.
fn check_against(ours: &Forward, dump: &Path, label: &str) {
    let want = npy(dump, "ssc_logits").to_kind(Kind::Double);
    let got = ours.logits.to_kind(Kind::Double);
    assert_eq!(got.size(), want.size(), "{label}: logits shape");
    let diff = (&got - &want).abs().max().double_value(&[]);
    let scale = want.abs().max().double_value(&[]);
    let rel = diff / scale;
    println!(
        "{label}: SSC logits max |diff| {diff:.3e} of max |ref| {scale:.3e} (relative {rel:.3e})"
    );
    assert!(
        rel <= LOGITS_REL_TOL,
        "{label}: SSC logits differ by {rel:.3e} relative (tolerance {LOGITS_REL_TOL:e})"
    );

    // Predicted classes: equal wherever the reference's top two logits are apart.
    let top2 = want.topk(2, 0, true, true).0;
    let gap = top2.get(0) - top2.get(1);
    let reference_pred = want.argmax(0, false);
    let differ = ours.classes.ne_tensor(&reference_pred);
    let n_differ = differ.sum(Kind::Int64).int64_value(&[]);
    let clear = differ
        .logical_and(&gap.gt(ARGMAX_NEAR_TIE))
        .sum(Kind::Int64)
        .int64_value(&[]);
    println!(
        "{label}: {n_differ} of {} predicted classes differ, {clear} of them not near-ties",
        reference_pred.numel()
    );
    assert_eq!(
        clear, 0,
        "{label}: {clear} voxels predict another class away from a near-tie"
    );

    let want_echo = npy(dump, "echo_ood").to_kind(Kind::Double);
    let got_echo = ours.echo.to_kind(Kind::Double);
    assert_eq!(got_echo.size(), want_echo.size(), "{label}: EchoOOD shape");
    let echo_diff = (&got_echo - &want_echo).abs().max().double_value(&[]);
    println!("{label}: EchoOOD max |diff| {echo_diff:.3e}");
    assert!(
        echo_diff <= ECHO_TOL,
        "{label}: EchoOOD differs by {echo_diff:.3e} (tolerance {ECHO_TOL:e})"
    );
}

fn frame_inputs<'a>(image: &'a Tensor, depth: &'a Tensor, calib: &Path) -> LiftInputs<'a> {
    LiftInputs {
        image,
        depth: Some(depth),
        points: None,
        calib: read_calib(calib),
    }
}

/// uint8 [H, W, 3] `.npy` -> [3, H, W].
fn image_chw(path: &Path) -> Tensor {
    Tensor::read_npy(path)
        .unwrap()
        .permute([2, 0, 1])
        .contiguous()
}

#[test]
fn imported_checkpoint_forward_equals_the_released_forward() {
    tch::set_num_threads(1);
    let fx = fixture::small();
    let dir = tempfile::tempdir().unwrap();
    let image = image_chw(&fx.image);
    let depth = Tensor::read_npy(&fx.depth).unwrap();
    let ours = import_and_run(
        &fx.raw,
        "proood-sgn-small",
        dir.path(),
        &frame_inputs(&image, &depth, &fx.calib),
    );
    check_against(&ours, &fx.dump, "small");
}

#[test]
#[ignore = "full size: about 3 minutes on two cores (run with --ignored)"]
fn full_size_imported_checkpoint_forward_equals_the_released_forward() {
    let fx = fixture::make("full", &["--skip-large"]);
    let work = tempfile::tempdir().unwrap();
    let image = image_chw(&fx.image);
    let depth = Tensor::read_npy(&fx.depth).unwrap();
    let ours = import_and_run(
        &fx.raw,
        "proood-sgn",
        work.path(),
        &frame_inputs(&image, &depth, &fx.calib),
    );
    check_against(&ours, &fx.dump, "full");
}

/// Mean |a - b| over mean |b|.
fn mean_rel(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(
        a.kind(),
        Kind::Float,
        "outputs are float32 at any precision"
    );
    let d = (a - b).abs().mean(Kind::Double).double_value(&[]);
    d / b.abs().mean(Kind::Double).double_value(&[])
}

/// Share of equal elements.
fn agreement(a: &Tensor, b: &Tensor) -> f64 {
    a.eq_tensor(b)
        .to_kind(Kind::Double)
        .mean(Kind::Double)
        .double_value(&[])
}

/// Each part at bf16 (weights and activations cast inside the part, float32 out) on the
/// float32 part's inputs, against the float32 part.
///
/// The image branch's outputs are not held to the bound: the seeded ResNet-50 is
/// ill-conditioned (its batch norms are calibrated on one synthetic frame, so they divide by
/// tiny spreads), and rounding its weights to bf16 alone, computing in float32, moves its
/// features by about 20 % on average. The depth branch, refine and backbone parts are
/// well-conditioned and are held to it.
#[test]
fn bf16_parts_stay_close_to_float32() {
    tch::set_num_threads(1);
    let fx = fixture::small();
    let dir = tempfile::tempdir().unwrap();
    let cfg = ReleasedConfig::preset("proood-sgn-small").unwrap();
    let ck = import_into(&fx.raw, &cfg, dir.path());
    let image = image_chw(&fx.image);
    let depth = Tensor::read_npy(&fx.depth).unwrap();
    let inputs = frame_inputs(&image, &depth, &fx.calib);
    let (lift32, refine32, backbone32) = model_parts(&ck, Precision::Fp32);
    let (lift16, refine16, backbone16) = model_parts(&ck, Precision::Bf16);
    let output = scoring_part(&ck);

    let l32 = lift32.forward(&inputs).unwrap();
    let l16 = lift16.forward(&inputs).unwrap();
    let occupancy = mean_rel(&l16.occupancy, &l32.occupancy);
    let guidance = mean_rel(&l16.guidance, &l32.guidance);
    let seeds = agreement(&l16.occupancy.gt(0.0), &l32.occupancy.gt(0.0));
    let image = mean_rel(&l16.features, &l32.features);

    let r32 = refine32.forward(&l32).unwrap();
    let r16 = refine16.forward(&l32).unwrap();
    let refined = mean_rel(&r16.features, &r32.features);
    assert!(
        r16.tail_indices.equal(&r32.tail_indices),
        "tail mining picks other voxels at bf16"
    );

    let b32 = backbone32.forward(&r32.features, &l32.guidance).unwrap();
    let b16 = backbone16.forward(&r32.features, &l32.guidance).unwrap();
    let logits = mean_rel(&b16.logits, &b32.logits);
    let sdb = mean_rel(&b16.features, &b32.features);
    let (classes32, echo32) = echo_ood(&b32, &output, cfg.label_grid, cfg.voxel_size);
    let (classes16, echo16) = echo_ood(&b16, &output, cfg.label_grid, cfg.voxel_size);
    let classes = agreement(&classes16, &classes32);
    let echo = (&echo16 - &echo32)
        .abs()
        .mean(Kind::Double)
        .double_value(&[]);
    println!(
        "bf16 vs fp32 (mean |diff| / mean |fp32|): lift occupancy {occupancy:.2e}, guidance \
         {guidance:.2e}, seeds agree {:.3} %, image features {image:.2e} (not bounded); refine \
         {refined:.2e}; backbone SDB {sdb:.2e}, logits {logits:.2e}, classes agree {:.3} %, \
         EchoOOD mean |diff| {echo:.2e}",
        100.0 * seeds,
        100.0 * classes
    );
    for (what, v) in [
        ("lift occupancy", occupancy),
        ("lift guidance", guidance),
        ("refine features", refined),
        ("backbone SDB features", sdb),
        ("backbone logits", logits),
    ] {
        assert!(
            v > 0.0,
            "{what}: bit-equal to float32, so nothing ran in bf16"
        );
        assert!(
            v <= BF16_MEAN_REL_TOL,
            "{what}: bf16 differs by {v:.3e} (mean relative)"
        );
    }
    assert!(image > 0.0, "image features: bit-equal to float32");
    assert!(
        seeds >= BF16_MIN_AGREEMENT,
        "seed masks agree on {seeds:.4}"
    );
    assert!(
        classes >= BF16_MIN_AGREEMENT,
        "classes agree on {classes:.4}"
    );
    assert!(
        echo <= BF16_ECHO_MEAN_TOL,
        "EchoOOD differs by {echo:.3e} on average"
    );
}
