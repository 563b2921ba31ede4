//! Times the released refine part (without SGB: its output is given) and the released
//! backbone part (SDB, the x2 upsampling, the SSC header) at full size (half grid
//! 128 x 128 x 16, label grid 256 x 256 x 32, 20 classes) on the CPU.
//!
//! `cargo run --release -p proood-model --example time_released_head [CKPT.safetensors]
//! [--repeats N] [--threads 1,2]`: with a checkpoint of the released keys (20 classes), its
//! prototype buffers decide the gates as in that checkpoint (tail mining on for the released
//! ones); without, the weights are the initial ones and both gates are off. Inputs are random
//! (timings do not depend on the values), about 1 % of the half grid seeds.

use std::time::Instant;

use proood_model::released::{
    LiftOut, ReleasedBackbone, ReleasedConfig, ReleasedRefine, upsample_features,
};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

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

/// Best wall time of `repeats` runs, the CPU time of that run, and the last result.
struct Timing {
    wall: f64,
    cpu: f64,
}

impl std::fmt::Display for Timing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.3} s wall ({:.2} s CPU)", self.wall, self.cpu)
    }
}

fn best_of<T>(repeats: usize, mut f: impl FnMut() -> T) -> (Timing, T) {
    let mut best = Timing {
        wall: f64::MAX,
        cpu: 0.0,
    };
    let mut last = None;
    for _ in 0..repeats {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let r = f();
        let wall = t0.elapsed().as_secs_f64();
        if wall < best.wall {
            best = Timing {
                wall,
                cpu: cpu_seconds() - c0,
            };
        }
        last = Some(r);
    }
    (best, last.expect("at least one repeat"))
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
        .unwrap_or_else(|| vec![2]);
    let ckpt = args.iter().find(|a| a.ends_with(".safetensors")).cloned();

    let cfg = ReleasedConfig::preset("proood-sgn")?;
    let mut vs = VarStore::new(Device::Cpu);
    let refine = ReleasedRefine::new(&vs.root(), &cfg)?;
    let backbone = ReleasedBackbone::new(&vs.root(), &cfg)?;
    match &ckpt {
        Some(p) => {
            vs.load(p)?;
            println!("weights: {p}");
        }
        None => println!("weights: initial values (gates off)"),
    }
    println!(
        "PGSI active: {}, tail mining active: {}",
        refine.pgsi_active(),
        refine.tail_mining_active()
    );

    tch::manual_seed(0);
    let [x, y, z] = cfg.feature_grid();
    let opts = (Kind::Float, Device::Cpu);
    let lift = LiftOut {
        features: Tensor::randn([128, x, y, z], opts),
        occupancy: Tensor::randn([x, y, z], opts) - 2.33,
        guidance: Tensor::randn([8, x, y, z], opts).relu(),
    };
    let seeds = refine.seeds(&lift.occupancy)?;
    let sgb_out = Tensor::randn([seeds.count(), 128], opts);
    println!(
        "seeds: {} of {} half-grid voxels; tail picks k = {}",
        seeds.count(),
        x * y * z,
        refine.tail_count(seeds.count())
    );

    for &t in &threads {
        tch::set_num_threads(t);
        println!("\n## {t} thread(s), best of {repeats}");
        let (s, refined) = best_of(repeats, || {
            refine
                .forward_with_sgb_output(&lift, &sgb_out)
                .expect("refine")
        });
        println!("refine without SGB (seeds, prior MLP, PGSI gate, tail mining): {s}");
        if t == threads[0] {
            let head: Vec<i64> = Vec::try_from(&refined.tail_indices.narrow(
                0,
                0,
                refined.tail_indices.size()[0].min(5),
            ))?;
            println!("  first tail picks ({:?}): {head:?}", cfg.tail_tie_break);
        }
        let (s, sdb) = best_of(repeats, || {
            backbone
                .sdb_features(&refined.features, &lift.guidance)
                .expect("sdb")
        });
        println!("SDB (conv_in, 3 x MPAC, ASPP) [64, {x}, {y}, {z}]: {s}");
        let (s, full) = best_of(repeats, || upsample_features(&sdb, cfg.label_grid));
        println!(
            "upsample x2 trilinear (align_corners) -> {:?}: {s}",
            full.size()
        );
        let (s, _) = best_of(repeats, || backbone.header(&full));
        println!("SSC header (LayerNorm + Linear 64 -> 20 per voxel): {s}");
        let (s, out) = best_of(repeats, || {
            backbone
                .forward(&refined.features, &lift.guidance)
                .expect("backbone")
        });
        println!(
            "ReleasedBackbone::forward (SDB + upsample + header) -> logits {:?}: {s}",
            out.logits.size()
        );
    }
    Ok(())
}
