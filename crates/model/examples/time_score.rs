//! Times `score_frame` with EchoOOD at full size (label grid 256 x 256 x 32, 20 classes, 64
//! feature channels) on the CPU, and the memory it takes on top of its inputs.
//!
//! `cargo run --release -p proood-model --example time_score [--repeats N] [--threads 1,2]
//! [--channels C] [--demo]`: `--demo` scores with `ScoreOptions::demo()`'s EchoOOD form (the
//! paper's logit cue; its product rules, which need depth points and the seen space, stay
//! off), else with the default options (EchoOOD as released). Inputs are random (timings do
//! not depend on the values) with about 80 % of the voxels predicted empty.
//!
//! Memory: the process's peak resident set (VmHWM) over its resident set with the inputs
//! made, i.e. what scoring adds at its peak (libtorch returns tensors this large to the
//! system when they are freed). Printed beside wall and CPU time because the measuring
//! machine may be shared.

use std::time::Instant;

use proood_model::ScoreOptions;
use proood_model::score::{ScoreInputs, score_frame};
use tch::{Device, Kind, Tensor};

/// Process CPU time (user + system) in seconds, from /proc/self/stat (10 ms resolution); 0 when
/// unavailable.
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

/// A field of /proc/self/status in MiB (`VmRSS`, `VmHWM`); 0 when unavailable.
fn status_mib(field: &str) -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with(field))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(0.0, |kib| kib / 1024.0)
}

/// Resets VmHWM to the current resident set (Linux: "5" into /proc/self/clear_refs).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let repeats: usize = value("--repeats").and_then(|v| v.parse().ok()).unwrap_or(3);
    let threads: Vec<i32> = value("--threads")
        .map(|v| v.split(',').filter_map(|t| t.parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2]);
    let channels: i64 = value("--channels")
        .and_then(|v| v.parse().ok())
        .unwrap_or(64);
    let opts = if args.iter().any(|a| a == "--demo") {
        ScoreOptions {
            logit_cue: ScoreOptions::demo().logit_cue,
            ..ScoreOptions::default()
        }
    } else {
        ScoreOptions::default()
    };
    let (k, grid) = (20i64, [256i64, 256, 32]);

    tch::manual_seed(0);
    let o = (Kind::Float, Device::Cpu);
    let empty_bias =
        Tensor::zeros([k, 1, 1, 1], o).index_fill(0, &Tensor::from_slice(&[0i64]), 2.6);
    let logits = Tensor::randn([k, grid[0], grid[1], grid[2]], o) + empty_bias;
    let features = Tensor::randn([channels, grid[0], grid[1], grid[2]], o);
    let prototypes = Tensor::randn([k - 1, channels], o);
    let empty_share = logits
        .argmax(0, false)
        .eq(0)
        .to_kind(Kind::Float)
        .mean(Kind::Float)
        .double_value(&[]);
    let inputs = ScoreInputs {
        logits: &logits,
        classes: None,
        features: Some(&features),
        prototypes: Some(&prototypes),
        hits: None,
        seen: None,
        voxel_size: 0.2,
    };
    println!(
        "score_frame, methods [echo], logit cue {}, cue norm {}: logits [{k}, {}, {}, {}], features [{channels}, ...], {:.1} % predicted empty",
        opts.logit_cue.name(),
        opts.cue_norm.name(),
        grid[0],
        grid[1],
        grid[2],
        100.0 * empty_share
    );

    for &t in &threads {
        tch::set_num_threads(t);
        let mut best = (f64::MAX, 0.0);
        let mut peak = 0.0f64;
        for _ in 0..repeats {
            reset_peak();
            let rss0 = status_mib("VmRSS:");
            let (t0, c0) = (Instant::now(), cpu_seconds());
            let scored = score_frame(&inputs, &opts)?;
            let wall = t0.elapsed().as_secs_f64();
            let cpu = cpu_seconds() - c0;
            peak = peak.max(status_mib("VmHWM:") - rss0);
            drop(scored);
            if wall < best.0 {
                best = (wall, cpu);
            }
        }
        println!(
            "{t} thread(s), best of {repeats}: {:.3} s wall ({:.2} s CPU); peak memory over the inputs {:.0} MiB",
            best.0, best.1, peak
        );
    }
    Ok(())
}
