//! `proood bench transport`: one message through iceoryx2 shared memory between two
//! processes (the runtime's publisher/subscriber with its ready handshake and credits; the
//! producer writes every byte, the consumer reads every byte) against a plain in-process
//! memcpy of the same number of bytes, for 1, 16 and 128 MiB messages.
//!
//! - throughput: depth 2 (producer and consumer overlap), steady state at the consumer
//!   (the first depth + 1 frames, which first touch each shared-memory chunk, left out);
//! - latency: depth 1 (no queueing), from the producer starting to write a message to the
//!   consumer having read all of it; the memcpy baseline's latency is one copy.

use std::time::Instant;

use crate::Ctx;
use crate::chain::{ChainSpec, run_chain};
use crate::error::Result;
use crate::report::Section;
use crate::stats::{Better, Figure};

/// Runs the section.
pub fn run(ctx: &Ctx) -> Result<Section> {
    let mut sec = Section::new(
        "transport",
        "one message between two processes over iceoryx2 shared memory (write every byte, read every byte) vs an in-process memcpy of the same bytes",
    );
    let sizes: &[u64] = if ctx.quick { &[1, 16] } else { &[1, 16, 128] };
    let reps = if ctx.quick { 2 } else { 5 };
    let total: u64 = if ctx.quick { 256 << 20 } else { 2 << 30 };
    for &mib in sizes {
        let bytes = mib << 20;
        let frames = (total / bytes).clamp(8, 2000);
        let lat_frames = if ctx.quick { 4 } else { 10 };
        let (mut shm_gbs, mut shm_lat, mut cp_gbs, mut cp_lat) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for rep in 0..reps {
            let t = run_chain(
                &ctx.exe,
                &ctx.work,
                &ChainSpec {
                    stages: 2,
                    bytes,
                    frames,
                    depth: 2,
                },
                &format!("t{mib}-{rep}"),
            )?;
            if let Some(fps) = t.steady_fps(3) {
                shm_gbs.push(fps * bytes as f64 / 1e9);
            }
            let l = run_chain(
                &ctx.exe,
                &ctx.work,
                &ChainSpec {
                    stages: 2,
                    bytes,
                    frames: lat_frames,
                    depth: 1,
                },
                &format!("l{mib}-{rep}"),
            )?;
            if let Some(s) = crate::stats::Summary::of(&l.latencies_s(1)) {
                shm_lat.push(s.median * 1e3);
            }
            let (gbs, lat) = memcpy(bytes as usize, frames.min(64) as usize);
            cp_gbs.push(gbs);
            cp_lat.push(lat * 1e3);
        }
        let f = Figure::new(
            &format!("shm 2 processes, {mib} MiB: throughput"),
            "GB/s",
            Better::Higher,
            shm_gbs,
            Some(("in-process memcpy", cp_gbs)),
        );
        sec.push("throughput", f);
        let f = Figure::new(
            &format!("shm 2 processes, {mib} MiB: latency"),
            "ms",
            Better::Lower,
            shm_lat,
            Some(("one in-process memcpy", cp_lat)),
        );
        sec.push("latency", f);
        sec.notes.push(format!("{mib} MiB: {frames} frames per throughput run, {lat_frames} per latency run, {reps} repetitions"));
    }
    sec.notes.push(
        "shm moves no bytes itself (the producer writes into the loan, the consumer reads in place): the 2-process figure is one write pass + one read pass on two cores, the memcpy one read + one write on one core".into(),
    );
    Ok(sec)
}

/// GB/s and seconds per copy (median) of `copies` memcpys of `bytes` between two pre-faulted
/// buffers.
pub fn memcpy(bytes: usize, copies: usize) -> (f64, f64) {
    let src = vec![1u8; bytes];
    let mut dst = vec![0u8; bytes];
    dst.copy_from_slice(&src);
    let mut times = Vec::with_capacity(copies);
    for _ in 0..copies.max(1) {
        let t0 = Instant::now();
        dst.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&mut dst);
        times.push(t0.elapsed().as_secs_f64());
    }
    let total: f64 = times.iter().sum();
    let med = crate::stats::Summary::of(&times).map_or(total, |s| s.median);
    (bytes as f64 * times.len() as f64 / total / 1e9, med)
}
