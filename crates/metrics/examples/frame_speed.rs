//! Speed check of the per-frame path and of `finish` at the SemanticKITTI grid size
//! (256 x 256 x 32 = 2.1 M voxels), on synthetic frames shaped like EchoOOD output: about
//! 70 % of the voxels predicted empty share the grid minimum score, the rest have distinct
//! scores, and each frame has a few inserted OOD objects.
//!
//! Run: `cargo run --release -p proood-metrics --example frame_speed -- [frames] [budget MiB]`

use std::time::Instant;

use proood_metrics::{FrameInput, RunAccumulator, RunConfig, SpillConfig};

const DIMS: [usize; 3] = [256, 256, 32];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(8);
    let budget_mib: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(256);
    let dataset = proood_formats::dataset::Dataset::builtin("synthetic")?;
    let config = RunConfig::for_dataset(&dataset, &[0.8, 1.0, 1.2], false)?;
    let spill = SpillConfig {
        memory_budget_bytes: budget_mib << 20,
        ..SpillConfig::default()
    };
    let mut acc = RunAccumulator::new(config, spill)?;
    let n: usize = DIMS.iter().product();
    let mut state = 0x1234_5678_9abc_def0u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut gt = vec![0u8; n];
    let mut pred = vec![0u8; n];
    let mut scores = vec![0f32; n];
    let mut add_total = 0.0;
    for f in 0..frames {
        for i in 0..n {
            let r = next();
            gt[i] = match r % 100 {
                0..=54 => 0,
                55..=64 => 255,
                _ => 1 + (r >> 8) as u8 % 19,
            };
            let empty = (r >> 20) % 10 < 7;
            pred[i] = if empty { 0 } else { 1 + (r >> 28) as u8 % 19 };
            scores[i] = if empty {
                0.05
            } else {
                ((r >> 32) as u32 as f32) / u32::MAX as f32
            };
        }
        for _ in 0..3 {
            let (x0, y0, z0) = (
                (next() % 240) as usize,
                (next() % 240) as usize,
                (next() % 24) as usize,
            );
            for x in x0..x0 + 10 {
                for y in y0..y0 + 8 {
                    for z in z0..z0 + 6 {
                        gt[(x * DIMS[1] + y) * DIMS[2] + z] = 20;
                    }
                }
            }
        }
        let t = Instant::now();
        let input = FrameInput {
            dims: DIMS,
            gt: &gt,
            pred: &pred,
            scores: &scores,
            ece: None,
        };
        acc.add_frame(&format!("{f:06}"), input)?;
        let dt = t.elapsed().as_secs_f64();
        add_total += dt;
        let st = acc.ood().stats();
        println!(
            "frame {f}: add {:.1} ms, pending {} runs / {:.1} MiB, disk runs {:?}",
            dt * 1e3,
            st.pending_runs,
            st.pending_bytes as f64 / (1 << 20) as f64,
            st.disk_levels
        );
    }
    let t = Instant::now();
    let m = acc.finish()?;
    println!("finish: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    println!(
        "mean add_frame: {:.1} ms over {frames} frames",
        add_total / frames as f64 * 1e3
    );
    println!("{}", proood_metrics::render_markdown(&m));
    Ok(())
}
