//! `proood bench metrics`: the metrics stage's accumulation on full-size 256 x 256 x 32
//! grids, and the whole-run AuROC + three AuPRC_r of `proood-metrics` (bounded memory: per
//! frame radix-sorted runs, k-way merged at the end) against the straightforward
//! implementation of the released evaluation algorithm in [`crate::naive`] (keep every
//! voxel, one global sort, a running count). Both give the same values: every metric is
//! asserted equal within 1e-9, and the values are written to `bench.json` (`extra`).

use std::time::Instant;

use proood_metrics::{
    FrameInput, LabelConfig, OodAccumulator, OodConfig, RunAccumulator, RunConfig, SpillConfig,
    SscConfig,
};
use serde_json::json;

use crate::Ctx;
use crate::data::{metrics_frame, probs_for};
use crate::error::{BenchError, Result};
use crate::naive::{NaiveMetrics, NaiveOod};
use crate::report::Section;
use crate::stats::{Better, Figure};

/// Agreement required between the two implementations.
pub const TOLERANCE: f64 = 1e-9;
const CLASSES: u8 = 20;
const DIMS: [usize; 3] = [256, 256, 32];

/// Runs the section.
pub fn run(ctx: &Ctx) -> Result<Section> {
    let frames = if ctx.quick { 2 } else { 8 };
    let reps = if ctx.quick { 1 } else { 3 };
    let mut sec = Section::new(
        "metrics",
        &format!(
            "metrics accumulation on {frames} full-size {}x{}x{} frames, and the whole-run AuROC + 3 AuPRC_r vs a straightforward global-sort implementation",
            DIMS[0], DIMS[1], DIMS[2]
        ),
    );
    let data: Vec<_> = (0..frames)
        .map(|f| metrics_frame(DIMS, CLASSES, 1000 + f as u64))
        .collect();
    let probs = probs_for(&data[0].pred, CLASSES as usize);
    let ood_config = OodConfig::default();
    let run_config = RunConfig {
        ssc: SscConfig {
            class_names: (0..CLASSES)
                .map(|c| {
                    if c == 0 {
                        "empty".to_owned()
                    } else {
                        format!("class{c}")
                    }
                })
                .collect(),
            tail_classes: vec![2, 3, 4],
            labels: LabelConfig::default(),
        },
        ood: ood_config.clone(),
        ece: true,
    };
    let (mut run_fps, mut ood_fps, mut ours_s, mut naive_s, mut naive_fps) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut last = None;
    for _ in 0..reps {
        // The metrics stage's work: SSC + OOD + ECE per frame.
        let mut acc = RunAccumulator::new(run_config.clone(), SpillConfig::default())?;
        let t0 = Instant::now();
        for (i, d) in data.iter().enumerate() {
            let input = FrameInput {
                dims: DIMS,
                gt: &d.gt,
                pred: &d.pred,
                scores: &d.scores,
                ece: Some(proood_metrics::EceInput::Probs(&probs)),
            };
            acc.add_frame(&format!("00/{i:06}"), input)?;
        }
        run_fps.push(frames as f64 / t0.elapsed().as_secs_f64());
        let whole = acc.finish()?;

        // Whole-run OOD metrics only, ours.
        let t0 = Instant::now();
        let mut ood = OodAccumulator::new(ood_config.clone(), SpillConfig::default())?;
        for (i, d) in data.iter().enumerate() {
            ood.add_frame(&format!("00/{i:06}"), DIMS, &d.gt, &d.scores)?;
        }
        let t_add = t0.elapsed().as_secs_f64();
        let ours = ood.finish()?;
        ours_s.push(t0.elapsed().as_secs_f64());
        ood_fps.push(frames as f64 / t_add);

        // The straightforward implementation.
        let t0 = Instant::now();
        let mut naive = NaiveOod::new(
            &ood_config.radii,
            ood_config.labels.ood_id,
            ood_config.labels.ood_range,
        )?;
        for d in &data {
            naive.add_frame(DIMS, &d.gt, &d.scores)?;
        }
        let reference = naive.finish();
        let t = t0.elapsed().as_secs_f64();
        naive_s.push(t);
        naive_fps.push(frames as f64 / t);

        check(&ours, &reference, &ood_config.radius_names())?;
        check(&whole.ood, &reference, &ood_config.radius_names())?;
        last = Some((ours, reference));
    }
    sec.push(
        "run",
        Figure::new(
            "RunAccumulator.add_frame (SSC + OOD 3 radii + ECE), frames/s",
            "frames/s",
            Better::Higher,
            run_fps,
            Some((
                "straightforward OOD evaluation, whole run",
                naive_fps.clone(),
            )),
        ),
    );
    sec.push(
        "ood",
        Figure::new(
            "OodAccumulator.add_frame alone, frames/s",
            "frames/s",
            Better::Higher,
            ood_fps,
            Some(("straightforward OOD evaluation, whole run", naive_fps)),
        ),
    );
    sec.push(
        "whole",
        Figure::new(
            "whole-run AuROC + 3 AuPRC_r (add every frame + finish)",
            "s",
            Better::Lower,
            ours_s,
            Some((
                "straightforward: keep all, one global sort, running count",
                naive_s,
            )),
        ),
    );
    if let Some((ours, reference)) = last {
        let names = ood_config.radius_names();
        sec.extra = json!({
            "tolerance": TOLERANCE,
            "proood": { "auroc": ours.auroc, "auprc_r_released": ours.auprc_r_released, "auprc_r_standard": ours.auprc_r_standard },
            "reference": {
                "auroc": reference.auroc,
                "auprc_r_released": names.iter().cloned().zip(reference.released.iter().map(|v| json!(v))).collect::<serde_json::Map<_, _>>(),
                "auprc_r_standard": names.iter().cloned().zip(reference.standard.iter().map(|v| json!(v))).collect::<serde_json::Map<_, _>>(),
            },
        });
        sec.notes.push(format!(
            "both implementations agree within {TOLERANCE:e} on AuROC and AuPRC_r (released, standard) at radii {:?} voxels; frames: 55 % empty, 33 % classes, 12 % ignored, planted OOD objects, 30 % of empty voxels tied at 0",
            ood_config.radii
        ));
    }
    sec.notes.push(format!("{reps} repetitions; the straightforward evaluation keeps 8 bytes per voxel of the run (unbounded), the accumulator stays within its 256 MiB budget"));
    Ok(sec)
}

/// Every metric of `ours` against the reference, within [`TOLERANCE`].
pub fn check(
    ours: &proood_metrics::OodMetrics,
    reference: &NaiveMetrics,
    names: &[String],
) -> Result<()> {
    let cmp = |what: String, a: Option<f64>, b: Option<f64>| -> Result<()> {
        match (a, b) {
            (Some(x), Some(y)) if (x - y).abs() <= TOLERANCE => Ok(()),
            (None, None) => Ok(()),
            (x, y) => Err(BenchError::Mismatch {
                what,
                ours: x.unwrap_or(f64::NAN),
                reference: y.unwrap_or(f64::NAN),
                diff: (x.unwrap_or(f64::NAN) - y.unwrap_or(f64::NAN)).abs(),
                tol: TOLERANCE,
            }),
        }
    };
    cmp("AuROC".into(), ours.auroc, reference.auroc)?;
    for (i, n) in names.iter().enumerate() {
        let get = |v: &proood_metrics::NamedValues<Option<f64>>| v.get(n).copied().flatten();
        cmp(
            format!("AuPRC_r {n} m released"),
            get(&ours.auprc_r_released),
            reference.released.get(i).copied().flatten(),
        )?;
        cmp(
            format!("AuPRC_r {n} m standard"),
            get(&ours.auprc_r_standard),
            reference.standard.get(i).copied().flatten(),
        )?;
    }
    Ok(())
}
