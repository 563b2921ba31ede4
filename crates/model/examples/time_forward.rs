//! Times one inference frame (image 1226 x 370 -> 256 x 256 x 32) of the `tiny` and `sgn-dense`
//! presets on the CPU with 1 and 2 intra-op threads, per part, and prints the analytic
//! parameter / FLOP summary. Run: `cargo run --release -p proood-model --example time_forward
//! [tiny|sgn|both] [repeats] [--threads 1,2] [--no-scores] [--cuda]`.

use std::time::Instant;

use proood_model::fixtures::synthetic_frame;
use proood_model::{ModelConfig, ProoodModel};
use tch::Device;

/// Process CPU time (user + system) in seconds, from /proc/self/stat (10 ms resolution); 0 when
/// unavailable. Reported beside wall time because the measuring machine may be shared.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let Some(rest) = stat.rsplit(')').next() else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("both");
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let device = if args.iter().any(|a| a == "--cuda") {
        Device::Cuda(0)
    } else {
        Device::Cpu
    };
    let presets: Vec<ModelConfig> = match which {
        "tiny" => vec![ModelConfig::tiny()],
        "sgn-dense" => vec![ModelConfig::sgn_dense()],
        _ => vec![ModelConfig::tiny(), ModelConfig::sgn_dense()],
    };
    let threads: Vec<i32> = match args.iter().position(|a| a == "--threads") {
        Some(i) => args
            .get(i + 1)
            .map(|v| v.split(',').filter_map(|t| t.parse().ok()).collect())
            .unwrap_or_default(),
        None if device == Device::Cpu => vec![1, 2],
        None => vec![2],
    };
    let no_scores = args.iter().any(|a| a == "--no-scores");
    for cfg in presets {
        println!("{}", cfg.summary([370, 1226]).to_markdown());
        tch::manual_seed(0);
        let model = ProoodModel::new(&cfg, device)?;
        let frame = synthetic_frame(370, 1226, 1, device);
        for &t in &threads {
            tch::set_num_threads(t);
            let _ = model.forward(&frame)?; // warm-up
            let mut best = [f64::MAX; 4];
            let mut best_cpu = f64::MAX;
            for _ in 0..repeats {
                let c0 = cpu_seconds();
                let t0 = Instant::now();
                let (lift, refine, back) = tch::no_grad(|| -> proood_model::Result<_> {
                    let lift = model.lift().forward(&frame)?;
                    let t1 = Instant::now();
                    let refine = model.refine().forward(&lift, &model.prototypes().view())?;
                    let t2 = Instant::now();
                    let back = model
                        .backbone()
                        .forward(&refine, lift.label_hits.as_ref())?;
                    let _ = back.logits.sum(tch::Kind::Float).double_value(&[]);
                    let t3 = Instant::now();
                    Ok((
                        (t1 - t0).as_secs_f64(),
                        (t2 - t1).as_secs_f64(),
                        (t3 - t2).as_secs_f64(),
                    ))
                })?;
                let total = lift + refine + back;
                best_cpu = best_cpu.min(cpu_seconds() - c0);
                for (b, v) in best.iter_mut().zip([lift, refine, back, total]) {
                    *b = b.min(v);
                }
            }
            println!(
                "{} on {:?}, {} thread(s): best of {}: lift {:.1} ms, refine {:.1} ms, backbone+heads {:.1} ms, total {:.1} ms wall ({:.0} ms CPU)",
                cfg.name,
                device,
                t,
                repeats,
                best[0] * 1e3,
                best[1] * 1e3,
                best[2] * 1e3,
                best[3] * 1e3,
                best_cpu * 1e3
            );
            if no_scores {
                continue;
            }
            // Scoring cost on the full label grid (a separate stage in the pipeline).
            let out = model.forward(&frame)?;
            let protos = model.prototypes().for_scoring();
            let opts = proood_model::ScoreOptions::default();
            for method in [
                proood_model::ScoreMethod::Echo,
                proood_model::ScoreMethod::Ass,
                proood_model::ScoreMethod::Energy,
            ] {
                let mut best_s = f64::MAX;
                for _ in 0..repeats.min(2) {
                    let t0 = Instant::now();
                    let s = tch::no_grad(|| {
                        proood_model::score::score(
                            method,
                            &out.backbone.logits,
                            Some(&out.backbone.features),
                            Some(&protos),
                            &opts,
                        )
                    })?;
                    let _ = s.sum(tch::Kind::Float).double_value(&[]);
                    best_s = best_s.min(t0.elapsed().as_secs_f64());
                }
                println!("  score {method}: {:.1} ms", best_s * 1e3);
            }
        }
    }
    Ok(())
}
