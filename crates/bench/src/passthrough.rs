//! `proood bench passthrough --stages S --frame-mib M --frames F`: a pipeline of S stage
//! processes that only move and touch frames (no model): a source writing every byte, S - 2
//! forwarders copying every byte into their output loan, a sink reading every byte, over the
//! runtime's shared-memory edges (depth 2). Reports frames/s, GB/s (frame bytes delivered)
//! and the time from starting the first process to the first frame at the sink, so the
//! runtime can be compared with other dataflow frameworks on the same work.
//!
//! Baseline: the same touches of every frame done one after another in one thread of this
//! process (fill, S - 2 copies, read), i.e. the work without processes or transport; a ratio
//! above 1 is the parallelism the pipeline gained.

use std::time::Instant;

use crate::Ctx;
use crate::chain::{ChainSpec, run_chain};
use crate::error::{BenchError, Result};
use crate::report::Section;
use crate::stats::{Better, Figure};

/// Settings of the pass-through pipeline.
#[derive(Clone, Debug)]
pub struct PassthroughSpec {
    /// Processes, >= 2.
    pub stages: usize,
    /// MiB per frame.
    pub frame_mib: u64,
    /// Frames per run.
    pub frames: u64,
}

/// Runs the section.
pub fn run(ctx: &Ctx, spec: &PassthroughSpec) -> Result<Section> {
    if spec.frames < 8 {
        return Err(BenchError::Option {
            option: "--frames".into(),
            problem: format!("{} < 8 (steady state needs a few frames)", spec.frames),
        });
    }
    let mut sec = Section::new(
        "passthrough",
        &format!(
            "{} stage processes (source, {} forwarders, sink) moving and touching {} MiB frames, {} frames, depth 2, vs the same touches sequentially in one thread",
            spec.stages,
            spec.stages.saturating_sub(2),
            spec.frame_mib,
            spec.frames
        ),
    );
    let reps = if ctx.quick { 1 } else { 3 };
    let bytes = spec.frame_mib << 20;
    let (mut fps, mut gbs, mut first, mut seq_fps, mut seq_gbs, mut lat) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for rep in 0..reps {
        let r = run_chain(
            &ctx.exe,
            &ctx.work,
            &ChainSpec {
                stages: spec.stages,
                bytes,
                frames: spec.frames,
                depth: 2,
            },
            &format!("p{rep}"),
        )?;
        let skip = 2 * spec.stages;
        if let Some(f) = r.steady_fps(skip) {
            fps.push(f);
            gbs.push(f * bytes as f64 / 1e9);
        }
        if let Some(s) = r.first_frame_s() {
            first.push(s * 1e3);
        }
        if let Some(s) = crate::stats::Summary::of(&r.latencies_s(skip)) {
            lat.push(s.median * 1e3);
        }
        let s = sequential_fps(spec.stages, bytes as usize, spec.frames.min(32) as usize);
        seq_fps.push(s);
        seq_gbs.push(s * bytes as f64 / 1e9);
    }
    sec.push(
        "fps",
        Figure::new(
            "frames/s (steady state)",
            "frames/s",
            Better::Higher,
            fps,
            Some(("same touches, one thread", seq_fps)),
        ),
    );
    sec.push(
        "gbs",
        Figure::new(
            "frame bytes delivered",
            "GB/s",
            Better::Higher,
            gbs,
            Some(("same touches, one thread", seq_gbs)),
        ),
    );
    sec.push(
        "first",
        Figure::new(
            "start of first process -> first frame at the sink",
            "ms",
            Better::Lower,
            first,
            None,
        ),
    );
    sec.push(
        "latency",
        Figure::new(
            "per-frame latency, source write -> sink read (median)",
            "ms",
            Better::Lower,
            lat,
            None,
        ),
    );
    sec.notes.push(format!(
        "{reps} repetitions; steady state leaves out the first {} frames",
        2 * spec.stages
    ));
    Ok(sec)
}

/// Frames/s of the chain's touches done sequentially in this thread: fill, `stages - 2`
/// copies, read-and-check, over `frames` frames (buffers pre-faulted).
pub fn sequential_fps(stages: usize, bytes: usize, frames: usize) -> f64 {
    let mut bufs: Vec<Vec<u8>> = (0..stages.max(2) - 1).map(|_| vec![0u8; bytes]).collect();
    let t0 = Instant::now();
    let mut ok = true;
    for f in 0..frames.max(1) {
        bufs[0].fill(f as u8);
        for i in 1..bufs.len() {
            let (a, b) = bufs.split_at_mut(i);
            b[0].copy_from_slice(&a[i - 1]);
        }
        ok &= crate::child::bytes_equal(std::hint::black_box(&bufs[bufs.len() - 1]), f as u8);
    }
    std::hint::black_box(ok);
    frames.max(1) as f64 / t0.elapsed().as_secs_f64()
}
