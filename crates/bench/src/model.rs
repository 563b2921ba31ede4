//! `proood bench model`: milliseconds per frame of each model part (lift, refine, backbone
//! with its heads, the EchoOOD score) of `tiny` (the shipped checkpoint) and, with `--full`,
//! `sgn-dense` (random weights; about 40 s a frame on a 2-core CPU) at 1 and 2 libtorch threads,
//! on a synthetic 1226 x 370 frame; the achieved GFLOP/s from the analytic FLOPs of
//! `proood model info` (crates/model summary.rs) against this CPU's measured conv3d
//! throughput (a 3x3x3 C -> C conv3d at 128 x 128 x 16, timed in the same run).

use std::time::Instant;

use proood_model::fixtures::synthetic_frame;
use proood_model::{ModelConfig, ProoodModel, ScoreMethod, ScoreOptions};
use tch::{Device, Kind, Tensor};

use crate::Ctx;
use crate::error::{Result, measurement};
use crate::report::Section;
use crate::stats::{Better, Figure};

const IMAGE_HW: [i64; 2] = [370, 1226];
const PARTS: [&str; 4] = ["lift", "refine", "backbone", "score"];

/// Runs the section.
pub fn run(ctx: &Ctx) -> Result<Section> {
    let reps = if ctx.quick { 1 } else { 3 };
    let threads: &[i32] = &[1, 2];
    let mut sec = Section::new(
        "model",
        "ms per frame of each model part (synthetic 1226x370 frame -> 256x256x32), and GFLOP/s from the analytic FLOPs vs a libtorch conv3d of known FLOPs",
    );
    let channels = if ctx.quick { 32 } else { 64 };
    let mut peak = Vec::new();
    for &t in threads {
        tch::set_num_threads(t);
        peak.push(conv3d_gflops(channels, reps.max(2))?);
    }
    let mut models: Vec<(String, ProoodModel)> = Vec::new();
    if !ctx.model.is_file() {
        return Err(measurement(
            "model",
            format!(
                "checkpoint {} not found: run from the repository root or pass --model",
                ctx.model.display()
            ),
        ));
    }
    models.push(("tiny".into(), ProoodModel::load(&ctx.model, Device::Cpu)?));
    if ctx.full {
        tch::manual_seed(0);
        models.push((
            "sgn-dense".into(),
            ProoodModel::new(&ModelConfig::sgn_dense(), Device::Cpu)?,
        ));
    } else {
        sec.notes
            .push("`sgn-dense` left out (about 40 s a frame here): run with --full".into());
    }
    let frame = synthetic_frame(IMAGE_HW[0], IMAGE_HW[1], 1, Device::Cpu);
    for (name, model) in &models {
        let summary = model.config().summary(IMAGE_HW);
        let groups = summary.by_group();
        let gflop = |gs: &[&str]| {
            groups
                .iter()
                .filter(|g| gs.contains(&g.0))
                .map(|g| g.2)
                .sum::<f64>()
                / 1e9
        };
        let flops = [
            gflop(&["lift"]),
            gflop(&["refine"]),
            gflop(&["backbone", "heads"]),
            0.0,
        ];
        for (ti, &t) in threads.iter().enumerate() {
            tch::set_num_threads(t);
            time_frame(model, &frame)?; // warm-up
            let mut ms: [Vec<f64>; 5] = Default::default();
            for _ in 0..reps {
                let parts = time_frame(model, &frame)?;
                for (i, v) in parts.iter().enumerate() {
                    ms[i].push(v * 1e3);
                }
                ms[4].push(parts.iter().sum::<f64>() * 1e3);
            }
            for (i, part) in PARTS.iter().enumerate() {
                sec.push(
                    part,
                    Figure::new(
                        &format!("{name} {part}, {t} thread(s): time"),
                        "ms/frame",
                        Better::Lower,
                        ms[i].clone(),
                        Some(("whole frame", ms[4].clone())),
                    ),
                );
                if flops[i] > 0.0 {
                    let g: Vec<f64> = ms[i].iter().map(|m| flops[i] / (m / 1e3)).collect();
                    sec.push(
                        part,
                        Figure::new(
                            &format!("{name} {part}, {t} thread(s): achieved ({:.2} GFLOP analytic)", flops[i]),
                            "GFLOP/s",
                            Better::Higher,
                            g,
                            Some((format!("conv3d 3x3x3 {channels}->{channels} at 128x128x16, {t} thread(s)").as_str(), peak[ti].clone())),
                        ),
                    );
                }
            }
            let total: f64 = flops.iter().sum();
            let g: Vec<f64> = ms[4].iter().map(|m| total / (m / 1e3)).collect();
            sec.push(
                "frame",
                Figure::new(
                    &format!("{name} whole frame, {t} thread(s): achieved ({total:.1} GFLOP analytic, score not counted)"),
                    "GFLOP/s",
                    Better::Higher,
                    g,
                    Some((format!("conv3d 3x3x3 {channels}->{channels} at 128x128x16, {t} thread(s)").as_str(), peak[ti].clone())),
                ),
            );
        }
    }
    sec.notes.push(format!(
        "{reps} repetitions after one warm-up; backbone includes its SSC and tail heads; score = EchoOOD on the full label grid (no FLOPs counted: memory-bound)"
    ));
    tch::set_num_threads(1);
    Ok(sec)
}

/// Seconds of lift, refine, backbone (+ heads) and the EchoOOD score of one frame.
fn time_frame(model: &ProoodModel, frame: &proood_model::FrameInputs) -> Result<[f64; 4]> {
    tch::no_grad(|| -> Result<[f64; 4]> {
        let t0 = Instant::now();
        let lift = model.lift().forward(frame)?;
        let t1 = Instant::now();
        let refine = model.refine().forward(&lift, &model.prototypes().view())?;
        let t2 = Instant::now();
        let back = model
            .backbone()
            .forward(&refine, lift.label_hits.as_ref())?;
        let _ = back.logits.sum(Kind::Float).double_value(&[]);
        let t3 = Instant::now();
        let protos = model.prototypes().for_scoring();
        let s = proood_model::score::score(
            ScoreMethod::Echo,
            &back.logits,
            Some(&back.features),
            Some(&protos),
            &ScoreOptions::default(),
        )?;
        let _ = s.sum(Kind::Float).double_value(&[]);
        let t4 = Instant::now();
        Ok([
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t3 - t2).as_secs_f64(),
            (t4 - t3).as_secs_f64(),
        ])
    })
}

/// GFLOP/s of a 3x3x3 conv3d, `c` -> `c` channels at 128 x 128 x 16 (padding 1, no bias),
/// `reps` timed runs after one warm-up, at the current libtorch thread count.
pub fn conv3d_gflops(c: i64, reps: usize) -> Result<Vec<f64>> {
    let flops = 2.0 * 27.0 * (c * c) as f64 * (128 * 128 * 16) as f64;
    tch::no_grad(|| {
        let x = Tensor::f_randn([1, c, 128, 128, 16], (Kind::Float, Device::Cpu))?;
        let w = Tensor::f_randn([c, c, 3, 3, 3], (Kind::Float, Device::Cpu))?;
        let _ = x.f_conv3d(&w, None::<Tensor>, [1, 1, 1], [1, 1, 1], [1, 1, 1], 1)?;
        let mut out = Vec::new();
        for _ in 0..reps {
            let t0 = Instant::now();
            let y = x.f_conv3d(&w, None::<Tensor>, [1, 1, 1], [1, 1, 1], [1, 1, 1], 1)?;
            std::hint::black_box(&y);
            out.push(flops / t0.elapsed().as_secs_f64() / 1e9);
        }
        Ok(out)
    })
}
