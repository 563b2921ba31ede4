//! The run's `profile.json` (per stage: process id, frames, busy time, CPU time (shm), time
//! waiting for input and for output space, latency percentiles, bytes moved, peak RSS; for
//! the run: wall time and fps), and with `--profile` the stages over time as a Chrome trace
//! (`trace.json`, open in chrome://tracing or Perfetto) and a timeline picture
//! (`timeline.svg`).

use std::fmt::Write as _;
use std::path::Path;

use serde_json::json;

use crate::error::PipelineError;
use crate::monitor::Monitor;
use crate::supervise::RunOutcome;
use proood_config::{ResolvedPipeline, StageName, Transport};

/// `profile.json` of a finished run.
pub fn profile_json(
    cfg: &ResolvedPipeline,
    run_id: &str,
    outcome: &RunOutcome,
    monitor: &Monitor,
) -> serde_json::Value {
    let frames = monitor.frames_of(StageName::Metrics);
    let stages: Vec<serde_json::Value> = outcome
        .reports
        .iter()
        .map(|r| {
            let p = &r.profile;
            let edge_in = cfg.input_edge(r.stage);
            json!({
                "stage": r.stage.as_str(),
                "replica": r.replica,
                "replicas": cfg.replicas(r.stage),
                "pid": r.pid,
                "frames": p.frames,
                "frames_failed": p.frames_failed,
                "frames_failed_upstream": p.frames_failed_upstream,
                "busy_s": p.busy_s,
                // Per stage only where each stage has a process of its own.
                "cpu_s": if cfg.transport == Transport::Shm { p.process_cpu_s } else { None },
                "wait_input_s": p.wait_input_s,
                "wait_output_s": p.wait_output_s,
                "wall_s": p.wall_s,
                "latency_ms": {
                    "mean": p.latency.mean_ms, "p50": p.latency.p50_ms, "p95": p.latency.p95_ms,
                    "p99": p.latency.p99_ms, "max": p.latency.max_ms,
                },
                "messages_in": p.messages_in,
                "messages_out": p.messages_out,
                "bytes_in": p.bytes_in,
                "bytes_out": p.bytes_out,
                "peak_rss_bytes": r.peak_rss_bytes,
                "threads": cfg.stage(r.stage).threads,
                "device": cfg.stage(r.stage).device,
                "precision": cfg.stage(r.stage).precision.name(),
                "input_queue_depth": edge_in.map(|e| e.depth),
            })
        })
        .collect();
    let edges: Vec<serde_json::Value> = cfg
        .edges
        .iter()
        .map(
            |e| json!({ "edge": e.name, "depth": e.depth, "max_message_bytes": e.max_message_len, "lanes": cfg.lanes(e).len() }),
        )
        .collect();
    json!({
        "run": {
            "run_id": run_id,
            "transport": match cfg.transport { Transport::Shm => "shm", Transport::Inproc => "inproc", Transport::Sequential => "sequential" },
            "orchestrator_pid": std::process::id(),
            "wall_s": outcome.wall_s,
            "frames": frames,
            "frames_skipped": monitor.failed_frames.len(),
            "fps": frames as f64 / outcome.wall_s.max(1e-9),
            "distinct_stage_processes": distinct_pids(outcome),
            // Busy time a frame over the stage's replicas, divided by their number.
            "slowest_stage": monitor.slowest().map(|(s, ms)| json!({ "stage": s.as_str(), "replicas": cfg.replicas(s), "busy_ms_per_frame": ms })),
        },
        "stages": stages,
        "edges": edges,
    })
}

fn distinct_pids(outcome: &RunOutcome) -> usize {
    let mut pids: Vec<u32> = outcome.reports.iter().map(|r| r.pid).collect();
    pids.sort_unstable();
    pids.dedup();
    pids.len()
}

/// Chrome trace events: one complete event ("X") per stage replica and frame, one track per
/// stage replica (named `score`, or `score.0`, `score.1`, ... for a replicated stage).
pub fn chrome_trace(outcome: &RunOutcome, monitor: &Monitor) -> serde_json::Value {
    let t0 = outcome.started_ns;
    let pid_of = |i: usize| outcome.reports.get(i).map_or(0, |r| r.pid);
    let mut events = Vec::new();
    for (i, s) in monitor.instances.iter().enumerate() {
        events.push(json!({ "name": "thread_name", "ph": "M", "pid": pid_of(i), "tid": i, "args": { "name": s.to_string() } }));
        events.push(json!({ "name": "process_name", "ph": "M", "pid": pid_of(i), "tid": i, "args": { "name": format!("proood stage {s}") } }));
    }
    for span in &monitor.spans {
        events.push(json!({
            "name": monitor.frame_id((span.sequence, span.frame)),
            "cat": monitor.instances[span.instance].name.as_str(),
            "ph": "X",
            "ts": span.start_ns.saturating_sub(t0) as f64 / 1e3,
            "dur": span.end_ns.saturating_sub(span.start_ns) as f64 / 1e3,
            "pid": pid_of(span.instance),
            "tid": span.instance,
        }));
    }
    json!({ "traceEvents": events, "displayTimeUnit": "ms" })
}

/// The timeline picture: one row per stage replica, one box per frame it worked on.
pub fn timeline_svg(outcome: &RunOutcome, monitor: &Monitor) -> String {
    let (left, width, row, top) = (90.0, 900.0, 26.0, 30.0);
    let t0 = outcome.started_ns as f64;
    let t1 = monitor
        .spans
        .iter()
        .map(|s| s.end_ns)
        .max()
        .map_or(t0 + 1.0, |e| e as f64)
        .max(t0 + 1.0);
    let x = |t: u64| left + (t as f64 - t0).max(0.0) / (t1 - t0) * width;
    let rows = monitor.instances.len();
    let height = top + row * rows as f64 + 30.0;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <text x=\"{left}\" y=\"18\">proood run: stages over time ({:.2} s, one box per frame)</text>\n",
        left + width + 20.0,
        (t1 - t0) / 1e9
    );
    for (i, s) in monitor.instances.iter().enumerate() {
        let y = top + row * i as f64;
        let _ = writeln!(svg, "<text x=\"8\" y=\"{}\">{s}</text>", y + 17.0);
        let _ = writeln!(
            svg,
            "<line x1=\"{left}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#ddd\"/>",
            y + row,
            left + width,
            y + row
        );
    }
    let palette = [
        "#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1", "#ff9da7",
    ];
    for span in &monitor.spans {
        let y = top + row * span.instance as f64 + 3.0;
        let (a, b) = (x(span.start_ns), x(span.end_ns));
        let colour = palette[(span.frame as usize + span.sequence as usize) % palette.len()];
        let _ = writeln!(
            svg,
            "<rect x=\"{a:.2}\" y=\"{y}\" width=\"{:.2}\" height=\"{}\" fill=\"{colour}\"><title>{} {}: {:.1} ms</title></rect>",
            (b - a).max(0.5),
            row - 6.0,
            monitor.instances[span.instance],
            monitor.frame_id((span.sequence, span.frame)),
            (span.end_ns - span.start_ns) as f64 / 1e6
        );
    }
    let axis_y = top + row * rows as f64 + 16.0;
    for i in 0..=5 {
        let t = (t1 - t0) * i as f64 / 5.0;
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{axis_y}\">{:.2} s</text>",
            left + width * i as f64 / 5.0 - 10.0,
            t / 1e9
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// Writes `profile.json`, and with `cfg.profile` also `trace.json` and `timeline.svg`, into
/// the run directory.
pub fn write_all(
    cfg: &ResolvedPipeline,
    run_id: &str,
    outcome: &RunOutcome,
    monitor: &Monitor,
) -> Result<(), PipelineError> {
    let write_json = |path: &Path, v: &serde_json::Value| -> Result<(), PipelineError> {
        let text = serde_json::to_string_pretty(v)
            .map_err(|e| PipelineError::Run(format!("{}: {e}", path.display())))?;
        proood_formats::atomic::write_bytes(path, text.as_bytes())?;
        Ok(())
    };
    write_json(
        &cfg.run_dir.join("profile.json"),
        &profile_json(cfg, run_id, outcome, monitor),
    )?;
    if cfg.profile {
        write_json(
            &cfg.run_dir.join("trace.json"),
            &chrome_trace(outcome, monitor),
        )?;
        proood_formats::atomic::write_bytes(
            &cfg.run_dir.join("timeline.svg"),
            timeline_svg(outcome, monitor).as_bytes(),
        )?;
    }
    Ok(())
}
